# psvh main config. Compose with `python -m psvh.run +stage=<coarse|refine|finetune|eval> [group=choice ...]`.
# One group per concern; every object is built with `_target_` + hydra.utils.instantiate.
defaults:
  - _self_
  - paths: default
  - data: synthetic
  - model: cpu
  - hull: default
  - ablation: full
  - training: default
  - trainer: cpu
  - logger: csv
  - callbacks: default
  - experiment: null

seed: 0                 # seeds data generation, augmentation and initialisation
evaluate: true          # evaluate the last stage on the test split and write metrics.json
# Evaluate on other data than the chain was trained on: fields merged over `data` for evaluation only (stage
# keys hash `data`, so the trained chain is found and reused), e.g. +test_data.root=/R2N2
# '+test_data.categories=[chair]' +test_data.test_split=all. A test root is read, never generated into.
test_data: {}
# Also report each IoU at the threshold chosen on the val split (metrics.json: val_chosen; the paper's fixed 0.4
# stays the main column). Costs one evaluation of the val split per checkpoint (about 14 s on a 2-core AVX2 CPU),
# cached beside it. Off for a single run (`make run`); every job of `make ablations` turns it on
# (conf/sweep/ablations.yaml, conf/sweep/eval/baselines.yaml) for table1_val_chosen.md.
choose_thresholds_on_val: false
# F-score@1 % beside every IoU of the evaluations (psvh/evaluation/fscore.py: 8192 points on the marching-cubes
# surfaces, distance 1 % of the grid's side; each threshold also chosen on val): metrics.json's fscore_* blocks,
# baselines included. CPU-bound: about 6 ms per scored grid on a 2-core AMD EPYC
# (python -m psvh.evaluation.fscore_bench); false leaves the blocks out. Never in training or validation, never
# in stage keys.
fscore: true
# Also score Table 1's baselines on the same test images (category prior, image retrieval in stage 1's V-Net
# features, nearest-shape oracle, visual hull from predicted / GT S and pose): metrics.json's baselines block.
# make ablations runs them once, in conf/sweep/eval/baselines.yaml.
baselines: false

hydra:
  run:
    dir: ${paths.output_root}/runs/${oc.select:stage.name,none}/${ablation.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: ${paths.output_root}/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_${ablation.name}
  job:
    chdir: false
debug: false          # true: full stack traces instead of one-line errors
