"""V-Net: coarse 32³ occupancy from one image (SPEC §2; 3D-R2N2's encoder/decoder, LSTM replaced by an FC).

Paper preset: 2D encoder → FC 1024 → 1³×1024 → transposed 4³ conv → 4³×256 → three up-blocks (stride-2
transposed conv halving the channels + two 3³ convs, added) → 8³×128, 16³×64, 32³×32 → stride-1 block to
16 channels (three 3³ convs) → 3³ conv to one occupancy logit.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from typing import Unpack

import torch
from torch import nn

from psvh.nets.blocks import (Decoder3dOptions, UpBlock3d, activation, decoder_3d_head, decoder_3d_options,
                              depth_to_space_3d, per_stage, subvoxel_factor, xavier_init_)
from psvh.nets.encoder import build_encoder


class VoxelDecoder(nn.Module):
    """``B×feature_dim`` feature → ``B×1×32×32×32`` occupancy logits.

    Args:
        feature_dim: input feature size.
        channels: channels at 4³, 8³, 16³, 32³ (paper 256, 128, 64, 32).
        **options: :class:`~psvh.nets.blocks.Decoder3dOptions` (``block_convs``, ``head_channels``,
            ``head_convs``, ``subvoxel``). With ``subvoxel`` there is no 32³ stage: ``channels`` and
            ``block_convs`` stop at 16³ (three and two entries), or at 8³ with ``subvoxel=4`` (two and one:
            64 logits per 8³ cell). Multi-channel 32³ maps cost memory traffic, not arithmetic, on a CPU:
            without them the decoder does more FLOPs in less time.
    """

    def __init__(self, feature_dim: int = 1024, channels: Sequence[int] = (256, 128, 64, 32),
                 **options: Unpack[Decoder3dOptions]) -> None:
        super().__init__()
        opts = decoder_3d_options("VoxelDecoder", options)
        factor = subvoxel_factor(opts["subvoxel"], "VoxelDecoder")
        ups = {1: 3, 2: 2, 4: 1}[factor]  # up-blocks after 4³: to 32³, 16³ or 8³
        channels = per_stage(channels, ups + 1, "decoder channels")
        convs = per_stage(opts["block_convs"], ups, "block_convs")
        self.channels, self.factor = channels, factor
        # The 4³ valid transposed conv of a 1³ input is exactly a linear layer to 4³×C (a faster GEMM).
        self.fc = nn.Linear(feature_dim, channels[0] * 64)
        self.act = activation()
        self.ups = nn.Sequential(*(UpBlock3d(channels[i], channels[i + 1], convs[i]) for i in range(ups)))
        self.head, self.out = decoder_3d_head(channels[-1], opts)

    def forward(self, feature: torch.Tensor) -> torch.Tensor:
        x = self.act(self.fc(feature)).view(feature.shape[0], self.channels[0], 4, 4, 4)
        logits = self.out(self.head(self.ups(x)))
        return depth_to_space_3d(logits, self.factor) if self.factor > 1 else logits


class VNet(nn.Module):
    """Image → coarse occupancy logits.

    Shape: ``image B×3×128×128`` in [0, 1] → ``B×1×32×32×32`` logits, axes (x, y, z) of the unit grid.

    Args:
        encoder: :class:`~psvh.nets.encoder.ImageEncoder` kwargs (``None`` = paper encoder).
        feature_dim: encoder FC size (paper 1024).
        decoder_channels: :class:`VoxelDecoder`'s ``channels``.
        **decoder: :class:`~psvh.nets.blocks.Decoder3dOptions` (``block_convs``, ``head_channels``,
            ``head_convs``, ``subvoxel``), see :class:`VoxelDecoder`.
    """

    def __init__(self, encoder: Mapping | None = None, feature_dim: int = 1024,
                 decoder_channels: Sequence[int] = (256, 128, 64, 32), **decoder: Unpack[Decoder3dOptions]) -> None:
        super().__init__()
        opts = decoder_3d_options("VNet", decoder)
        self.encoder = build_encoder(encoder, feature_dim)
        self.decoder = VoxelDecoder(feature_dim, decoder_channels, **opts)
        xavier_init_(self)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.decoder(self.encoder(image).feature)
