"""2D image encoder shared (as a structure, never as weights) by V-Net, S-Net and P-Net.

Paper preset (SPEC §2, official code): conv7×7 3→96 and conv3×3 96→96 without activations at 128², max-pool
→ 64²; residual block 128 → pool 32²; residual 256 → pool 16²; two linear conv3×3 256 → pool 8²; residual
256 → pool 4²; residual 256 → pool 2²×256; mean over 2×2 → FC 1024 without bias or activation.

The generic form: a stem that brings the 128² image to 64² (stride-1 convs + max-pool, or one stride-2
conv), then exactly five stages, each followed by a 2×2 max-pool: 64² → 32² → 16² → 8² → 4² → 2².
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import nn

from psvh.nets.blocks import PlainBlock2d, ResBlock2d, activation, check_image, conv2d, norm2d, per_stage

STAGE_KINDS = ("res", "plain", "conv", "none")
NUM_STAGES = 5


class EncoderOutput(NamedTuple):
    """What :class:`ImageEncoder` returns.

    feature: ``B×feature_dim`` global feature (``None`` when the encoder has no FC layer).
    feature_map: ``B×C×2×2``, the last stage after its pool (C = ``stage_channels[-1]``).
    skips: five maps for U-Net decoders, coarsest last: the stem at 64², then stages 0–3 after their pools
        at 32², 16², 8², 4² (channels: stem, ``stage_channels[0..3]``).
    """

    feature: torch.Tensor | None
    feature_map: torch.Tensor
    skips: list[torch.Tensor]


class ImageEncoder(nn.Module):
    """2D encoder: ``B×3×128×128`` image in [0, 1] → :class:`EncoderOutput`.

    Args:
        stem_channels: channels of the stem (paper 96).
        stem_kernel: kernel of the first conv (paper 7).
        stem_stride: 1 = first conv at 128² then max-pool (paper); 2 = stride-2 first conv, no pool (cheap).
        stem_convs: extra 3×3 convs after the first one (paper 1: the conv3×3 96→96).
        linear_stem_and_plain: no activation after stem convs and inside ``plain`` stages (official code).
        stage_channels: output channels of the five stages (paper 128, 256, 256, 256, 256).
        stage_kinds: per stage, ``res`` (1×1 shortcut + ``block_convs`` 3×3 convs), ``plain``
            (``block_convs`` 3×3 convs), ``conv`` (one 3×3 conv + activation) or ``none`` (identity;
            its channels must equal the previous ones).
        block_convs: 3×3 convs per ``res``/``plain`` stage, an int or one per stage (paper 2).
        feature_dim: output of the final FC layer (paper 1024); ``None`` = no FC (S-Net needs none).
        norm: normalisation after each conv, ``none`` (paper), ``batch`` or ``group`` (see ``norm2d``).
    """

    def __init__(
        self,
        stem_channels: int = 96,
        stem_kernel: int = 7,
        stem_stride: int = 1,
        stem_convs: int = 1,
        linear_stem_and_plain: bool = True,
        stage_channels: Sequence[int] = (128, 256, 256, 256, 256),
        stage_kinds: Sequence[str] = ("res", "res", "plain", "res", "res"),
        block_convs: int | Sequence[int] = 2,
        feature_dim: int | None = 1024,
        norm: str = "none",
    ) -> None:
        super().__init__()
        stage_channels = per_stage(stage_channels, NUM_STAGES, "stage_channels")
        stage_kinds = tuple(str(k) for k in stage_kinds)
        if len(stage_kinds) != NUM_STAGES:
            raise ValueError(f"stage_kinds needs {NUM_STAGES} entries, got {len(stage_kinds)}: {stage_kinds}")
        bad = [k for k in stage_kinds if k not in STAGE_KINDS]
        if bad:
            raise ValueError(f"stage_kinds must be among {STAGE_KINDS}, got {bad}")
        convs = per_stage(block_convs, NUM_STAGES, "block_convs")
        if stem_stride not in (1, 2):
            raise ValueError(f"stem_stride must be 1 (conv at 128² + pool) or 2, got {stem_stride}")

        stem: list[nn.Module] = []
        for i in range(1 + stem_convs):
            stem.append(conv2d(3 if i == 0 else stem_channels, stem_channels, stem_kernel if i == 0 else 3,
                               stride=stem_stride if i == 0 else 1))
            stem.append(norm2d(norm, stem_channels))
            if not linear_stem_and_plain:
                stem.append(activation())
        if stem_stride == 1:
            stem.append(nn.MaxPool2d(2))
        self.stem = nn.Sequential(*stem)

        stages: list[nn.Module] = []
        channels = stem_channels
        for out, kind, n in zip(stage_channels, stage_kinds, convs):
            if kind == "res":
                block: nn.Module = ResBlock2d(channels, out, n, norm=norm)
            elif kind == "plain":
                block = PlainBlock2d(channels, out, n, linear=linear_stem_and_plain, norm=norm)
            elif kind == "conv":
                block = nn.Sequential(conv2d(channels, out, 3), norm2d(norm, out), activation())
            else:
                if out != channels:
                    raise ValueError(f"a 'none' stage keeps its channels: got {channels} -> {out}")
                block = nn.Identity()
            stages.append(nn.Sequential(block, nn.MaxPool2d(2)))
            channels = out
        self.stages = nn.ModuleList(stages)
        self.out_channels = channels
        self.skip_channels = (stem_channels, *stage_channels[:-1])
        self.feature_dim = feature_dim
        self.fc = None if feature_dim is None else nn.Linear(channels, feature_dim, bias=False)

    def forward(self, image: torch.Tensor) -> EncoderOutput:
        check_image(image)
        x = self.stem(image - 0.5)
        skips = [x]
        for stage in self.stages:
            x = stage(x)
            skips.append(x)
        feature_map = skips.pop()
        feature = None if self.fc is None else self.fc(feature_map.mean(dim=(2, 3)))
        return EncoderOutput(feature, feature_map, skips)


def build_encoder(encoder: dict | None, feature_dim: int | None) -> ImageEncoder:
    """An :class:`ImageEncoder` from a kwargs mapping (a Hydra node or dict; ``None`` = paper preset)."""
    kwargs = {} if encoder is None else {str(k): v for k, v in dict(encoder).items()}
    if "feature_dim" in kwargs:
        raise ValueError("set feature_dim on the net, not inside its encoder mapping")
    for key in ("stage_channels", "stage_kinds"):
        if key in kwargs:
            kwargs[key] = tuple(kwargs[key])
    if "block_convs" in kwargs and not isinstance(kwargs["block_convs"], int):
        kwargs["block_convs"] = tuple(kwargs["block_convs"])
    return ImageEncoder(**kwargs, feature_dim=feature_dim)
