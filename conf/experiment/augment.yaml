# @package _global_
# Sim-to-real training augmentation (issue #14 item 3): the `sim_to_real` set of conf/data/augment/ on the
# training images — colour jitter, exposure (gamma), occasional blur and JPEG, sensor noise, and half of the
# background-blended images on procedural backgrounds. Val / test images are not augmented, so the evaluation
# (embedded test split, Table 2's held-out photos, the real sample) is the same as without it. The stage keys
# change: every stage trains anew. e.g. python -m psvh.run +stage=finetune experiment=augment
defaults:
  - override /data/augment: sim_to_real
