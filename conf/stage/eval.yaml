# +stage=eval: run every earlier stage whose checkpoint (keyed by its config) is missing, then eval, then evaluate.
name: eval
ckpt: null   # a checkpoint to evaluate; null = the last stage of this config's chain (trained if missing)
coarse_ckpt: null   # with ckpt: the stage-1 checkpoint whose V is reported as 'before refine'
