# Lightning DDP: `trainer.devices=N trainer.num_nodes=M`; launched by torchrun or SLURM's srun (Lightning
# detects both), or spawned by Lightning itself on one machine. nccl on GPUs; gloo with trainer.accelerator=cpu.
# GPU settings (precision from the GPU, validation batches, cudnn.benchmark) come from `gpu`.
defaults:
  - gpu
  - _self_
accelerator: auto
devices: 2
strategy: ddp
