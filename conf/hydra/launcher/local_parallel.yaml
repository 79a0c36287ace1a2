# Sweep jobs in parallel on this machine (joblib). Jobs that share a stage wait for one of them to train it.
# python -m psvh.run -m hydra/launcher=local_parallel +stage=finetune ablation=full,no_hull
defaults:
  - joblib
n_jobs: 2
backend: loky
