# V-Net (coarse 32³ occupancy from the image): the cpu preset's (model=cpu). Another net in its place is one file beside this
# one, chosen with model/vnet=<its name> (README: Your own net).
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
feature_dim: 256
decoder_channels: [128, 64, 64]  # at 4³, 8³, 16³; then 8 logits per 16³ cell → 32³
block_convs: [1, 0]              # 3³ convs after the up-convs at 8³, 16³: none at 16³ (62 % of the coarse step's
                                 # FLOPs; Table 1's margins hold without it: README, Speed)
subvoxel: true
head_channels: 0
head_convs: 0
