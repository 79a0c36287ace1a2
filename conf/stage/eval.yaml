# +stage=eval: run every earlier stage whose checkpoint (keyed by its config) is missing, then eval, then evaluate.
name: eval
ckpt: null   # a checkpoint to evaluate; null = the last stage of this config's chain (trained if missing)
