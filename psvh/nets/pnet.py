"""P-Net: the 6-D pose ``[θ1, θ2, θ3, t_u, t_v, t_Z]`` from one image (SPEC §2).

Paper preset: the 2D encoder's FC-1024 feature f; angles = W2·lrelu(W1·f) (1024→512→3), translation = W·f
(1024→3), no biases, one head per category (synset) as in the official code.

Output units: θ in normalised turns (period 1; output unconstrained, the loss wraps it), t_u and t_v in
pixels of the 128² image, t_Z in unit-grid units (the geometry module documents the convention). The raw
head output is de-normalised as ``pose_mean + pose_scale · raw`` so that an untrained net already predicts a
plausible pose, and the last layers start small (``head_init_gain``), so it starts near ``pose_mean``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import torch
from torch import nn

from psvh.nets.blocks import activation, xavier_init_
from psvh.nets.encoder import build_encoder

POSE_DIM = 6
DEFAULT_POSE_MEAN = (0.5, 0.5, 0.5, 0.0, 0.0, 2.0)
DEFAULT_POSE_SCALE = (0.25, 0.25, 0.25, 5.0, 5.0, 0.5)


class CategoryLinear(nn.Module):
    """``num_categories`` independent linear layers evaluated as one GEMM, the row of ``category`` kept.

    Shape: ``x B×in``, ``category B`` (long, in [0, num_categories)) → ``B×out``. With one category the
    index may be ``None``.
    """

    def __init__(self, in_features: int, out_features: int, num_categories: int = 1, bias: bool = False,
                 gain: float = 1.0) -> None:
        super().__init__()
        self.num_categories = num_categories
        self.out_features = out_features
        self.linear = nn.Linear(in_features, num_categories * out_features, bias=bias)
        with torch.no_grad():  # Xavier per head, not over the stacked K·out rows
            bound = gain * math.sqrt(6.0 / (in_features + out_features))
            self.linear.weight.uniform_(-bound, bound)
            if bias:
                self.linear.bias.zero_()

    def forward(self, x: torch.Tensor, category: torch.Tensor | None) -> torch.Tensor:
        y = self.linear(x)
        if self.num_categories == 1:
            return y
        y = y.view(x.shape[0], self.num_categories, self.out_features)
        index = category.view(-1, 1, 1).expand(-1, 1, self.out_features)
        return y.gather(1, index).squeeze(1)


class PNet(nn.Module):
    """Image (+ category) → pose.

    Shape: ``image B×3×128×128`` in [0, 1], ``category B`` long or ``None`` → ``B×6``
    ``[θ1, θ2, θ3 (turns), t_u, t_v (px), t_Z (grid units)]``.

    Args:
        encoder: :class:`~psvh.nets.encoder.ImageEncoder` kwargs (``None`` = paper encoder).
        feature_dim: encoder FC size (paper 1024).
        angle_hidden: hidden width of the angle head (paper 512).
        num_categories: 1 = one shared head; K > 1 = one head per category, chosen by ``category``.
        pose_mean, pose_scale: de-normalisation of the raw head output (buffers, saved with the weights).
        head_init_gain: scale of the Xavier bound of the two output layers, so an untrained net outputs
            ``pose_mean`` ± a small fraction of ``pose_scale``.
    """

    def __init__(
        self,
        encoder: Mapping | None = None,
        feature_dim: int = 1024,
        angle_hidden: int = 512,
        num_categories: int = 1,
        pose_mean: Sequence[float] = DEFAULT_POSE_MEAN,
        pose_scale: Sequence[float] = DEFAULT_POSE_SCALE,
        head_init_gain: float = 0.1,
    ) -> None:
        super().__init__()
        if num_categories < 1:
            raise ValueError(f"num_categories must be >= 1, got {num_categories}")
        mean = torch.as_tensor(list(pose_mean), dtype=torch.float32)
        scale = torch.as_tensor(list(pose_scale), dtype=torch.float32)
        if mean.shape != (POSE_DIM,) or scale.shape != (POSE_DIM,):
            raise ValueError(f"pose_mean and pose_scale need {POSE_DIM} values, got {tuple(mean.shape)} "
                             f"and {tuple(scale.shape)}")
        self.num_categories = num_categories
        self.encoder = build_encoder(encoder, feature_dim)
        xavier_init_(self.encoder)
        self.angle_hidden = CategoryLinear(feature_dim, angle_hidden, num_categories)
        self.act = activation()
        self.angle_out = CategoryLinear(angle_hidden, 3, num_categories, gain=head_init_gain)
        self.translation = CategoryLinear(feature_dim, 3, num_categories, gain=head_init_gain)
        self.register_buffer("pose_mean", mean)
        self.register_buffer("pose_scale", scale)

    def forward(self, image: torch.Tensor, category: torch.Tensor | None = None) -> torch.Tensor:
        if self.num_categories > 1:
            if category is None:
                raise ValueError(f"PNet has {self.num_categories} per-category heads: pass category (B,) long")
            if category.shape != (image.shape[0],) or category.dtype != torch.long:
                raise ValueError(f"category: expected a long tensor of shape {image.shape[0]}, got "
                                 f"{category.dtype} of shape {tuple(category.shape)}")
        f = self.encoder(image).feature
        angles = self.angle_out(self.act(self.angle_hidden(f, category)), category)
        raw = torch.cat([angles, self.translation(f, category)], dim=1)
        return self.pose_mean + self.pose_scale * raw.float()
