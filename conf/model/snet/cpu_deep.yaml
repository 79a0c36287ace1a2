# S-Net with the capacity to separate objects from cluttered backgrounds (issue #14). Trained alone
# (python -m psvh.ablations.snet_probe, 1,500 steps, seed 0; README "Why S-Net fails on photos"), the cpu
# preset's S-Net reaches silhouette IoU 0.94 on white but only ~0.62 on its own training photos: short of capacity.
# This one: a 32-channel stem with a second 3x3 conv at 64², a residual block in every stage (also at 64²),
# channels doubled, batch norm; 0.27 GFLOPs per image instead of 0.035 (+16 % of the cpu coarse stage's FLOPs).
# Used by experiment=sim_to_real.
_target_: psvh.nets.SNet
_convert_: all
encoder:
  stem_channels: 32
  stem_kernel: 5
  stem_stride: 2
  stem_convs: 1
  linear_stem_and_plain: false
  stage_channels: [32, 32, 64, 128, 128]
  stage_kinds: [res, res, res, res, res]
  block_convs: 1
  norm: batch
decoder_kernels: [3, 3, 3, 3, 4, 4]
