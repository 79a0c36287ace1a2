"""Evaluation metrics (paper Tables 1–3): voxel IoU, silhouette IoU, pose error, averaged per category.

All metrics are :class:`torchmetrics.Metric` subclasses whose states carry a ``dist_reduce_fx``, so ``compute()``
gives the same result under DDP as in one process over all data. ``update`` is batched (no loops over samples).

* **Two means, labelled.** Every metric keeps per-category sums; ``mean`` is the mean of the per-category means
  over the categories that have samples (the paper's "Mean" column, the default everywhere) and ``sample_mean``
  the mean over all samples (Pix2Vox's "overall"). They coincide only on a balanced split. A category with no
  samples reads NaN and is left out of ``mean``. :class:`PoseError` names them ``<error>_category_mean_<unit>``
  and ``<error>_sample_mean_<unit>`` (e.g. ``rotation_category_mean_deg``).
* **IoU** of one sample at threshold ``t``: ``|{p ≥ t} ∧ gt| / |{p ≥ t} ∨ gt|``, with IoU = 1 when prediction
  and ground truth are both empty. 3D-R2N2 and the paper use ``p ≥ 0.4`` for voxels (SPEC §5–§6).
* **Pose error** (Table 3): rotation error = geodesic angle (degrees) between R(pred) and R(gt); translation
  error = ‖t_pred − t_gt‖ / ‖t_gt‖ · 100 (percent), with ``(R, t)`` from :func:`psvh.geometry.pose_to_rt`
  (pose layout and frames are defined in :mod:`psvh.geometry`). Both are computed in float64.

``compute()`` returns plain dicts of tensors; callers that log scalars pick entries (e.g. ``out["mean"][i]``).
torchmetrics squeezes every 1-element tensor of a ``compute()`` result to 0-d, so with one category or one
threshold the ``(C,)``/``(T,)`` entries come back as 0-d tensors.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor
from torchmetrics import Metric
from torchmetrics.utilities import dim_zero_cat

from psvh.geometry import pose_to_rt, rotation_geodesic_deg

R2N2_VOXEL_THRESHOLD = 0.4
DEFAULT_VOXEL_THRESHOLDS = (0.2, 0.3, 0.4, 0.5)


# ----------------------------------------------------------------------------------------------- helpers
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


def _row_medians(values: Tensor, rows: Tensor, num_rows: int) -> Tensor:
    """Median of ``values`` (N,) within each row index ``rows`` (N,) in [0, num_rows) → (num_rows,), NaN where a
    row is empty. The median of an even count is the mean of the two middle values (as numpy)."""
    counts = torch.bincount(rows, minlength=num_rows)
    if values.numel() == 0:
        return torch.full((num_rows,), float("nan"), dtype=values.dtype, device=values.device)
    order = torch.argsort(rows, stable=True)  # group by row, keep order inside a row
    rows_sorted = rows[order]
    starts = torch.cumsum(counts, 0) - counts
    rank = torch.arange(values.numel(), device=values.device) - starts[rows_sorted]
    padded = torch.full((num_rows, int(counts.max())), float("inf"), dtype=values.dtype, device=values.device)
    padded[rows_sorted, rank] = values[order]
    padded = padded.sort(dim=1).values  # +inf padding sorts last
    lo = ((counts - 1).clamp(min=0) // 2)[:, None]
    hi = (counts // 2).clamp(max=padded.shape[1] - 1)[:, None]
    med = 0.5 * (padded.gather(1, lo) + padded.gather(1, hi))[:, 0]
    return torch.where(counts > 0, med, torch.full_like(med, float("nan")))


# -------------------------------------------------------------------------------------------------- IoU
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


# ------------------------------------------------------------------------------------------------- pose
def pose_errors(pose_pred: Tensor, pose_gt: Tensor, K: Tensor) -> tuple[Tensor, Tensor]:
    """Per-sample pose errors in float64.

    pose_pred, pose_gt: (B, 6) poses ``[θ1, θ2, θ3, t_u, t_v, t_Z]`` (turns, pixels, grid units; see
    :mod:`psvh.geometry`); K: (B, 3, 3) intrinsics of the image. Returns rotation error (B,) in degrees and
    translation error (B,) in percent of ‖t_gt‖.
    """
    B = pose_pred.shape[0]
    if pose_pred.shape != (B, 6) or pose_gt.shape != (B, 6):
        raise ValueError(f"pose_pred and pose_gt must have shape (B, 6), got {tuple(pose_pred.shape)} and "
                         f"{tuple(pose_gt.shape)}")
    if K.shape != (B, 3, 3):
        raise ValueError(f"K must have shape ({B}, 3, 3), got {tuple(K.shape)}")
    K = K.to(torch.float64)
    R_pred, t_pred = pose_to_rt(pose_pred.to(torch.float64), K)
    R_gt, t_gt = pose_to_rt(pose_gt.to(torch.float64), K)
    rotation = rotation_geodesic_deg(R_pred, R_gt)
    translation = torch.linalg.vector_norm(t_pred - t_gt, dim=-1) / torch.linalg.vector_norm(t_gt, dim=-1) * 100
    return rotation, translation


class PoseError(Metric):
    """Rotation (degrees) and translation (percent) error of predicted poses, overall and per category.

    ``update(pose_pred, pose_gt, K, category)``: see :func:`pose_errors`; category (B,) long. Per-sample errors
    are kept (``cat``-reduced list states) because medians need them.

    ``compute()`` → () tensors: ``rotation_category_mean_deg`` / ``translation_category_mean_pct``, the mean of
    the per-category means over categories with samples (the paper's Table 3 "Mean"); ``rotation_sample_mean_deg``
    / ``translation_sample_mean_pct``, the mean over all samples; ``rotation_median_deg`` /
    ``translation_median_pct``, the median over all samples. (C,) tensors, NaN where empty:
    ``rotation_mean_deg_per_category``, ``rotation_median_deg_per_category`` and the translation twins; and
    ``count`` (C,). (Before the two means were labelled, ``rotation_mean_deg`` / ``translation_mean_pct`` held
    the sample mean; those names are gone so that no file reads one mean as the other.)
    """

    is_differentiable = False
    higher_is_better = False
    full_state_update = False

    def __init__(self, num_categories: int, validate_args: bool = True, **kwargs) -> None:
        super().__init__(**kwargs)
        if num_categories < 1:
            raise ValueError(f"num_categories must be ≥ 1, got {num_categories}")
        self.num_categories = num_categories
        self.validate_args = validate_args
        self.add_state("rotation_err", [], dist_reduce_fx="cat")
        self.add_state("translation_err", [], dist_reduce_fx="cat")
        self.add_state("category", [], dist_reduce_fx="cat")

    def update(self, pose_pred: Tensor, pose_gt: Tensor, K: Tensor, category: Tensor) -> None:
        rotation, translation = pose_errors(pose_pred, pose_gt, K)
        category = _check_category(category, pose_pred.shape[0], self.num_categories, self.validate_args)
        self.rotation_err.append(rotation)
        self.translation_err.append(translation)
        self.category.append(category)

    def per_sample(self) -> tuple[Tensor, Tensor, Tensor]:
        """Concatenated per-sample (rotation_err (N,) deg, translation_err (N,) %, category (N,) long) over all
        processes, like ``compute()`` (rank-major, then update order; a collective under DDP: call it on every
        rank). Empty tensors before any update."""
        with self.sync_context(dist_sync_fn=self.dist_sync_fn, should_sync=self._to_sync and not self._is_synced,
                               should_unsync=self._should_unsync):
            return tuple(x.clone() for x in self._local_per_sample())

    def _local_per_sample(self) -> tuple[Tensor, Tensor, Tensor]:
        states = (self.rotation_err, self.translation_err, self.category)
        dtypes = (torch.float64, torch.float64, torch.long)
        return tuple(dim_zero_cat(s) if (isinstance(s, Tensor) or len(s)) else
                     torch.zeros(0, dtype=d, device=self.device) for s, d in zip(states, dtypes))

    def compute(self) -> dict[str, Tensor]:
        rotation, translation, category = self._local_per_sample()
        C = self.num_categories
        count = torch.bincount(category, minlength=C)
        out: dict[str, Tensor] = {}
        dtype = torch.get_default_dtype()
        for name, err in (("rotation", rotation), ("translation", translation)):
            unit = "deg" if name == "rotation" else "pct"
            nan = torch.tensor(float("nan"), dtype=torch.float64, device=err.device)
            sums = torch.zeros(C, dtype=torch.float64, device=err.device).index_add_(0, category, err)
            per_category = sums / count
            out[f"{name}_category_mean_{unit}"] = _masked_mean(per_category, count).to(dtype)
            out[f"{name}_sample_mean_{unit}"] = (err.mean() if err.numel() else nan).to(dtype)
            out[f"{name}_median_{unit}"] = _row_medians(err, torch.zeros_like(category), 1)[0].to(dtype)
            out[f"{name}_mean_{unit}_per_category"] = per_category.to(dtype)
            out[f"{name}_median_{unit}_per_category"] = _row_medians(err, category, C).to(dtype)
        out["count"] = count
        return out
