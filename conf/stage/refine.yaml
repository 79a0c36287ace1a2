# +stage=refine: run every earlier stage whose checkpoint (keyed by its config) is missing, then refine, then evaluate.
name: refine
