# V-Net (coarse 32³ occupancy from the image): the paper preset's (model=paper). Another net in its place is one file beside this
# one, chosen with model/vnet=<its name> (README: Your own net).
defaults:
  - /model/encoder@encoder: paper   # conf/model/encoder/paper.yaml
  - _self_
_target_: psvh.nets.VNet
_convert_: all
feature_dim: 1024                # FC after the 2x2 mean, no bias, no activation
decoder_channels: [256, 128, 64, 32]          # at 4³, 8³, 16³, 32³
block_convs: 2
head_channels: 16                # stride-1 block at 32³
head_convs: 3
