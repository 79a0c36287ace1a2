"""What every per-category metric of :mod:`psvh.evaluation` shares: the input checks (shapes, dtypes, values,
category indices, thresholds; each error shows expected vs. actual) and the mean over the categories that have
samples (the paper's "Mean"; conventions in :mod:`psvh.evaluation.metrics`)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor


def _check_spatial(probs: Tensor, target: Tensor, spatial_dims: int, name: str) -> None:
    """probs/target: (B, 1, *spatial) or (B, *spatial), same shape."""
    ok = probs.ndim in (spatial_dims + 1, spatial_dims + 2) and (
        probs.ndim == spatial_dims + 1 or probs.shape[1] == 1)
    if not ok:
        lead = "D, D, D" if spatial_dims == 3 else "H, W"
        raise ValueError(f"{name} must have shape (B, 1, {lead}) or (B, {lead}), got {tuple(probs.shape)}")
    if not probs.is_floating_point():
        raise TypeError(f"{name} must be a floating tensor, got {probs.dtype}")
    if target.shape != probs.shape:
        raise ValueError(f"target must have the shape of {name} {tuple(probs.shape)}, got {tuple(target.shape)}")


def _check_category(category: Tensor, batch: int, num_categories: int, validate_values: bool) -> Tensor:
    """category: (B,) integer indices in [0, num_categories). Returns it as long."""
    if category.shape != (batch,):
        raise ValueError(f"category must have shape ({batch},), got {tuple(category.shape)}")
    if category.is_floating_point() or category.is_complex() or category.dtype == torch.bool:
        raise TypeError(f"category must be an integer tensor, got {category.dtype}")
    category = category.long()
    if validate_values and batch and (category.min() < 0 or category.max() >= num_categories):
        raise ValueError(f"category values must lie in [0, {num_categories}), got min {int(category.min())} "
                         f"and max {int(category.max())}")
    return category


def _check_probability_values(probs: Tensor, target: Tensor) -> None:
    if probs.numel() and not bool(((probs >= 0) & (probs <= 1)).all()):
        raise ValueError(f"probs must lie in [0, 1], got min {float(probs.min())} and max {float(probs.max())}")
    if target.dtype != torch.bool and target.numel() and not bool(((target == 0) | (target == 1)).all()):
        raise ValueError("target must be binary ({0, 1})")


def check_categories_and_thresholds(num_categories: int, thresholds: Sequence[float]) -> tuple[float, ...]:
    """num_categories ≥ 1 and a non-empty sequence of thresholds in [0, 1] → the thresholds as floats."""
    if num_categories < 1:
        raise ValueError(f"num_categories must be ≥ 1, got {num_categories}")
    thresholds = tuple(float(t) for t in thresholds)
    if not thresholds or not all(0.0 <= t <= 1.0 for t in thresholds):
        raise ValueError(f"thresholds must be a non-empty sequence in [0, 1], got {thresholds}")
    return thresholds


def _masked_mean(per_category: Tensor, count: Tensor) -> Tensor:
    """Mean over the categories with count > 0 along dim 0; NaN where none has samples."""
    has = (count > 0).reshape((-1,) + (1,) * (per_category.ndim - 1))
    total = torch.where(has, per_category, torch.zeros_like(per_category)).sum(0)
    return total / has.sum(0)
