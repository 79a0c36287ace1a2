# @package _global_
# Table 1's baseline rows (issue #13): what the nets add beyond recognising the category, scored on the full model's
# test images with the same metrics and val-chosen thresholds (psvh/evaluation/baselines.py).
#   python -m psvh.run +sweep/eval=baselines [overrides]    (after +sweep=ablations: reuses full's stages)
defaults:
  - /stage: eval
  - override /ablation: full

sweep_job: baselines
baselines: true
choose_thresholds_on_val: true   # the baselines' rows of table1_val_chosen.md
