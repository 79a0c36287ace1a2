# S-Net with the capacity to separate objects from cluttered backgrounds (issue #14): the cpu preset's S-Net
# segments white backgrounds well but reaches silhouette IoU of only ~0.6 on its own training photos; measured
# trained alone on the embedded data (1,500 steps, seed 0), this one gives 0.74 there and 0.39 → 0.45 (with
# experiment=sim_to_real's object recolouring) on the real R2N2 views over held-out photos, against 0.31.
# A 32-channel stem with a second 3x3 conv at 64², a residual block in every stage (also at 64²), channels
# doubled, and batch norm: 0.27 GFLOPs per image instead of 0.035 (+16 % of the cpu coarse stage's FLOPs).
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
