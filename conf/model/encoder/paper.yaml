# The paper's image encoder (SPEC §2): V-, S- and P-Net have one each, all three of this structure.
stem_channels: 96              # conv7x7 3->96, conv3x3 96->96 at 128², no activations, max-pool -> 64²
stem_kernel: 7
stem_stride: 1
stem_convs: 1
linear_stem_and_plain: true
stage_channels: [128, 256, 256, 256, 256]   # at 64², 32², 16², 8², 4², each followed by a max-pool
stage_kinds: [res, res, plain, res, res]
block_convs: 2
