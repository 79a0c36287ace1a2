"""Voxel and silhouette IoU (paper Tables 1 and 3), per sample and per category.

IoU of one sample at threshold ``t``: ``|{p ≥ t} ∧ gt| / |{p ≥ t} ∨ gt|``, 1 when both sets are empty, counted in
float64; the two labelled means, DDP reduction and the 0-d caveat of ``compute()`` are stated once in
:mod:`psvh.evaluation.metrics`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor
from torchmetrics import Metric

from psvh.evaluation.common import (_check_category, _check_probability_values, _check_spatial, _masked_mean,
                                    check_categories_and_thresholds)

R2N2_VOXEL_THRESHOLD = 0.4
DEFAULT_VOXEL_THRESHOLDS = (0.2, 0.3, 0.4, 0.5)


# ---------------------------------------------------------------------------------------------- per sample
def per_sample_iou(probs: Tensor, target: Tensor, thresholds: Tensor | Sequence[float]) -> Tensor:
    """IoU of every sample at every threshold.

    probs: (B, ...) floating probabilities; target: same shape, binary (nonzero = occupied, bool allowed);
    thresholds: (T,). Returns (B, T) float: ``|{p ≥ t} ∧ gt| / |{p ≥ t} ∨ gt|``, 1 where both sets are empty.
    The comparison is done in ``probs``' dtype, so ``p = t`` counts as occupied for any float precision.
    """
    if probs.shape != target.shape:
        raise ValueError(f"probs and target must have the same shape, got {tuple(probs.shape)} and "
                         f"{tuple(target.shape)}")
    if not probs.is_floating_point():
        raise TypeError(f"probs must be a floating tensor, got {probs.dtype}")
    return _iou_float64(*_binarize(probs, target, thresholds)).to(torch.get_default_dtype())


def _binarize(probs: Tensor, target: Tensor, thresholds: Tensor | Sequence[float]) -> tuple[Tensor, Tensor]:
    """(B, ...) probs and target → pred (B, T, N) = probs ≥ t in probs' dtype, gt (B, 1, N) bool."""
    thr = torch.as_tensor(thresholds, dtype=probs.dtype, device=probs.device).reshape(-1)
    pred = probs.reshape(probs.shape[0], 1, -1) >= thr[None, :, None]
    gt = target.reshape(target.shape[0], 1, -1).to(torch.bool)
    return pred, gt


def _iou_float64(pred: Tensor, gt: Tensor) -> Tensor:
    """pred (B, T, N) and gt (B, 1, N) bool → (B, T) float64 IoU, 1 where the union is empty."""
    inter = (pred & gt).sum(-1)
    union = (pred | gt).sum(-1)
    iou = inter.to(torch.float64) / union.clamp(min=1).to(torch.float64)
    return torch.where(union > 0, iou, torch.ones_like(iou))


def per_sample_voxel_iou(probs: Tensor, target: Tensor, threshold: float = R2N2_VOXEL_THRESHOLD) -> Tensor:
    """Voxel IoU per sample at one threshold (3D-R2N2: ``p ≥ 0.4``).

    probs: (B, 1, D, D, D) or (B, D, D, D) occupancy probabilities in [0, 1]; target: same shape, {0, 1}.
    Returns (B,); 1 where prediction and ground truth are both empty.
    """
    _check_spatial(probs, target, 3, "probs")
    return per_sample_iou(probs, target, [threshold])[:, 0]


# ------------------------------------------------------------------------------------------- per category
class _CategoryMeanIoU(Metric):
    """Per-category mean IoU at T thresholds, for samples with ``spatial_dims`` spatial axes."""

    is_differentiable = False
    higher_is_better = True
    full_state_update = False

    iou_sum: Tensor
    count: Tensor

    def __init__(self, num_categories: int, thresholds: Sequence[float], spatial_dims: int,
                 validate_args: bool = True, **kwargs) -> None:
        super().__init__(**kwargs)
        thresholds = check_categories_and_thresholds(num_categories, thresholds)
        self.num_categories = num_categories
        self.thresholds = thresholds
        self.spatial_dims = spatial_dims
        self.validate_args = validate_args
        T = len(thresholds)
        self.add_state("iou_sum", torch.zeros(num_categories, T, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", torch.zeros(num_categories, dtype=torch.long), dist_reduce_fx="sum")

    def update(self, probs: Tensor, target: Tensor, category: Tensor) -> None:
        _check_spatial(probs, target, self.spatial_dims, "probs")
        category = _check_category(category, probs.shape[0], self.num_categories, self.validate_args)
        if self.validate_args:
            _check_probability_values(probs, target)
        iou = _iou_float64(*_binarize(probs, target, self.thresholds))  # (B, T)
        self.iou_sum.index_add_(0, category, iou)
        self.count += torch.bincount(category, minlength=self.num_categories)

    def _compute_tables(self) -> tuple[Tensor, Tensor, Tensor]:
        """(C, T) per-category means (NaN where empty), (T,) mean over non-empty categories and (T,) mean over
        all samples (NaN before any sample)."""
        dtype = torch.get_default_dtype()
        per_category = (self.iou_sum / self.count[:, None]).to(dtype)
        sample_mean = (self.iou_sum.sum(0) / self.count.sum()).to(dtype)
        return per_category, _masked_mean(per_category, self.count), sample_mean


class VoxelIoU(_CategoryMeanIoU):
    """Voxel IoU per category at several thresholds (paper Table 1 uses 0.4).

    ``update(probs, target, category)``: probs (B, 1, D, D, D) or (B, D, D, D) occupancy probabilities in
    [0, 1], target the same shape in {0, 1}, category (B,) long in [0, num_categories).

    ``compute()`` → ``{"per_category": (C, T) mean IoU (NaN where a category has no samples), "count": (C,),
    "mean": (T,) mean of the per-category means over categories with samples (the paper's "Mean"),
    "sample_mean": (T,) mean over all samples (Pix2Vox's "overall"), "thresholds": (T,)}``.
    ``validate_args=False`` skips the value checks (each costs a device sync), keeping the shape checks.
    """

    def __init__(self, num_categories: int, thresholds: Sequence[float] = DEFAULT_VOXEL_THRESHOLDS,
                 validate_args: bool = True, **kwargs) -> None:
        super().__init__(num_categories, thresholds, spatial_dims=3, validate_args=validate_args, **kwargs)

    def compute(self) -> dict[str, Tensor]:
        per_category, mean, sample_mean = self._compute_tables()
        return {"per_category": per_category, "count": self.count.clone(), "mean": mean, "sample_mean": sample_mean,
                "thresholds": torch.tensor(self.thresholds, device=self.count.device)}


class SilhouetteIoU(_CategoryMeanIoU):
    """Silhouette IoU per category at one threshold (paper Table 3: 0.959 mean).

    ``update(probs, target, category)``: probs (B, 1, H, W) or (B, H, W) in [0, 1], target the same shape in
    {0, 1}, category (B,) long.

    ``compute()`` → ``{"per_category": (C,) mean IoU (NaN where empty), "count": (C,), "mean": () mean of the
    per-category means over categories with samples, "sample_mean": () mean over all samples, "threshold": ()}``.
    """

    def __init__(self, num_categories: int, threshold: float = 0.5, validate_args: bool = True,
                 **kwargs) -> None:
        super().__init__(num_categories, (threshold,), spatial_dims=2, validate_args=validate_args, **kwargs)
        self.threshold = float(threshold)

    def compute(self) -> dict[str, Tensor]:
        per_category, mean, sample_mean = self._compute_tables()
        return {"per_category": per_category[:, 0], "count": self.count.clone(), "mean": mean[0],
                "sample_mean": sample_mean[0],
                "threshold": torch.tensor(self.threshold, device=self.count.device)}
