# +stage=finetune: run every earlier stage whose checkpoint (keyed by its config) is missing, then finetune, then evaluate.
name: finetune
