# "Refine. w/o end-to-end": stages 1 and 2 only; the predicted hull at test time. Shares `full`'s refine.
defaults: [/schema@_here_: ablation, _self_]   # fields and types: psvh.config.AblationConfig
name: no_finetune
rnet_inputs: 4
refine_hull: gt
finetune_hull: predicted
test_hull: predicted
last_stage: refine   # the chain ends with refine: finetune is never trained, +stage=finetune evaluates refine
