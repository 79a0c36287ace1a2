# "Refine. w/o H": R-Net sees V only — is the gain from the hull or from R-Net's extra capacity?
defaults: [/schema@_here_: ablation, _self_]   # fields and types: psvh.config.AblationConfig
name: no_hull
rnet_inputs: 1
refine_hull: none
finetune_hull: none
test_hull: none
