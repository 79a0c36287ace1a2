# One GPU. Precision follows the GPU (bf16-mixed where supported), never the host CPU.
defaults:
  - cpu
  - _self_
accelerator: gpu
devices: 1
limit_val_batches: 50
benchmark: true         # cudnn.benchmark: fixed input shapes, so the autotuned kernels are reused every step
