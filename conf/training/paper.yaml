# The paper's schedule (§Implementation): Adam, batch 24; lr 1e-4 for V, S, R (÷10 at 20k and 60k),
# 1e-5 for P (÷10 at 60k); finetune 1e-5 (÷10 at 20k). Meant for GPUs with model=paper.
defaults:
  - default
  - _self_
batch_size: 24
coarse:
  max_steps: 80000
  val_check_interval: 5000
  module:
    lr: {vnet: 1.0e-4, snet: 1.0e-4, pnet: 1.0e-5}
    milestones: {vnet: [20000, 60000], snet: [20000, 60000], pnet: [60000]}
    vnet_images: null            # the paper trains V-Net on every image
refine:
  max_steps: 80000
  val_check_interval: 5000
  module:
    lr: {rnet: 1.0e-4}
    milestones: {rnet: [20000, 60000]}
finetune:
  max_steps: 40000
  val_check_interval: 5000
  module:
    lr: {vnet: 1.0e-5, snet: 1.0e-5, pnet: 1.0e-5, rnet: 1.0e-5}
    milestones: {vnet: [20000], snet: [20000], pnet: [20000], rnet: [20000]}
