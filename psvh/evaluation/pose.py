"""Pose error (paper Table 3): rotation error = geodesic angle (degrees) between R(pred) and R(gt), translation
error = ‖t_pred − t_gt‖ / ‖t_gt‖ · 100 (percent), with ``(R, t)`` from :func:`psvh.geometry.pose_to_rt`; both in
float64. Means, medians and DDP reduction as stated in :mod:`psvh.evaluation.metrics`.
"""

from __future__ import annotations

import torch
from torch import Tensor
from torchmetrics import Metric
from torchmetrics.utilities import dim_zero_cat

from psvh.evaluation.common import _check_category, _masked_mean
from psvh.geometry import pose_to_rt, rotation_geodesic_deg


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
