# @package _global_
# Table 2 "Image crop.": the full model on test images composited on natural-image backgrounds (held-out photos).
#   python -m psvh.run +sweep/eval=table2_images [overrides]    (after +sweep=ablations: reuses full's stages)
defaults:
  - /stage: eval
  - override /ablation: full

sweep_job: table2_images
data:
  test_background: images   # not part of the stage keys: the chain trained on clean backgrounds is reused
# Table 2 reads V+'s IoU at 0.4 only: no F-score and no val pass (they would add half of this evaluation's time)
fscore: false
choose_thresholds_on_val: false
