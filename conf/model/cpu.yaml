# Laptop-size sub-networks: the same classes and I/O as `paper`, ≈ 1.9 % of its forward FLOPs
# (≈ 0.88 GFLOPs per image for V+S+P+R; python -m psvh.nets.summary), for training the whole pipeline in
# minutes on a 2-core CPU. Cheaper where it costs little accuracy: a stride-2 5x5 stem (no conv at 128²),
# no block at 64², one 3x3 conv per residual block. The 3D nets are `subvoxel`: no multi-channel 32³
# maps, whose memory traffic (not arithmetic) took about half of the old forward; V predicts 64 logits per
# 8³ cell, R 8 per 16³ cell, and R-Net reads its 32³ maps as 16³ cells of 8 voxels, so thin parts (legs,
# wings) keep their full resolution. The saved time pays for 16³–4³ stages 2–8× wider than before (SPEC §2
# has the paper's).
defaults:
  - vnet: cpu    # conf/model/vnet/cpu.yaml
  - snet: cpu    # conf/model/snet/cpu.yaml
  - pnet: cpu    # conf/model/pnet/cpu.yaml
  - rnet: cpu    # conf/model/rnet/cpu.yaml
  - _self_
preset: cpu
