# The cpu preset's V-Net before issue #15 made the 8³ decoder the default: 8 logits per 16³ cell, a 256-d latent
# code, 0.419 forward GFLOPs per image (cpu.yaml: 0.310). For the comparison rows of README, Speed; chosen with
# experiment=vnet16 (with its stage-1 learning rate), or model/vnet=cpu_16cell.
defaults:
  - cpu
  - _self_
feature_dim: 256
decoder_channels: [128, 64, 64]  # at 4³, 8³, 16³; then 8 logits per 16³ cell → 32³
block_convs: [1, 0]              # 3³ convs after the up-convs at 8³, 16³: none at 16³ (62 % of the coarse step's
                                 # FLOPs; Table 1's margins hold without it: README, Speed)
subvoxel: true
