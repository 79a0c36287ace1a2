# +stage=eval: run every earlier stage whose checkpoint (keyed by its config) is missing, then eval, then evaluate.
defaults:
  - /schema@_here_: eval_stage   # fields and types: psvh.config.EvalStageConfig
  - _self_
name: eval
follows: finetune   # evaluates the last stage of the chain (under ablation.last_stage, that one)
trains: []
ckpt: null   # a checkpoint to evaluate; null = the last stage of this config's chain (trained if missing)
coarse_ckpt: null   # with ckpt: the stage-1 checkpoint whose V is reported as 'before refine'
