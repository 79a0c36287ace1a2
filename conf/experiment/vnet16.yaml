# @package _global_
# The default before issue #15's 8³ V-Net decoder: V-Net decoding to 16³ cells (conf/model/vnet/cpu_16cell.yaml)
# at its stage-1 learning rate, 1e-3 (the 8³ decoder trains at 2e-3). Reproduces the comparison rows of README,
# Speed; about 1.4× the training time of the default. e.g. make run ARGS="experiment=vnet16"
defaults:
  - override /model/vnet: cpu_16cell
training:
  coarse:
    module:
      lr: {vnet: 1.0e-3}
      vnet_images: null          # that default trained V-Net on every image
