# +stage=refine: run every earlier stage whose checkpoint (keyed by its config) is missing, then refine, then evaluate.
# Stage 2: R-Net on coarse's V and the hull (ablation.refine_hull); V-, S- and P-Net frozen (training.refine).
defaults:
  - /schema@_here_: stage   # fields and types: psvh.config.StageConfig
  - _self_
name: refine
follows: coarse
trains: [rnet]
