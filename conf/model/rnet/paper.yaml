# R-Net (V refined with the hull): the paper preset's (model=paper). Another net in its place is one file beside this
# one, chosen with model/rnet=<its name> (README: Your own net).
_target_: psvh.nets.RNet
_convert_: all
in_channels: ${ablation.rnet_inputs}   # 1, 2 or 4 input maps, set by the ablation
channels: [32, 64, 128, 256]     # e1 at 32³ (conv5³), e2..e4 stride-2 at 16³, 8³, 4³
first_kernel: 5
bottleneck_channels: 512         # 4³ valid conv -> 1³x512
block_convs: 2
head_channels: 16
head_convs: 3
