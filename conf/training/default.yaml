# Stage schedules for the embedded benchmark on a laptop CPU (the paper's: training=paper). Refine and finetune
# are 360 and 200 steps (were 600 and 300): with V-Net's 8³ decoder, R-Net's 16 channels at 16³ and V-Net's
# stage-1 loss on 24 of each batch's 32 images, make run trains 86.6 TFLOPs (python -m psvh.bench --quick
# --training-only), 25 % of the 342 before issue #15, and keeps Table 1's margins on seeds 0 and 1 (README: Speed).
# Each stage: Trainer length/validation settings, and `module` = the LightningModule with its optimiser: Adam, one
# lr per net, divided by 1/gamma at each milestone; +training.<stage>.module.schedule=cosine decays every lr to
# gamma x lr at max_steps instead (psvh/stages/optim.py; measured: README, Speed).
defaults:
  # each stage's entry below is typed (psvh.config.StageTrainingConfig)
  - /schema@coarse: stage_training
  - /schema@refine: stage_training
  - /schema@finetune: stage_training
  # the stages scheduled here, from conf/stage/ (what each follows and trains), as the top-level `stages`
  - /stage@_global_.stages.coarse: coarse
  - /stage@_global_.stages.refine: refine
  - /stage@_global_.stages.finetune: finetune
  - _self_
batch_size: 32                   # images per optimiser step, all ranks together (data.batch_size follows it)
checkpoint_every_n_steps: 100    # resumable: an interrupted stage loses at most this many steps
coarse:
  max_steps: 1500
  val_check_interval: 500
  module:
    _target_: psvh.stages.CoarseStage
    lr: {vnet: 2.0e-3, snet: 1.0e-3, pnet: 1.0e-3}   # V-Net: 2e-3 for its 8³ decoder (3e-3 no better: README, Speed)
    milestones: {vnet: [1100], snet: [1100], pnet: [1100]}
    gamma: 0.1
    pose_weights: [1.0, 0.01, 4.0]     # alpha (angles, turns), beta (t_u, t_v, px), gamma (t_Z, grid units)
    angle_ce_weight: 1.0               # cross-entropy on P-Net's angle bins (model.pnet.angle_head=bins)
    # V-Net's loss on the first 24 images of each batch of 32 (S- and P-Net on all 32: P-Net needs the images,
    # README: Speed): stage 1 in about 0.8 of its time, Table 1's margins kept on seeds 0 and 1. null: all. A count,
    # not a fraction: with another training.batch_size, set it too.
    vnet_images: 24
refine:
  max_steps: 360
  val_check_interval: 180
  module:
    _target_: psvh.stages.RefineStage
    lr: {rnet: 1.0e-3}
    milestones: {rnet: [270]}
    gamma: 0.1
    train_hull: ${ablation.refine_hull}
finetune:
  max_steps: 200
  val_check_interval: 200
  module:
    _target_: psvh.stages.FinetuneStage
    lr: {vnet: 1.0e-4, snet: 1.0e-4, pnet: 1.0e-4, rnet: 1.0e-4}
    milestones: {vnet: [135], snet: [135], pnet: [135], rnet: [135]}
    gamma: 0.1
    train_hull: ${ablation.finetune_hull}
    aux_weight: 0.1
    pose_weight: 0.1
    pose_weights: ${training.coarse.module.pose_weights}
    angle_ce_weight: ${training.coarse.module.angle_ce_weight}
