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

import torch
from torch import nn

from psvh.nets.blocks import UpBlock3d, activation, check_shape, conv3d, per_stage, xavier_init_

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
        block_convs: 3³ convs after each decoder up-conv (8³, 16³, 32³), an int or one per block (paper 2).
        head_channels: channels of the stride-1 block at 32³ (paper 16); 0 = no head block.
        head_convs: 3³ convs inside the head block (paper 3).
    """

    def __init__(
        self,
        in_channels: int = 4,
        channels: Sequence[int] = (32, 64, 128, 256),
        first_kernel: int = 5,
        bottleneck_channels: int = 512,
        block_convs: int | Sequence[int] = 2,
        head_channels: int = 16,
        head_convs: int = 3,
    ) -> None:
        super().__init__()
        if in_channels not in VALID_IN_CHANNELS:
            raise ValueError(f"RNet in_channels must be one of {VALID_IN_CHANNELS} ([V], [V,H] or "
                             f"[V,H,V(1-H),H(1-V)]), got {in_channels}")
        channels = per_stage(channels, 4, "channels")
        convs = per_stage(block_convs, 3, "block_convs")
        self.in_channels = in_channels
        self.channels = channels
        c1, c2, c3, c4 = channels
        self.e1 = nn.Sequential(conv3d(in_channels, c1, first_kernel), activation())
        self.e2 = nn.Sequential(conv3d(c1, c2, 3, stride=2), activation())
        self.e3 = nn.Sequential(conv3d(c2, c3, 3, stride=2), activation())
        self.e4 = nn.Sequential(conv3d(c3, c4, 3, stride=2), activation())
        # The 4³ valid conv to 1³ and its mirrored transposed conv are linear layers on the flattened 4³ grid.
        self.e5 = nn.Sequential(nn.Flatten(), nn.Linear(c4 * 64, bottleneck_channels), activation())
        self.d1 = nn.Sequential(nn.Linear(bottleneck_channels, c4 * 64), activation())
        self.d2 = UpBlock3d(c4, c3, convs[0])
        self.d3 = UpBlock3d(c3, c2, convs[1])
        self.d4 = UpBlock3d(c2, c1, convs[2])
        self.head = UpBlock3d(c1, head_channels, head_convs, upsample=False) if head_channels > 0 else nn.Identity()
        self.out = conv3d(head_channels if head_channels > 0 else c1, 1, 3)
        xavier_init_(self)

    def forward(self, maps: torch.Tensor, coarse_logits: torch.Tensor) -> torch.Tensor:
        check_shape(maps, (None, self.in_channels, GRID, GRID, GRID), "RNet maps")
        check_shape(coarse_logits, (maps.shape[0], 1, GRID, GRID, GRID), "RNet coarse_logits")
        e1 = self.e1(maps)
        e2 = self.e2(e1)
        e3 = self.e3(e2)
        e4 = self.e4(e3)
        d = self.d1(self.e5(e4)).view(e4.shape) + e4
        d = self.d2(d) + e3
        d = self.d3(d) + e2
        d = self.d4(d) + e1
        return self.out(self.head(d)) + coarse_logits
