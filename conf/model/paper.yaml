# Paper-size sub-networks (SPEC §2, layer by layer as in the authors' TensorFlow demo). GPU only:
# ≈ 46 GFLOPs per image forward for V+S+P+R. `python -m psvh.nets.summary` prints the sizes.
# Every node instantiates with hydra.utils.instantiate(cfg.model.vnet) etc.
preset: paper

vnet:
  _target_: psvh.nets.VNet
  _convert_: all
  encoder: &paper_encoder          # three separate encoders (V, S, P), identical structure
    stem_channels: 96              # conv7x7 3->96, conv3x3 96->96 at 128², no activations, max-pool -> 64²
    stem_kernel: 7
    stem_stride: 1
    stem_convs: 1
    linear_stem_and_plain: true
    stage_channels: [128, 256, 256, 256, 256]   # at 64², 32², 16², 8², 4², each followed by a max-pool
    stage_kinds: [res, res, plain, res, res]
    block_convs: 2
  feature_dim: 1024                # FC after the 2x2 mean, no bias, no activation
  decoder_channels: [256, 128, 64, 32]          # at 4³, 8³, 16³, 32³
  block_convs: 2
  head_channels: 16                # stride-1 block at 32³
  head_convs: 3

snet:
  _target_: psvh.nets.SNet
  _convert_: all
  encoder: *paper_encoder
  decoder_kernels: [3, 3, 3, 3, 4, 4]           # six stride-2 transposed convs, skips added

pnet:
  _target_: psvh.nets.PNet
  _convert_: all
  encoder: *paper_encoder
  feature_dim: 1024
  angle_hidden: 512                # angles = W2·lrelu(W1·f); translation = W·f
  num_categories: 1                # > 1: one head per category (official code), selected by `category`
  pose_mean: [0.5, 0.5, 0.5, 0.0, 0.0, 2.0]     # [θ1, θ2, θ3 (turns), t_u, t_v (px), t_Z (grid units)]
  pose_scale: [0.25, 0.25, 0.25, 5.0, 5.0, 0.5]
  head_init_gain: 0.1
  angle_head: direct               # the paper: three Euler angles regressed directly

rnet:
  _target_: psvh.nets.RNet
  _convert_: all
  in_channels: ${ablation.rnet_inputs}   # 1, 2 or 4 input maps, set by the ablation
  channels: [32, 64, 128, 256]     # e1 at 32³ (conv5³), e2..e4 stride-2 at 16³, 8³, 4³
  first_kernel: 5
  bottleneck_channels: 512         # 4³ valid conv -> 1³x512
  block_convs: 2
  head_channels: 16
  head_convs: 3
