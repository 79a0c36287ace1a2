# S-Net (the silhouette): the paper preset's (model=paper). Another net in its place is one file beside this
# one, chosen with model/snet=<its name> (README: Your own net).
defaults:
  - /model/encoder@encoder: paper   # conf/model/encoder/paper.yaml
  - _self_
_target_: psvh.nets.SNet
_convert_: all
decoder_kernels: [3, 3, 3, 3, 4, 4]           # six stride-2 transposed convs, skips added
