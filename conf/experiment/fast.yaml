# @package _global_
# make run in about 0.7 of the default's time (issue #15): V-Net's decoder stops at 8³ (conf/model/vnet/cpu_8cell.yaml),
# trained at twice the default's learning rate. Not the default: V's IoU before refinement was about 0.005 lower
# on both seeds measured, under issue #15's bar (README, Speed). e.g. make run ARGS="experiment=fast"
defaults:
  - override /model/vnet: cpu_8cell
training:
  coarse:
    module:
      lr: {vnet: 2.0e-3}
