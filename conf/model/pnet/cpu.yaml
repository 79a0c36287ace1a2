# P-Net (the pose): the cpu preset's (model=cpu). Another net in its place is one file beside this
# one, chosen with model/pnet=<its name> (README: Your own net).
_target_: psvh.nets.PNet
_convert_: all
encoder:                         # pose error limits the hull most (SPEC §2): two convs per block here
  stem_channels: 16
  stem_kernel: 5
  stem_stride: 2
  stem_convs: 0
  linear_stem_and_plain: false
  stage_channels: [16, 32, 64, 128, 128]
  stage_kinds: [none, res, res, res, res]
  block_convs: 2
feature_dim: 256
angle_hidden: 128
num_categories: 1
pose_mean: [0.5, 0.924, 0.5, 0.0, 0.0, 2.0]    # R2N2: theta2 = -27.5 deg elevation, theta3 = 0.5
pose_scale: [0.25, 0.25, 0.25, 5.0, 5.0, 0.5]
head_init_gain: 0.1
angle_head: bins                 # classify each angle into bins (+ residual): learns the azimuth in the CPU budget
angle_bins: 24
