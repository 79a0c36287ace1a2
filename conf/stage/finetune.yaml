# +stage=finetune: run every earlier stage whose checkpoint (keyed by its config) is missing, then finetune, then evaluate.
# Stage 3: all four nets end to end on the predicted hull (ablation.finetune_hull; training.finetune).
defaults:
  - /schema@_here_: stage   # fields and types: psvh.config.StageConfig
  - _self_
name: finetune
follows: refine
trains: [vnet, snet, pnet, rnet]
