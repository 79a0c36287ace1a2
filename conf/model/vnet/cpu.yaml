# V-Net (coarse 32³ occupancy from the image): the cpu preset's (model=cpu). Another net in its place is one file beside this
# one, chosen with model/vnet=<its name> (README: Your own net).
# Its decoder stops at 8³ (issue #15): 64 logits per 8³ cell, one per voxel of its 4³ block (a 3-D pixel shuffle),
# with a 512-d latent code. Against the 16³ decoder before it (model/vnet=cpu_16cell, experiment=vnet16): 0.74
# of its forward FLOPs, a whole make run in about 0.7 of the time, before-refine IoU as high or higher on the
# seeds measured (README, Speed).
_target_: psvh.nets.VNet
_convert_: all
encoder:
  stem_channels: 16
  stem_kernel: 5
  stem_stride: 2
  stem_convs: 0
  linear_stem_and_plain: false
  stage_channels: [16, 32, 64, 128, 128]
  stage_kinds: [none, res, res, res, res]
  block_convs: 1
feature_dim: 512                 # 256 with the 16³ decoder: 512 gave +0.015 / +0.002 before refinement (seeds 0 / 1)
decoder_channels: [128, 64]      # at 4³, 8³
block_convs: [1]                 # one 3³ conv after the up-conv to 8³
subvoxel: 4
head_channels: 0
head_convs: 0
