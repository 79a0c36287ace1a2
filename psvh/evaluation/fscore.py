"""F-score@1 % of voxel grids (Tatarchenko et al., CVPR 2019; reported beside IoU by Pix2Vox++, UMIFormer, LRGT).

One sample at threshold ``t``:

1. **Occupancy.** ``pred = probs ≥ t`` (compared in ``probs``' dtype, as :func:`psvh.evaluation.per_sample_iou`)
   and ``gt = target ≥ 0.5``. Both go through the *same* surface extraction and sampler below, so identical
   occupancy gives identical point sets and F = 1 exactly.
2. **Surface.** The binary grid is padded by one empty voxel on every side (so an object touching the border
   still has a closed surface) and meshed by marching cubes (``skimage.measure.marching_cubes``, Lewiner) at
   level 0.5: the surface runs through the midpoints between occupied and empty voxel centres, i.e. on the
   faces of the occupied voxel cubes, with edges and corners chamfered.
3. **Frame and unit.** Points are in the unit grid of :mod:`psvh.geometry`: voxel ``i`` of a ``D``-grid has its
   centre at ``(i + 0.5) / D − 0.5`` (:func:`psvh.geometry.unit_grid_axis`), axes ``[x, y, z]`` = array axes
   ``[0, 1, 2]``, so the grid spans ``[−0.5, 0.5]³`` and one unit is the grid's side. The distance threshold is
   ``distance`` (default 0.01) in that unit: 0.32 voxel at ``D = 32``.
4. **Points.** ``num_points`` points uniformly by area on the triangles (triangle chosen ∝ area, then uniform
   barycentric coordinates), from ``numpy.random.default_rng(seed)`` created afresh for every surface. The
   seed is the same for every sample, for prediction and ground truth and for every threshold; it never
   depends on a sample's position in the data set or on the rank, so each score is a deterministic function
   of ``(probs, target)`` alone and DDP with any sharding (padding, order) agrees with one process. The price:
   the sampling noise of different samples is correlated (same random stream), which leaves every per-sample
   estimate unbiased but makes the averages' noise not shrink as fast as with independent streams. With
   8192 points on a typical 32³ surface (≈ 2,000 voxel faces) the points lie ≈ 0.5 voxel apart, more than the
   0.32-voxel threshold: F@1 % at 32³ is partly a sampling-density measure, as in the field's code, which also
   samples 8192 points.
5. **Score.** Precision P = fraction of predicted points within ``distance`` (≤) of some GT point, recall R =
   fraction of GT points within ``distance`` of some predicted point (nearest neighbours by
   ``scipy.spatial.cKDTree``); F = 2PR / (P + R), 0 where P + R = 0. A prediction with no surface (nothing
   ≥ t) scores 0 against a non-empty GT and vice versa; both empty scores 1, mirroring IoU's both-empty rule.

Computed on the CPU in float64, one marching cubes per grid (GT once per sample, prediction once per
threshold that changes the occupancy). Cost on a 2-core CPU shared with other work, a smooth 32³ ellipsoid
prediction, 4 thresholds: median ≈ 60 ms per sample with 4,096 points, ≈ 100 ms with 8,192, of which the
KD-tree queries take about half and marching cubes ≈ 3 ms per grid. ``compute()`` of :class:`VoxelFScore` has the 0-d caveat of :mod:`psvh.evaluation.metrics`:
torchmetrics squeezes 1-element results, so read ``per_category`` as ``.reshape(C, T)``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from scipy.spatial import cKDTree
from skimage.measure import marching_cubes
from torch import Tensor
from torchmetrics import Metric

from psvh.evaluation.common import (_check_category, _check_probability_values, _check_spatial, _masked_mean,
                                    check_categories_and_thresholds)
from psvh.evaluation.iou import DEFAULT_VOXEL_THRESHOLDS

FSCORE_DISTANCE = 0.01          # 1 % of the grid's side
FSCORE_NUM_POINTS = 8192        # as the field's code (what3d / Pix2Vox++-style evaluations)
FSCORE_SEED = 0


# ---------------------------------------------------------------------------------------------- surface
def surface_points(occupancy: np.ndarray, num_points: int = FSCORE_NUM_POINTS,
                   seed: int = FSCORE_SEED) -> np.ndarray:
    """Points sampled uniformly by area on the marching-cubes surface of a binary grid.

    occupancy: (D, D, D) bool (or {0, 1}), indexed [x, y, z]. Returns (num_points, 3) float64 in the unit grid
    of :mod:`psvh.geometry` (grid side = 1, centre at the origin), or (0, 3) when nothing is occupied.
    """
    occupancy = np.asarray(occupancy)
    if occupancy.ndim != 3 or len(set(occupancy.shape)) != 1:
        raise ValueError(f"occupancy must be a cubic (D, D, D) grid, got shape {occupancy.shape}")
    if num_points < 1:
        raise ValueError(f"num_points must be ≥ 1, got {num_points}")
    if not occupancy.any():
        return np.zeros((0, 3))
    D = occupancy.shape[0]
    padded = np.pad(occupancy.astype(np.float32), 1)
    verts, faces, _, _ = marching_cubes(padded, level=0.5)
    tri = verts.astype(np.float64)[faces]                                   # (F, 3, 3) padded voxel indices
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=-1)
    rng = np.random.default_rng(seed)
    cumulative = np.cumsum(area)
    u = rng.random((3, num_points))
    pick = np.minimum(np.searchsorted(cumulative, u[0] * cumulative[-1], side="right"), len(area) - 1)
    r1, r2 = np.sqrt(u[1]), u[2]
    a, b, c = tri[pick, 0], tri[pick, 1], tri[pick, 2]
    points = (1 - r1)[:, None] * a + (r1 * (1 - r2))[:, None] * b + (r1 * r2)[:, None] * c
    return (points - 0.5) / D - 0.5                                        # padded index j → (j − 1 + ½)/D − ½


def _tree(points: np.ndarray) -> cKDTree:
    """A KD-tree built for a few queries: unbalanced, uncompacted nodes build ≈ 2× faster, same answers."""
    return cKDTree(points, balanced_tree=False, compact_nodes=False)


def fscore_of_points(pred: np.ndarray, gt: np.ndarray, distance: float = FSCORE_DISTANCE,
                     gt_tree: cKDTree | None = None) -> float:
    """F-score of two point sets (N, 3) and (M, 3) at ``distance`` (same unit as the points).

    0 when exactly one set is empty, 1 when both are; ``gt_tree`` (a ``cKDTree`` of ``gt``) saves rebuilding it.
    """
    if len(pred) == 0 or len(gt) == 0:
        return float(len(pred) == 0 and len(gt) == 0)
    gt_tree = _tree(gt) if gt_tree is None else gt_tree
    d_pred, _ = gt_tree.query(pred, k=1, distance_upper_bound=distance * (1 + 1e-12))
    d_gt, _ = _tree(pred).query(gt, k=1, distance_upper_bound=distance * (1 + 1e-12))
    precision = float(np.mean(d_pred <= distance))
    recall = float(np.mean(d_gt <= distance))
    return 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)


def fscore_per_sample(probs: Tensor, target: Tensor, thresholds: Tensor | Sequence[float] = DEFAULT_VOXEL_THRESHOLDS,
                      num_points: int = FSCORE_NUM_POINTS, distance: float = FSCORE_DISTANCE,
                      seed: int = FSCORE_SEED) -> Tensor:
    """F-score@``distance`` of every sample at every threshold (see the module docstring).

    probs: (B, 1, D, D, D) or (B, D, D, D) occupancy probabilities, indexed [x, y, z]; target: same shape, binary;
    thresholds: (T,); distance: in units of the grid's side. Returns (B, T) float64 on the CPU.
    """
    _check_spatial(probs, target, 3, "probs")
    if probs.shape[-1] != probs.shape[-2] or probs.shape[-2] != probs.shape[-3]:
        raise ValueError(f"probs must be a cubic grid (D, D, D), got spatial shape {tuple(probs.shape[-3:])}")
    if not distance > 0:
        raise ValueError(f"distance must be > 0 (a fraction of the grid's side), got {distance}")
    B, D = probs.shape[0], probs.shape[-1]
    thr = torch.as_tensor(thresholds, dtype=probs.dtype).reshape(-1)
    probs = probs.detach().to("cpu").reshape(B, D, D, D)
    gt = target.detach().to("cpu").reshape(B, D, D, D).to(probs.dtype) >= 0.5
    out = np.zeros((B, thr.numel()))
    for i in range(B):
        gt_points = surface_points(gt[i].numpy(), num_points, seed)
        gt_tree = _tree(gt_points) if len(gt_points) else None
        previous, score = None, 0.0
        for j, t in enumerate(thr):
            occupied = (probs[i] >= t).numpy()
            if previous is None or not np.array_equal(occupied, previous):   # same occupancy → same score
                score = fscore_of_points(surface_points(occupied, num_points, seed), gt_points, distance, gt_tree)
                previous = occupied
            out[i, j] = score
    return torch.from_numpy(out)


# ----------------------------------------------------------------------------------------------- metric
class VoxelFScore(Metric):
    """F-score@1 % per category at several thresholds, with the category mean and the per-sample mean.

    ``update(probs, target, category)``: probs (B, 1, D, D, D) or (B, D, D, D) occupancy probabilities in
    [0, 1] (any device; scored on the CPU), target the same shape in {0, 1}, category (B,) long in
    [0, num_categories).

    ``compute()`` → ``{"per_category": (C, T) mean F-score (NaN where a category has no samples), "count": (C,),
    "mean": (T,) mean of the per-category means over categories with samples (the paper's "Mean"),
    "sample_mean": (T,) mean over all samples (Pix2Vox's "overall"), "thresholds": (T,)}``. States are a
    (C, T) float64 sum and a (C,) count, both ``dist_reduce_fx="sum"``: DDP gives the one-process result.
    1-element entries come back 0-d (torchmetrics): read ``per_category`` as ``.reshape(C, T)``.
    """

    is_differentiable = False
    higher_is_better = True
    full_state_update = False

    fscore_sum: Tensor
    count: Tensor

    def __init__(self, num_categories: int, thresholds: Sequence[float] = DEFAULT_VOXEL_THRESHOLDS,
                 num_points: int = FSCORE_NUM_POINTS, distance: float = FSCORE_DISTANCE, seed: int = FSCORE_SEED,
                 validate_args: bool = True, **kwargs) -> None:
        super().__init__(**kwargs)
        thresholds = check_categories_and_thresholds(num_categories, thresholds)
        if num_points < 1:
            raise ValueError(f"num_points must be ≥ 1, got {num_points}")
        if not distance > 0:
            raise ValueError(f"distance must be > 0 (a fraction of the grid's side), got {distance}")
        self.num_categories, self.thresholds = num_categories, thresholds
        self.num_points, self.distance, self.seed = int(num_points), float(distance), int(seed)
        self.validate_args = validate_args
        self.add_state("fscore_sum", torch.zeros(num_categories, len(thresholds), dtype=torch.float64),
                       dist_reduce_fx="sum")
        self.add_state("count", torch.zeros(num_categories, dtype=torch.long), dist_reduce_fx="sum")

    def update(self, probs: Tensor, target: Tensor, category: Tensor) -> None:
        _check_spatial(probs, target, 3, "probs")
        category = _check_category(category, probs.shape[0], self.num_categories, self.validate_args)
        if self.validate_args:
            _check_probability_values(probs, target)
        f = fscore_per_sample(probs, target, self.thresholds, self.num_points, self.distance, self.seed)
        self.fscore_sum.index_add_(0, category.to(self.fscore_sum.device), f.to(self.fscore_sum.device))
        self.count += torch.bincount(category, minlength=self.num_categories).to(self.count.device)

    def compute(self) -> dict[str, Tensor]:
        dtype = torch.get_default_dtype()
        per_category = (self.fscore_sum / self.count[:, None]).to(dtype)
        sample_mean = (self.fscore_sum.sum(0) / self.count.sum()).to(dtype)   # NaN before any sample
        return {"per_category": per_category, "count": self.count.clone(),
                "mean": _masked_mean(per_category, self.count), "sample_mean": sample_mean,
                "thresholds": torch.tensor(self.thresholds, device=self.count.device)}
