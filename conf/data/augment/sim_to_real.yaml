# A sensible set for sim-to-real (experiment=augment): the generated objects' flat colours and single light
# against real renderings' neutral materials, several lights and photos' camera pipelines. Moderate colour
# jitter (saturation down to 0.5 for greys and browns), exposure, occasional blur and JPEG, mild noise, and half
# of the background-blended images on procedural backgrounds (a dozen photos are few to learn segmentation from).
# Untested on the real sample: iterate on it (issue #14 item 6).
defaults:
  - none          # every field, all off: this file sets what changes
  - _self_
brightness: 0.3
contrast: 0.3
saturation: 0.5
hue: 0.05
gamma: 0.3
blur_prob: 0.3
noise_std: 0.03
jpeg_prob: 0.3
procedural_backgrounds: 0.5
