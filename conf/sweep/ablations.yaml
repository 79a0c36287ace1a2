# @package _global_
# Tables 1 and 3: +stage=finetune of every ablation in conf/ablation/ (a new ablation is one file there, and a
# row of table1), as one Hydra multirun. `coarse` trains once, `refine` once per R-Net input (stage
# checkpoints are keyed by their config).
#   python -m psvh.run -m +sweep=ablations [overrides]
# `python -m psvh.ablations` (make ablations) runs it, then each evaluation in sweep/eval/, then the tables.
defaults:
  - /stage: finetune

sweep_job: ablation   # the role psvh.ablations reads back from each run folder's config.yaml
choose_thresholds_on_val: true   # table1_val_chosen.md (off in a single run: conf/config.yaml)

hydra:
  sweeper:
    params:
      ablation: glob(*)
