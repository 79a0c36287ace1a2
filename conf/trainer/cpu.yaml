_target_: lightning.Trainer
accelerator: cpu
devices: 1
num_nodes: 1
precision: ${psvh_cpu_precision:}   # bf16-mixed on CPUs with AMX/avx512_bf16, else 32-true
log_every_n_steps: 25
num_sanity_val_steps: 0
limit_val_batches: 8
enable_model_summary: false
deterministic: false
