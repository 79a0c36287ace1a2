"""Building blocks shared by the PSVH sub-networks.

All blocks follow the authors' TensorFlow demo (SPEC §2): leaky ReLU with slope 0.2, no normalisation
layers, Xavier-uniform weights and zero biases (:func:`xavier_init_`). Tensors are NCHW (2D) or NCDHW (3D);
every block keeps the spatial size unless it says otherwise. Everything here is autocast-safe: only
convolutions, transposed convolutions, linear layers, max-pooling, leaky ReLU and additions are used, all of
which have fast bfloat16 kernels on CPU (oneDNN) and GPU.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, TypedDict

import torch
from torch import nn

NEGATIVE_SLOPE = 0.2


def channels_last_(module: nn.Module) -> nn.Module:
    """Store every 4-D weight channels-last (NHWC) and every 5-D weight channels-last-3d (NDHWC), in place.

    Convolutions then run in oneDNN's (CPU) and cuDNN's (GPU) native layout without a reorder per call, and
    their outputs follow the weights' layout, so inputs may stay NCHW. Values, shapes and state-dict keys are
    unchanged; ``load_state_dict`` copies into the existing layout. Measured on the 2-core CPU (bf16 autocast,
    batch 32): a cpu-preset coarse training step 387 → 214 ms, the paper preset's forward 2.3× faster.
    """
    for param in module.parameters():
        if param.dim() == 4:
            param.data = param.data.contiguous(memory_format=torch.channels_last)
        elif param.dim() == 5:
            param.data = param.data.contiguous(memory_format=torch.channels_last_3d)
    return module


def activation() -> nn.Module:
    """Leaky ReLU with slope 0.2, the only non-linearity of the official code (besides its decoders' ReLU)."""
    return nn.LeakyReLU(NEGATIVE_SLOPE)


def conv2d(in_channels: int, out_channels: int, kernel: int = 3, stride: int = 1, bias: bool = True) -> nn.Conv2d:
    """2D convolution with 'same' padding for odd kernels (output size = input size / stride)."""
    return nn.Conv2d(in_channels, out_channels, kernel, stride=stride, padding=kernel // 2, bias=bias)


def conv3d(in_channels: int, out_channels: int, kernel: int = 3, stride: int = 1, bias: bool = True) -> nn.Conv3d:
    """3D convolution with 'same' padding for odd kernels (output size = input size / stride)."""
    return nn.Conv3d(in_channels, out_channels, kernel, stride=stride, padding=kernel // 2, bias=bias)


def upconv2d(in_channels: int, out_channels: int, kernel: int = 3, bias: bool = True) -> nn.ConvTranspose2d:
    """Stride-2 transposed 2D convolution that exactly doubles H and W (TF 'SAME'), kernel 3 or 4."""
    if kernel not in (3, 4):
        raise ValueError(f"upconv2d kernel must be 3 or 4, got {kernel}")
    return nn.ConvTranspose2d(
        in_channels, out_channels, kernel, stride=2, padding=1, output_padding=1 if kernel == 3 else 0, bias=bias
    )


def upconv3d(in_channels: int, out_channels: int, bias: bool = True) -> nn.ConvTranspose3d:
    """Stride-2 transposed 3³ convolution that exactly doubles D, H and W (TF 'SAME')."""
    return nn.ConvTranspose3d(in_channels, out_channels, 3, stride=2, padding=1, output_padding=1, bias=bias)


NORMS = ("none", "batch", "group")


def norm2d(kind: str, channels: int) -> nn.Module:
    """Normalisation after a 2D conv: ``none`` (the official code), ``batch`` or ``group`` (8 groups).
    The ``cpu`` preset normalises its encoders: without it these plain nets need tens of thousands of steps
    to learn the azimuth, far beyond a laptop budget."""
    if kind == "none":
        return nn.Identity()
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    if kind == "group":
        return nn.GroupNorm(min(8, channels), channels)
    raise ValueError(f"norm must be one of {NORMS}, got {kind!r}")


class ResBlock2d(nn.Module):
    """Encoder residual block: ``lrelu(conv1x1(x)) + [lrelu(conv3x3)]×convs (x)``.

    Shape: ``B×in_channels×H×W -> B×out_channels×H×W``.
    """

    def __init__(self, in_channels: int, out_channels: int, convs: int = 2, norm: str = "none") -> None:
        super().__init__()
        if convs < 1:
            raise ValueError(f"ResBlock2d needs at least one 3x3 conv, got convs={convs}")
        self.shortcut = nn.Sequential(conv2d(in_channels, out_channels, 1), norm2d(norm, out_channels), activation())
        layers: list[nn.Module] = []
        for i in range(convs):
            layers += [conv2d(in_channels if i == 0 else out_channels, out_channels, 3), norm2d(norm, out_channels),
                       activation()]
        self.body = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.shortcut(x) + self.body(x)


class PlainBlock2d(nn.Sequential):
    """``convs`` plain 3×3 convolutions; ``linear=True`` drops the activations (as in the official code,
    whose 16² stage and 128² stem have none). Shape: ``B×in×H×W -> B×out×H×W``."""

    def __init__(self, in_channels: int, out_channels: int, convs: int = 2, linear: bool = False,
                 norm: str = "none") -> None:
        layers: list[nn.Module] = []
        for i in range(convs):
            layers += [conv2d(in_channels if i == 0 else out_channels, out_channels, 3), norm2d(norm, out_channels)]
            if not linear:
                layers.append(activation())
        super().__init__(*layers)


class UpBlock3d(nn.Module):
    """3D decoder block of the official code: ``d0 = lrelu(up(x))``, then ``convs`` 3³ convs on ``d0``, and
    the output ``d0 + last`` (just ``d0`` when ``convs == 0``).

    ``upsample=True``: ``up`` is a stride-2 transposed 3³ conv, ``B×in×D×H×W -> B×out×2D×2H×2W``.
    ``upsample=False``: ``up`` is a 3³ conv, the size is kept (the official stride-1 "head" block).
    """

    def __init__(self, in_channels: int, out_channels: int, convs: int = 2, upsample: bool = True) -> None:
        super().__init__()
        if convs < 0:
            raise ValueError(f"UpBlock3d convs must be >= 0, got {convs}")
        up = upconv3d(in_channels, out_channels) if upsample else conv3d(in_channels, out_channels, 3)
        self.up = nn.Sequential(up, activation())
        layers: list[nn.Module] = []
        for _ in range(convs):
            layers += [conv3d(out_channels, out_channels, 3), activation()]
        self.body = nn.Sequential(*layers) if layers else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        d0 = self.up(x)
        return d0 if self.body is None else d0 + self.body(d0)


class Decoder3dOptions(TypedDict, total=False):
    """Keyword arguments shared by the two 3-D decoders, V-Net's :class:`~psvh.nets.vnet.VoxelDecoder` and
    :class:`~psvh.nets.rnet.RNet` (paper values in :data:`DECODER_3D_DEFAULTS`).

    * ``block_convs``: 3³ convs after each stride-2 up-conv, an int or one per up-block (paper 2).
    * ``head_channels``: channels of the stride-1 block at 32³ (paper 16); 0 = no head block.
    * ``head_convs``: 3³ convs inside the head block (paper 3).
    * ``subvoxel``: no 32³ stage: the last 3³ conv gives 8 logits per 16³ cell, one per voxel of its 2³ block
      (3-D pixel shuffle, :func:`depth_to_space_3d`); each net says what else it changes (paper false).
      ``true`` is a block edge of 2; an int gives the edge itself (:func:`subvoxel_factor`: 1 = false, 2, or 4 =
      64 logits per 8³ cell, V-Net only).
    """

    block_convs: int | Sequence[int]
    head_channels: int
    head_convs: int
    subvoxel: bool | int


DECODER_3D_DEFAULTS = Decoder3dOptions(block_convs=2, head_channels=16, head_convs=3, subvoxel=False)


def decoder_3d_options(owner: str, options: Mapping[str, Any]) -> Decoder3dOptions:
    """``options`` over :data:`DECODER_3D_DEFAULTS`; an unknown name raises ``TypeError`` naming the known ones."""
    unknown = sorted(set(options) - set(DECODER_3D_DEFAULTS))
    if unknown:
        raise TypeError(f"{owner} got unexpected keyword argument(s) {unknown}; its 3-D decoder options are "
                        f"{list(DECODER_3D_DEFAULTS)}")
    return Decoder3dOptions(**{**DECODER_3D_DEFAULTS, **options})


def subvoxel_factor(subvoxel: bool | int, owner: str, allowed: Sequence[int] = (1, 2, 4)) -> int:
    """The edge ``f`` of the voxel block one cell of a decoder's last stage predicts (``f³`` logits per cell, a
    ``(32/f)³`` last stage): ``false`` → 1 (a 32³ stage, one logit per voxel), ``true`` → 2, or the int itself.
    Raises ``ValueError`` naming ``owner`` for a value outside ``allowed``."""
    factor = (2 if subvoxel else 1) if isinstance(subvoxel, bool) else subvoxel
    if not isinstance(factor, int) or factor not in allowed:
        raise ValueError(f"{owner}: subvoxel={subvoxel!r}; use false, true (= 2) or one of {list(allowed)}")
    return factor


def decoder_3d_head(in_channels: int, options: Decoder3dOptions) -> tuple[nn.Module, nn.Conv3d]:
    """The last two modules of a 3-D decoder, created in this order: the stride-1 head block
    (:class:`UpBlock3d`, ``nn.Identity`` when ``head_channels`` is 0), and the 3³ conv to one logit per voxel
    (``f³`` per cell, ``f`` = :func:`subvoxel_factor`). Shape: ``B×in_channels×D×H×W -> B×f³×D×H×W``."""
    head_channels = options["head_channels"]
    head = (UpBlock3d(in_channels, head_channels, options["head_convs"], upsample=False) if head_channels > 0
            else nn.Identity())
    factor = subvoxel_factor(options["subvoxel"], "3-D decoder head")
    return head, conv3d(head_channels if head_channels > 0 else in_channels, factor**3, 3)


def space_to_depth_3d(x: torch.Tensor, factor: int = 2) -> torch.Tensor:
    """``B×C×D×H×W -> B×(C·f³)×(D/f)×(H/f)×(W/f)``: each f³ cell's voxels become channels (lossless).

    Channel order: ``c·f³ + (i·f + j)·f + k`` for the voxel at offset (i, j, k) inside the cell. Inverse of
    :func:`depth_to_space_3d`.
    """
    B, C, D, H, W = x.shape
    f = factor
    if D % f or H % f or W % f:
        raise ValueError(f"space_to_depth_3d: size {D}×{H}×{W} is not divisible by {f}")
    # NCDHW out: writing channels-last-3d here (the layout R-Net's first conv reads) saves that conv a reorder
    # but gathers f-strided voxels into each output row, and measured 3-6 % slower refine steps (one thread).
    x = x.reshape(B, C, D // f, f, H // f, f, W // f, f).permute(0, 1, 3, 5, 7, 2, 4, 6)
    return x.reshape(B, C * f**3, D // f, H // f, W // f)


def depth_to_space_3d(x: torch.Tensor, factor: int = 2) -> torch.Tensor:
    """``B×(C·f³)×D×H×W -> B×C×fD×fH×fW`` (3-D pixel shuffle), the inverse of :func:`space_to_depth_3d`."""
    B, Cf, D, H, W = x.shape
    f = factor
    if Cf % f**3:
        raise ValueError(f"depth_to_space_3d: {Cf} channels are not a multiple of {f}³")
    C = Cf // f**3
    # Read through the channels-last-3d view: a conv's output under channels_last_ weights is in that layout, so
    # the reshape below is a view and the shuffle costs one copy instead of two (NCDHW input: two, as before).
    x = x.permute(0, 2, 3, 4, 1).reshape(B, D, H, W, C, f, f, f).permute(0, 4, 1, 5, 2, 6, 3, 7)
    return x.reshape(B, C, D * f, H * f, W * f)


def per_stage(value: int | Sequence[int], stages: int, name: str) -> tuple[int, ...]:
    """Broadcast an int to ``stages`` entries, or check that a sequence has exactly ``stages`` entries."""
    if isinstance(value, int):
        return (value,) * stages
    values = tuple(int(v) for v in value)
    if len(values) != stages:
        raise ValueError(f"{name} needs {stages} entries (one per stage), got {len(values)}: {values}")
    return values


def check_shape(x: torch.Tensor, expected: Sequence[int | None], name: str) -> None:
    """Raise ``ValueError`` unless ``x.shape`` matches ``expected`` (``None`` = any size on that axis)."""
    shape = tuple(x.shape)
    ok = len(shape) == len(expected) and all(e is None or e == s for e, s in zip(expected, shape))
    if not ok:
        want = "×".join("B" if i == 0 and e is None else ("*" if e is None else str(e)) for i, e in enumerate(expected))
        raise ValueError(f"{name}: expected shape {want}, got {'×'.join(map(str, shape)) or 'scalar'}")


def check_image(image: torch.Tensor) -> None:
    """Every net takes ``B×3×128×128`` float images in [0, 1]."""
    check_shape(image, (None, 3, 128, 128), "image")
    if not image.is_floating_point():
        raise TypeError(f"image: expected a floating-point tensor in [0, 1], got dtype {image.dtype}")


@torch.no_grad()
def xavier_init_(module: nn.Module) -> nn.Module:
    """Xavier-uniform weights and zero biases for every conv, transposed conv and linear layer (in place)."""
    for m in module.modules():
        if isinstance(m, (nn.Conv2d, nn.Conv3d, nn.ConvTranspose2d, nn.ConvTranspose3d, nn.Linear)):
            nn.init.xavier_uniform_(m.weight)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
    return module
