# P-Net (the pose): the paper preset's (model=paper). Another net in its place is one file beside this
# one, chosen with model/pnet=<its name> (README: Your own net).
defaults:
  - /model/encoder@encoder: paper   # conf/model/encoder/paper.yaml
  - _self_
_target_: psvh.nets.PNet
_convert_: all
feature_dim: 1024
angle_hidden: 512                # angles = W2·lrelu(W1·f); translation = W·f
num_categories: 1                # > 1: one head per category (official code), selected by `category`
pose_mean: [0.5, 0.5, 0.5, 0.0, 0.0, 2.0]     # [θ1, θ2, θ3 (turns), t_u, t_v (px), t_Z (grid units)]
pose_scale: [0.25, 0.25, 0.25, 5.0, 5.0, 0.5]
head_init_gain: 0.1
angle_head: direct               # the paper: three Euler angles regressed directly
