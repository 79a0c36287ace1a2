# V-Net of the cpu preset with its decoder stopping at 8³: 64 logits per 8³ cell (one per voxel of its 4³ block,
# a 3-D pixel shuffle), no 16³ stage. Its training step takes 0.47 of cpu.yaml's time (fwd + bwd, batch 32,
# float32) and makes a whole make run about 0.7 as long; V's IoU before refinement came out about 0.005 lower
# (README, Speed). Chosen with model/vnet=cpu_8cell, or experiment=fast (with V-Net's learning rate for it).
defaults:
  - cpu
  - _self_
decoder_channels: [128, 64]      # at 4³, 8³
block_convs: [1]                 # one 3³ conv after the up-conv to 8³
subvoxel: 4
