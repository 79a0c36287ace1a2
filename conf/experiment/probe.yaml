# @package _global_
# The sim-to-real probe (issue #14 item 6; python -m psvh.ablations.probe): stage 1 only, about a quarter of its
# schedule, so that one lever (augmentation, generator version, crop shift, ...) costs about 10 minutes on a
# 2-core CPU instead of a whole make run. What it measures — V's IoU, S-Net's silhouette IoU and P-Net's pose on
# the real R2N2 sample, clean and pasted on held-out photos — is what stage 1 decides; compare probe rows only
# with probe rows (same steps, seed and CPU kind). The levers are plain overrides given beside it.
training:
  coarse:
    max_steps: 400
    val_check_interval: 400
    module:
      milestones: {vnet: [300], snet: [300], pnet: [300]}
      vnet_images: null          # V-Net on every image, as in the probe rows recorded before it became the default
fscore: false                    # the probe reads IoU, silhouette and pose only
choose_thresholds_on_val: false
