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
        angle_head: ``direct`` (paper: 3 outputs, the angles in turns), ``circle`` (a (cos, sin) pair per
            angle, θ = atan2/2π: continuous on the circle) or ``bins`` (per angle ``angle_bins`` logits; θ is
            the circular mean of the bin centres under their softmax plus a residual of at most half a bin).
            A direct regressor of a periodic angle must jump somewhere on the circle, and from one view the
            azimuth is often ambiguous between a few modes; classification handles both: on the embedded
            data the azimuth's median error after 1,000 steps was 3.5° with 24 bins, against 30–85° for
            ``direct``/``circle``. The stages add a cross-entropy on the bins (:meth:`forward_with_logits`).
        angle_bins: bins per angle for ``angle_head=bins``.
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
        angle_head: str = "direct",
        angle_bins: int = 24,
    ) -> None:
        super().__init__()
        if num_categories < 1:
            raise ValueError(f"num_categories must be >= 1, got {num_categories}")
        mean = torch.as_tensor(list(pose_mean), dtype=torch.float32)
        scale = torch.as_tensor(list(pose_scale), dtype=torch.float32)
        if mean.shape != (POSE_DIM,) or scale.shape != (POSE_DIM,):
            raise ValueError(f"pose_mean and pose_scale need {POSE_DIM} values, got {tuple(mean.shape)} "
                             f"and {tuple(scale.shape)}")
        if angle_head not in ("direct", "circle", "bins"):
            raise ValueError(f"angle_head must be 'direct', 'circle' or 'bins', got {angle_head!r}")
        self.num_categories, self.angle_head = num_categories, angle_head
        self.angle_bins = int(angle_bins) if angle_head == "bins" else 0
        self.encoder = build_encoder(encoder, feature_dim)
        xavier_init_(self.encoder)
        self.angle_hidden = CategoryLinear(feature_dim, angle_hidden, num_categories)
        self.act = activation()
        outputs = {"direct": 3, "circle": 6, "bins": 3 * self.angle_bins + 3}[angle_head]
        self.angle_out = CategoryLinear(angle_hidden, outputs, num_categories, gain=head_init_gain)
        self.translation = CategoryLinear(feature_dim, 3, num_categories, gain=head_init_gain)
        self.register_buffer("pose_mean", mean)
        self.register_buffer("pose_scale", scale)

    def forward(self, image: torch.Tensor, category: torch.Tensor | None = None) -> torch.Tensor:
        return self.forward_with_logits(image, category)[0]

    def forward_with_logits(self, image: torch.Tensor, category: torch.Tensor | None = None):
        """``(pose B×6, angle_logits B×3×angle_bins or None)``; the logits exist for ``angle_head=bins``."""
        if self.num_categories > 1:
            if category is None:
                raise ValueError(f"PNet has {self.num_categories} per-category heads: pass category (B,) long")
            if category.shape != (image.shape[0],) or category.dtype != torch.long:
                raise ValueError(f"category: expected a long tensor of shape {image.shape[0]}, got "
                                 f"{category.dtype} of shape {tuple(category.shape)}")
        f = self.encoder(image).feature
        angles = self.angle_out(self.act(self.angle_hidden(f, category)), category).float()
        translation = self.translation(f, category).float()
        pose = self.pose_mean + self.pose_scale * torch.cat([angles[:, :3], translation], dim=1)
        logits = None
        if self.angle_head == "circle":
            # (cos, sin) around the unit vector of pose_mean's angles, so an untrained net predicts pose_mean
            mean = self.pose_mean[:3] * (2 * math.pi)
            c = torch.cos(mean) + angles[:, 0::2]
            s = torch.sin(mean) + angles[:, 1::2]
            theta = torch.remainder(torch.atan2(s, c) / (2 * math.pi), 1.0)
            pose = torch.cat([theta, pose[:, 3:]], dim=1)
        elif self.angle_head == "bins":
            K = self.angle_bins
            logits = angles[:, : 3 * K].view(-1, 3, K)
            # the bins learn from their cross-entropy only: a near-uniform softmax has a circular mean of
            # length ≈ 0, whose atan2 gradient would explode; regression losses reach θ through the residual
            prob = torch.softmax(logits.detach(), dim=-1)
            centres = (torch.arange(K, device=image.device, dtype=prob.dtype) + 0.5) * (2 * math.pi / K)
            mean = torch.atan2((prob * centres.sin()).sum(-1), (prob * centres.cos()).sum(-1)) / (2 * math.pi)
            residual = torch.tanh(angles[:, 3 * K:]) * (0.5 / K)
            theta = torch.remainder(mean + residual, 1.0)
            pose = torch.cat([theta, pose[:, 3:]], dim=1)
        return pose, logits
