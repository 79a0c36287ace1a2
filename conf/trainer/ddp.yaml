# Lightning DDP: `trainer.devices=N trainer.num_nodes=M`; launched by torchrun or SLURM's srun (Lightning
# detects both), or spawned by Lightning itself on one machine. gloo on CPU, nccl on GPUs.
defaults:
  - cpu
  - _self_
accelerator: auto
devices: 2
strategy: ddp
