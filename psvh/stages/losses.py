"""Training losses (paper eq. 1–2). Units and frames: :mod:`psvh.geometry`."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from psvh.geometry import wrap_turns


def occupancy_bce(logits: Tensor, target: Tensor) -> Tensor:
    """Mean binary cross-entropy over voxels or pixels (eq. 1), from logits, computed in float32."""
    return F.binary_cross_entropy_with_logits(logits.float(), target.float())


def pose_l1(pred: Tensor, target: Tensor, alpha: float, beta: float, gamma: float) -> dict[str, Tensor]:
    """Eq. 2 with wrap-aware angles: α Σ|θi − θi*| (turns, 0.98 vs 0.02 is 0.04 apart) + β Σ|t_j − t_j*|
    (pixels) + γ |t_Z − t_Z*| (grid units). pred, target: (B, 6). Returns the total and each term (batch means).
    """
    pred, target = pred.float(), target.float()
    angle = wrap_turns(pred[:, :3] - target[:, :3]).abs().sum(-1).mean()
    uv = (pred[:, 3:5] - target[:, 3:5]).abs().sum(-1).mean()
    depth = (pred[:, 5] - target[:, 5]).abs().mean()
    return {"pose": alpha * angle + beta * uv + gamma * depth, "pose_angle": angle, "pose_uv": uv,
            "pose_depth": depth}


def angle_bin_ce(logits: Tensor | None, target: Tensor) -> Tensor | None:
    """Cross-entropy of P-Net's angle bins (B, 3, K) against the bins of the GT angles (B, 6 pose; turns),
    or None for a P-Net without bins."""
    if logits is None:
        return None
    K = logits.shape[-1]
    # a non-finite target is reported by the stage's finite check on the pose term; keep this one defined
    bins = torch.remainder(torch.floor(target[:, :3].float().nan_to_num(0.0, 0.0, 0.0) * K), K).long()
    return F.cross_entropy(logits.float().reshape(-1, K), bins.reshape(-1))
