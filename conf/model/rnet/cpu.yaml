# R-Net (V refined with the hull): the cpu preset's (model=cpu). Another net in its place is one file beside this
# one, chosen with model/rnet=<its name> (README: Your own net).
_target_: psvh.nets.RNet
_convert_: all
in_channels: ${ablation.rnet_inputs}   # 1, 2 or 4 input maps, set by the ablation
channels: [16, 64, 128]          # at 16³ (the 32³ maps as 2³ cells: 8·C channels), 8³, 4³; 32 at 16³ before: 1.9× the FLOPs
first_kernel: 3
bottleneck_channels: 128
block_convs: [1, 1]              # convs after the up-convs at 8³, 16³
subvoxel: true
head_channels: 0
head_convs: 0
