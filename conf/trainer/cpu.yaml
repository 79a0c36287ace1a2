_target_: lightning.Trainer
accelerator: cpu
devices: 1
num_nodes: 1
# from the accelerator (psvh/precision.py): CPU bf16-mixed with AMX/avx512_bf16, else 32-true; GPU bf16-mixed
# where supported, else 16-mixed. It enters the stage keys.
precision: ${psvh_precision:${trainer.accelerator}}
log_every_n_steps: 25
num_sanity_val_steps: 0
limit_val_batches: 8
enable_model_summary: false
deterministic: false
benchmark: false        # cudnn.benchmark: nothing to tune on a CPU
