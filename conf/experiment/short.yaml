# @package _global_
# A quarter of the default schedule (training=default): every stage, with its milestones at the same fraction of
# its steps, for a first trained model on your own data (README: Train on your own meshes) in about a quarter of
# make run's training time. Not a benchmark setting: compare its figures only with runs of the same schedule.
training:
  coarse:
    max_steps: 375
    val_check_interval: 125
    module:
      milestones: {vnet: [275], snet: [275], pnet: [275]}
  refine:
    max_steps: 90
    val_check_interval: 90
    module:
      milestones: {rnet: [68]}
  finetune:
    max_steps: 50
    val_check_interval: 50
    module:
      milestones: {vnet: [34], snet: [34], pnet: [34], rnet: [34]}
