# submitit's local executor: the SLURM code path without a cluster (for trying a sweep config out).
defaults:
  - submitit_local
timeout_min: 120
gpus_per_node: 0
tasks_per_node: 1
