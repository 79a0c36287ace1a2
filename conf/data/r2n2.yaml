# A real 3D-R2N2 download (or any tree in its layout): ROOT/ShapeNetRendering and ROOT/ShapeNetVox32.
# Run `python -m psvh.data.doctor ROOT` on it first.
defaults:
  - layout/r2n2@_here_   # loader, crop shift, backgrounds, splits: conf/data/layout/r2n2.yaml
  - augment: none        # training-image augmentation, all off: conf/data/augment/ (data/augment=sim_to_real)
  - _self_
# root: required, data.root=/path/to/R2N2 (`???` in the layout file: a run without it stops, naming it)
generate:
  enabled: false        # a real tree is read, never generated (experiments may still size `generate`)
