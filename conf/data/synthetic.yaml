# The embedded dataset: procedural cars, airplanes, chairs and couches rendered in the 3D-R2N2 layout,
# generated on first use into the cache folder and reused afterwards.
defaults:
  - layout/r2n2@_here_   # loader, crop shift, backgrounds, splits: conf/data/layout/r2n2.yaml
  - augment: none        # training-image augmentation, all off: conf/data/augment/ (data/augment=sim_to_real)
  - _self_
# version 1: synthetic-n100-seed0 (as before versions existed); version 2: synthetic-v2-n100-seed0
root: ${paths.cache_dir}/synthetic${psvh_generator_tag:${data.generate.version},${data.generate.shapes}}-n${data.generate.models_per_category}-seed${data.generate.seed}
