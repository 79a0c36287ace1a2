# "Refine. w/o end-to-end": stages 1 and 2 only; the predicted hull at test time. Shares `full`'s refine.
name: no_finetune
rnet_inputs: 4
refine_hull: gt
finetune_hull: predicted
test_hull: predicted
finetune: false
