# Paper Table 1 "After Refine.": R-Net on [V, H, V(1-H), H(1-V)], GT hull in refine, predicted after.
defaults: [/schema@_here_: ablation, _self_]   # fields and types: psvh.config.AblationConfig
name: full
rnet_inputs: 4
refine_hull: gt
finetune_hull: predicted
test_hull: predicted
