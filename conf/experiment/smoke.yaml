# @package _global_
# A few steps of every stage on a tiny generated dataset: the whole pipeline in about a minute.
data:
  generate:
    models_per_category: 5
  eval_batch_size: 16
  views: 6
training:
  batch_size: 8
  checkpoint_every_n_steps: 5
  coarse: {max_steps: 12, val_check_interval: 6}
  refine: {max_steps: 6, val_check_interval: 6}
  finetune: {max_steps: 6, val_check_interval: 6}
trainer:
  limit_val_batches: 2
  log_every_n_steps: 2
