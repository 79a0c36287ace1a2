# @package _global_
# Sim-to-real: the full model, trained on `data`, evaluated on real R2N2 models (every model of test_data.root).
#   python -m psvh.run +sweep/eval=sim_to_real test_data.root=/R2N2 'test_data.categories=[car,chair]' [overrides]
# psvh.ablations gives ../shared/data/r2n2_real and the trained categories that tree holds, in training order
# (P-Net's category input sees their ids); it skips this evaluation when the tree is absent.
defaults:
  - /stage: eval
  - override /ablation: full

sweep_job: sim_to_real
test_data:          # merged over `data` for evaluation only: the stage keys still find the chain trained on `data`
  root: ???
  categories: ???
  test_split: all
  background_prob: 0
