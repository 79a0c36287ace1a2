# +stage=coarse: run every earlier stage whose checkpoint (keyed by its config) is missing, then coarse, then evaluate.
name: coarse
