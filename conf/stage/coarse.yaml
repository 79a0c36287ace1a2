# +stage=coarse: run every earlier stage whose checkpoint (keyed by its config) is missing, then coarse, then evaluate.
# Stage 1: V-, S- and P-Net from scratch on GT shapes, silhouettes and poses (schedule: training.coarse).
defaults:
  - /schema@_here_: stage   # fields and types: psvh.config.StageConfig
  - _self_
name: coarse
follows: null               # the first stage: fresh nets
trains: [vnet, snet, pnet]
