"""R-Net: refines the coarse occupancy V with the probabilistic visual hull H (SPEC §2, §4).

Paper preset (official code): e1 = conv5³ C→32 at 32³; stride-2 3³ convs e2 16³×64, e3 8³×128, e4 4³×256;
a 4³ valid conv → 1³×512; the decoder mirrors it: transposed 4³ conv → 4³×256 (+e4), up-blocks → 8³×128
(+e3), 16³×64 (+e2), 32³×32 (+e1), a stride-1 block to 16 channels (three 3³ convs), a final 3³ conv to one
logit. The coarse logits are added to the output: the net learns a deformation of V.

Input maps (channels, in this order, chosen by the caller): 1 = [V]; 2 = [V, H]; 4 = [V, H, V⊙(1−H), H⊙(1−V)],
all probabilities in [0, 1] on the same 32³ grid as V.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Unpack

import torch
from torch import nn

from psvh.nets.blocks import (Decoder3dOptions, UpBlock3d, activation, check_shape, conv3d, decoder_3d_head,
                              decoder_3d_options, depth_to_space_3d, per_stage, space_to_depth_3d, subvoxel_factor,
                              xavier_init_)

VALID_IN_CHANNELS = (1, 2, 4)
GRID = 32


class RNet(nn.Module):
    """Maps + coarse logits → refined logits.

    Shape: ``maps B×C×32×32×32`` (C = ``in_channels``), ``coarse_logits B×1×32×32×32`` →
    ``B×1×32×32×32`` logits = network(maps) + coarse_logits.

    Args:
        in_channels: 1, 2 or 4 (see the module docstring).
        channels: encoder widths at 32³, 16³, 8³, 4³ (paper 32, 64, 128, 256); the decoder mirrors them.
        first_kernel: kernel of e1 (paper 5).
        bottleneck_channels: width of the 1³ code (paper 512).
        **decoder: :class:`~psvh.nets.blocks.Decoder3dOptions`: ``block_convs`` (3³ convs after each decoder
            up-conv at 8³, 16³, 32³), ``head_channels``, ``head_convs``, ``subvoxel``. With ``subvoxel`` there
            is no 32³ stage: the maps enter as 16³ cells with 8·C channels (each 2³ block's voxels, lossless),
            ``channels`` and ``block_convs`` list 16³, 8³, 4³ (three and two entries), and the last conv gives
            8 logits per cell. Every voxel's hull value still reaches the output at full resolution; the 32³
            maps with 8–16 channels, which cost memory traffic rather than arithmetic on a CPU, are gone.
    """

    def __init__(self, in_channels: int = 4, channels: Sequence[int] = (32, 64, 128, 256), first_kernel: int = 5,
                 bottleneck_channels: int = 512, **decoder: Unpack[Decoder3dOptions]) -> None:
        super().__init__()
        opts = decoder_3d_options("RNet", decoder)
        subvoxel = subvoxel_factor(opts["subvoxel"], "RNet", allowed=(1, 2)) == 2
        if in_channels not in VALID_IN_CHANNELS:
            raise ValueError(f"RNet in_channels must be one of {VALID_IN_CHANNELS} ([V], [V,H] or "
                             f"[V,H,V(1-H),H(1-V)]), got {in_channels}")
        levels = 3 if subvoxel else 4
        channels = per_stage(channels, levels, "channels")
        convs = per_stage(opts["block_convs"], levels - 1, "block_convs")
        self.in_channels, self.channels, self.subvoxel = in_channels, channels, subvoxel
        # encoder e1 (full size), e2.. (stride 2) down to 4³; decoder d2.. mirrors it (d1 is the FC below)
        self.e1 = nn.Sequential(conv3d(in_channels * (8 if subvoxel else 1), channels[0], first_kernel), activation())
        for i in range(1, levels):
            self.add_module(f"e{i + 1}", nn.Sequential(conv3d(channels[i - 1], channels[i], 3, stride=2), activation()))
        c4 = channels[-1]
        # The 4³ valid conv to 1³ and its mirrored transposed conv are linear layers on the flattened 4³ grid.
        self.e5 = nn.Sequential(nn.Flatten(), nn.Linear(c4 * 64, bottleneck_channels), activation())
        self.d1 = nn.Sequential(nn.Linear(bottleneck_channels, c4 * 64), activation())
        for i in range(levels - 1):
            self.add_module(f"d{i + 2}", UpBlock3d(channels[-1 - i], channels[-2 - i], convs[i]))
        self.head, self.out = decoder_3d_head(channels[0], opts)
        # plain lists (not registered again) of the modules above, in the order forward runs them
        self._downs = [getattr(self, f"e{i}") for i in range(2, levels + 1)]
        self._ups = [getattr(self, f"d{i}") for i in range(2, levels + 1)]
        xavier_init_(self)

    def forward(self, maps: torch.Tensor, coarse_logits: torch.Tensor) -> torch.Tensor:
        check_shape(maps, (None, self.in_channels, GRID, GRID, GRID), "RNet maps")
        check_shape(coarse_logits, (maps.shape[0], 1, GRID, GRID, GRID), "RNet coarse_logits")
        skips = [self.e1(space_to_depth_3d(maps) if self.subvoxel else maps)]
        for down in self._downs:
            skips.append(down(skips[-1]))
        d = self.d1(self.e5(skips[-1])).view(skips[-1].shape) + skips[-1]
        for up, skip in zip(self._ups, reversed(skips[:-1])):
            d = up(d) + skip
        residual = self.out(self.head(d))
        return (depth_to_space_3d(residual) if self.subvoxel else residual) + coarse_logits
