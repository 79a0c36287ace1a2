# The PSVH layer (psvh/hull/visual_hull.py).
defaults: [/schema@_here_: hull, _self_]   # fields and types: psvh.config.HullConfig
_target_: psvh.hull.VisualHull
resolution: 32
sampling: bilinear       # bilinear | nearest (nearest = the authors' demo code)
samples_per_voxel: 1     # 1 | 8 | 27 (max over sub-voxel points: keeps thin parts)
pose_grad: autograd      # autograd | paper (spatial-gradient kernels, paper §PSVH layer)
