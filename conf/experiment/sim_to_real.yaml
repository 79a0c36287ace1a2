# @package _global_
# The sim-to-real model (issue #14): experiment=augment's training-image augmentation, plus what S-Net needs
# to find objects on photos — a deeper S-Net (conf/model/snet/cpu_deep.yaml), a third of the background-blended
# training images on plain colours, and half of the objects recoloured to neutral greys and whites before the
# blend (S-Net trained on saturated objects over white learns "white = background" and then loses white
# airliners and grey chairs). Val / test images are not augmented. Stage keys change: every stage trains anew.
# e.g. python -m psvh.run +stage=finetune experiment=sim_to_real
defaults:
  - override /data/augment: sim_to_real
  - override /model/snet: cpu_deep

data:
  augment:
    plain_backgrounds: 0.3
    object_recolour: 0.5
