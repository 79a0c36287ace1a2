# Where runs, shared stage checkpoints and the generated dataset go (relative paths: from the launch folder).
output_root: ${oc.env:PSVH_OUTPUT_ROOT,outputs}
cache_dir: ${oc.env:PSVH_CACHE_DIR,${paths.output_root}/cache}   # generated datasets, reused across runs
stages_dir: ${paths.output_root}/stages                          # stage checkpoints, keyed by their config
output_dir: ${hydra:runtime.output_dir}                          # this run's folder
