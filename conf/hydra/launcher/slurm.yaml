# One SLURM job per sweep job (submitit). Set the partition and sizes on the command line, e.g.
# python -m psvh.run -m hydra/launcher=slurm hydra.launcher.partition=gpu trainer=ddp trainer.devices=4 \
#   hydra.launcher.tasks_per_node=4 hydra.launcher.gpus_per_node=4 +stage=finetune ablation=full,no_hull,...
# Lightning picks up SLURM's environment (srun ranks); keep tasks_per_node == trainer.devices.
defaults:
  - submitit_slurm
timeout_min: 720
nodes: 1
tasks_per_node: 1
gpus_per_node: 1
cpus_per_task: 8
mem_gb: 64
partition: null
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
