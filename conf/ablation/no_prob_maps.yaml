# "Refine. w/o 2 prob. maps": R-Net on [V, H] only.
name: no_prob_maps
rnet_inputs: 2
refine_hull: gt
finetune_hull: predicted
test_hull: predicted
finetune: true
