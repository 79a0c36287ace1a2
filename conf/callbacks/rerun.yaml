# Rerun recording of a few fixed validation/test samples per epoch: image, silhouettes, GT and predicted
# cameras, voxel grids GT / V / H / V+ (see psvh/callbacks/rerun_logger.py). Writes <run dir>/<filename>.
rerun:
  _target_: psvh.callbacks.RerunLogger
  num_samples: 4                # the first items of the first validation (and test) batch
  filename: recording.rrd       # inside trainer.log_dir, else trainer.default_root_dir
  application_id: psvh
  voxel_threshold: 0.3          # voxels drawn at p >= this; also the per-sample IoU threshold
  every_n_epochs: 1
