"""S-Net: 128² silhouette logits from one image, a U-Net whose skips are added, not concatenated (SPEC §2).

Paper preset: the 2D encoder's 2²×256 map → six stride-2 transposed convs (3×3, 3×3, 3×3, 3×3, 4×4, 4×4)
to 4²×256, 8²×256, 16²×256, 32²×128, 64²×96, 128²×1; each of the first five is followed by a leaky ReLU and
the addition of the encoder map of the same size. The decoder widths therefore equal the encoder's skip
widths; only the kernels are free.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from torch import nn

from psvh.nets.blocks import activation, per_stage, upconv2d, xavier_init_
from psvh.nets.encoder import build_encoder


class SNet(nn.Module):
    """Image → silhouette logits.

    Shape: ``image B×3×128×128`` in [0, 1] → ``B×1×128×128`` logits (same pixel grid as the image).

    Args:
        encoder: :class:`~psvh.nets.encoder.ImageEncoder` kwargs (``None`` = paper encoder); its FC layer is
            not built.
        decoder_kernels: kernel sizes (3 or 4) of the six transposed convs (paper 3, 3, 3, 3, 4, 4).
    """

    def __init__(self, encoder: Mapping | None = None, decoder_kernels: Sequence[int] = (3, 3, 3, 3, 4, 4)) -> None:
        super().__init__()
        self.encoder = build_encoder(encoder, feature_dim=None)
        kernels = per_stage(decoder_kernels, 6, "decoder_kernels")
        widths = list(reversed(self.encoder.skip_channels))  # 4², 8², 16², 32², 64²
        ins = [self.encoder.out_channels, *widths]
        self.ups = nn.ModuleList(
            nn.Sequential(upconv2d(ins[i], widths[i], kernels[i]), activation()) for i in range(5)
        )
        self.out = upconv2d(ins[5], 1, kernels[5])
        xavier_init_(self)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        enc = self.encoder(image)
        x = enc.feature_map
        for up, skip in zip(self.ups, reversed(enc.skips)):
            x = up(x) + skip
        return self.out(x)
