# S-Net (the silhouette): the cpu preset's (model=cpu). Another net in its place is one file beside this
# one, chosen with model/snet=<its name> (README: Your own net).
_target_: psvh.nets.SNet
_convert_: all
encoder:
  stem_channels: 16
  stem_kernel: 5
  stem_stride: 2
  stem_convs: 0
  linear_stem_and_plain: false
  stage_channels: [16, 16, 32, 64, 64]
  stage_kinds: [none, res, res, res, res]
  block_convs: 1
decoder_kernels: [3, 3, 3, 3, 4, 4]
