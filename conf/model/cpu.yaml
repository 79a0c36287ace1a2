# Laptop-size sub-networks: the same classes and I/O as `paper`, ≈ 5 % of its forward FLOPs
# (≈ 2.3 GFLOPs per image for V+S+P+R), for training the whole pipeline in minutes on a 2-core CPU
# under bf16 autocast. Cheaper where it costs little accuracy: a stride-2 5x5 stem (no conv at 128²),
# no block at 64², one 3x3 conv per residual block. The 3D nets are `subvoxel`: no multi-channel 32³
# maps, whose memory traffic (not arithmetic) took about half of the old forward; V and R predict 8 logits per
# 16³ cell and R-Net reads its 32³ maps as 16³ cells of 8 voxels, so thin parts (legs, wings) keep their
# full resolution. The saved time pays for 16³–4³ stages 2–8× wider than before (SPEC §2 has the paper's).
preset: cpu

vnet:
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
  block_convs: [1, 1]
  subvoxel: true
  head_channels: 0
  head_convs: 0

snet:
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

pnet:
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

rnet:
  _target_: psvh.nets.RNet
  _convert_: all
  in_channels: ${ablation.rnet_inputs}   # 1, 2 or 4 input maps, set by the ablation
  channels: [32, 64, 128]          # at 16³ (the 32³ maps as 2³ cells: 8·C channels), 8³, 4³
  first_kernel: 3
  bottleneck_channels: 128
  block_convs: [1, 1]              # convs after the up-convs at 8³, 16³
  subvoxel: true
  head_channels: 0
  head_convs: 0
