# Paper-size sub-networks (SPEC §2, layer by layer as in the authors' TensorFlow demo). GPU only:
# ≈ 46 GFLOPs per image forward for V+S+P+R. `python -m psvh.nets.summary` prints the sizes.
# Every node instantiates with hydra.utils.instantiate(cfg.model.vnet) etc.
defaults:
  - vnet: paper    # conf/model/vnet/paper.yaml
  - snet: paper    # conf/model/snet/paper.yaml
  - pnet: paper    # conf/model/pnet/paper.yaml
  - rnet: paper    # conf/model/rnet/paper.yaml
  - _self_
preset: paper
