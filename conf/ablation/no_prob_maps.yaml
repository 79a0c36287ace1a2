# "Refine. w/o 2 prob. maps": R-Net on [V, H] only.
defaults: [/schema@_here_: ablation, _self_]   # fields and types: psvh.config.AblationConfig
name: no_prob_maps
rnet_inputs: 2
refine_hull: gt
finetune_hull: predicted
test_hull: predicted
