# "Refine. w. GT H": the hull from GT silhouette and pose at train and test time (an upper bound).
defaults: [/schema@_here_: ablation, _self_]   # fields and types: psvh.config.AblationConfig
name: gt_hull
rnet_inputs: 4
refine_hull: gt
finetune_hull: gt
test_hull: gt
