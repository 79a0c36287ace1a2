# A sensible set for sim-to-real (experiment=augment). Generated objects are flat, saturated colours under one
# simple shading; ShapeNet renderings and photos have neutral materials, other exposures, and a camera's blur,
# noise and JPEG. So: moderate colour jitter (saturation down to 0.5, towards greys and browns), exposure,
# occasional blur and JPEG, mild noise, and half of the background-blended images on procedural backgrounds
# (a dozen training photos are few to learn to segment objects from). A starting point, not yet tuned on the
# real sample: iterate on it (issue #14 item 6).
defaults:
  - none          # every field, all off: this file sets what changes
  - _self_
brightness: 0.3   # factor in [0.7, 1.3]
contrast: 0.3     # factor in [0.7, 1.3]
saturation: 0.5   # factor in [0.5, 1.5]
hue: 0.05         # up to ±18°
gamma: 0.3        # exponent in [0.74, 1.35]
blur_prob: 0.3    # sigma in [0.4, 1.2] px (none.yaml)
noise_std: 0.03   # std up to 0.03 (~8/255)
jpeg_prob: 0.3    # quality in [40, 90] (none.yaml)
procedural_backgrounds: 0.5
