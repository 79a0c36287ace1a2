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
5. **Score.** Precision P = fraction of predicted points within ``distance`` (≤, of ``sqrt(dx² + dy² + dz²)`` in
   float64) of some GT point, recall R = fraction of GT points within ``distance`` of some predicted point;
   F = 2PR / (P + R), 0 where P + R = 0. A prediction with no surface (nothing ≥ t) scores 0 against a non-empty
   GT and vice versa; both empty scores 1, mirroring IoU's both-empty rule.

Computed on the CPU in float64, the samples of a batch in as many worker processes as torch has intra-op threads
(:func:`_workers`). Only "is some point within ``distance``?" is asked, never the nearest one: the GT points are
hashed into cells of side ≥ ``distance`` and every (prediction, GT) pair in neighbouring cells is tested once,
which answers P and R together (the values are those of ``scipy.spatial.cKDTree`` queries both ways, bit for bit:
``tests/evaluation/test_fscore.py``). Marching cubes of the binary grid is emitted cube by cube from
scikit-image's own triangles of the 256 cube cases (:func:`_case_tables`), and the sampler's and the matcher's
per-point loops are compiled by numba (:mod:`psvh.evaluation.fscore_kernels`, the same float64 operations as the
numpy they replaced), so every score is bit for bit what ``marching_cubes`` and numpy gave. Per sample, the GT
surface and its cells are built once per process (and reused across the views of a model, which share the grid,
and across V and V⁺: a small cache keyed by the grid), a prediction's surface once per threshold that changes the
occupancy, and meshing runs on the occupied box only. Cost, CPU time per grid at the 4 thresholds with 8,192
points (the bench's smooth 32³ predictions, one process, a quiet 2-core AMD EPYC; ``python -m
psvh.evaluation.fscore_bench``): 6.2 ms, against 20.7 ms with ``marching_cubes`` and the numpy sampler and
matcher in the same minutes; the first implementation (whole-grid marching cubes, two KD-tree queries per
threshold) took 2.2–2.5× the latter (59–68 against 23–31 ms, in a sitting beside two trainings).
``compute()`` of :class:`VoxelFScore` has the 0-d caveat of :mod:`psvh.evaluation.metrics`: torchmetrics
squeezes 1-element results, so read ``per_category`` as ``.reshape(C, T)``.
"""

from __future__ import annotations

import functools
import multiprocessing
import sys
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import NamedTuple

import numpy as np
import torch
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
class _Draws(NamedTuple):
    """The sampler's random numbers for ``(num_points, seed)``, drawn once: ``u = default_rng(seed).random((3, N))``
    as in every surface, reordered by ``order`` (``u[0]`` ascending: sorted needles make the triangle search
    cheaper and put the points in triangle order, i.e. spatially coherent)."""

    order: np.ndarray       # (N,) argsort of u[0]
    u0: np.ndarray          # (N,) u[0][order]
    r1: np.ndarray          # (N,) sqrt(u[1])[order]
    r2: np.ndarray          # (N,) u[2][order]


@functools.lru_cache(maxsize=4)
def _draws(num_points: int, seed: int) -> _Draws:
    u = np.random.default_rng(seed).random((3, num_points))
    order = np.argsort(u[0], kind="stable")
    draws = _Draws(order, u[0][order], np.sqrt(u[1])[order], u[2][order])
    for a in draws:
        a.flags.writeable = False
    return draws


@functools.lru_cache(maxsize=1)
def _case_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """scikit-image's marching cubes (Lewiner) of each of the 256 binary 2×2×2 cubes at level 0.5: ``(table
    (T, 3, 3) float64 triangles in the cube's coordinates, count (256,), start (256,))``; corner b of a case is
    ``(b >> 2 & 1, b >> 1 & 1, b & 1)``. On a binary grid a cube's triangles depend on its own 8 corners only
    (the ambiguity tests read the cube's values), so meshing a grid is emitting its cubes' cases in scikit-image's
    order (:func:`psvh.evaluation.fscore_kernels.case_triangles`): the same triangles, in the same order, with the
    same vertex order, as ``marching_cubes`` of the grid (``tests/evaluation/test_fscore.py``)."""
    triangles, count = [], np.zeros(256, np.int64)
    for case in range(1, 255):
        cube = np.array([case >> b & 1 for b in range(8)], np.float32).reshape(2, 2, 2)
        verts, faces, _, _ = marching_cubes(cube, level=0.5)
        triangles.append(verts.astype(np.float64)[faces])
        count[case] = len(faces)
    start = np.concatenate([[0], np.cumsum(count)[:-1]])
    return np.ascontiguousarray(np.concatenate(triangles)), count, start


def _triangles(occupancy: np.ndarray) -> np.ndarray:
    """(F, 3, 3) float64 marching-cubes triangles (scikit-image's, at level 0.5: :func:`_case_tables`) of a
    non-empty binary grid, in the one-voxel-padded grid's index coordinates. Meshed on the occupied bounding box
    (padded by one empty voxel) and shifted back: the cubes outside it are empty and emit nothing, so the
    triangles (values and order) are those of the whole padded grid, at a fraction of its cost (vertex
    coordinates are half-integers, exact in float64 and after the shift)."""
    lo = np.array([np.flatnonzero(occupancy.any(axis=tuple(a for a in range(3) if a != k)))[[0, -1]]
                   for k in range(3)])                                      # (3, 2) first/last occupied index
    box = occupancy[lo[0, 0]:lo[0, 1] + 1, lo[1, 0]:lo[1, 1] + 1, lo[2, 0]:lo[2, 1] + 1]
    table, count, start = _case_tables()
    triangles = _kernels().case_triangles(np.pad(box.astype(np.uint8), 1), table, count, start)
    triangles += lo[:, 0]
    return triangles


def _kernels():
    """:mod:`psvh.evaluation.fscore_kernels`, imported at the first score (numba is needed only to score)."""
    try:
        from psvh.evaluation import fscore_kernels
    except ImportError as error:
        raise ImportError("F-score@1 % needs numba (one of psvh's dependencies: pip install numba), "
                          "or run with fscore=false") from error
    return fscore_kernels


def _sample_surface(occupancy: np.ndarray, num_points: int, seed: int, triangle_order: bool) -> np.ndarray:
    """:func:`surface_points` of a non-empty grid; ``triangle_order``: the same points in triangle order."""
    draws = _draws(num_points, seed)
    points = _kernels().sample_triangles(_triangles(occupancy), draws.u0, draws.r1, draws.r2, occupancy.shape[0])
    if triangle_order:
        return points
    out = np.empty_like(points)
    out[draws.order] = points                                              # back to the draws' order
    return out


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
    return _sample_surface(occupancy.astype(bool), int(num_points), int(seed), triangle_order=False)


@functools.lru_cache(maxsize=32)
def _cached_surface(packed: bytes, D: int, num_points: int, seed: int) -> np.ndarray:
    """:func:`surface_points` (in triangle order, read-only) of the grid ``np.packbits`` packed into ``packed``:
    a GT grid is met once per view, a retrieved training shape once per query."""
    occupancy = np.unpackbits(np.frombuffer(packed, np.uint8), count=D ** 3).reshape(D, D, D).astype(bool)
    if not occupancy.any():
        points = np.zeros((0, 3))
    else:
        points = _sample_surface(occupancy, num_points, seed, triangle_order=True)
    points.flags.writeable = False
    return points


# ------------------------------------------------------------------------------------------- matching
_MAX_CELLS = 128   # cells per axis of a reference's table at most (larger cells where the distance is tiny)


class _Reference(NamedTuple):
    """Points hashed into cubic cells of side ``cell`` ≥ ``distance`` (so a ball of radius ``distance`` around a
    point of cell c meets only cells c − 1, c, c + 1 along each axis): cell ``(i, j, k)`` covers
    ``origin + cell · ([i, i + 1) × [j, j + 1) × [k, k + 1))``, key ``(i·n + j)·n + k``;
    ``bounds[key]:bounds[key + 1]`` are its points' columns in ``xyz`` (sorted by key)."""

    cell: float
    origin: np.ndarray      # (3,)
    n: int
    bounds: np.ndarray      # (n³ + 1,) int32 (a few MB: n ≈ 1/distance + 5)
    xyz: np.ndarray         # (3, M) float64, the points sorted by cell key


def _reference(points: np.ndarray, distance: float) -> _Reference:
    low, high = points.min(0), points.max(0)
    cell = max(distance * (1 + 1e-6), float((high - low).max()) / (_MAX_CELLS - 6))
    origin = low - 2 * cell                                                 # every point's cell index ≥ 1 ...
    index = np.floor((points - origin) / cell).astype(np.int64)
    n = int(index.max()) + 3                                                # ... and ≤ n − 3
    key = (index[:, 0] * n + index[:, 1]) * n + index[:, 2]
    order = np.argsort(key, kind="stable")
    bounds = np.zeros(n ** 3 + 1, np.int32)
    np.cumsum(np.bincount(key, minlength=n ** 3), out=bounds[1:])
    return _Reference(cell, origin, n, bounds, np.ascontiguousarray(points[order].T))


@functools.lru_cache(maxsize=8)   # a GT grid is met once per view, and views of a model come together
def _cached_reference(packed: bytes, D: int, num_points: int, seed: int, distance: float) -> _Reference | None:
    points = _cached_surface(packed, D, num_points, seed)
    return _reference(points, distance) if len(points) else None


def _matches(reference: _Reference, queries: np.ndarray, distance: float) -> tuple[int, int]:
    """(queries within ``distance`` (≤) of some reference point, reference points within ``distance`` of some
    query): what nearest-neighbour queries both ways count, from one pass over the candidate pairs
    (:func:`psvh.evaluation.fscore_kernels.count_matches`)."""
    return _kernels().count_matches(reference.bounds, reference.xyz, reference.origin, reference.cell, reference.n,
                                    np.ascontiguousarray(queries, np.float64), float(distance))


def _fscore(pred: np.ndarray, reference: _Reference | None, num_gt: int, distance: float) -> float:
    if len(pred) == 0 or num_gt == 0:
        return float(len(pred) == 0 and num_gt == 0)
    matched_pred, matched_gt = _matches(reference, pred, distance)
    precision, recall = matched_pred / len(pred), matched_gt / num_gt
    return 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)


def fscore_of_points(pred: np.ndarray, gt: np.ndarray, distance: float = FSCORE_DISTANCE) -> float:
    """F-score of two point sets (N, 3) and (M, 3) at ``distance`` (same unit as the points).

    0 when exactly one set is empty, 1 when both are."""
    if len(pred) == 0 or len(gt) == 0:
        return float(len(pred) == 0 and len(gt) == 0)
    return _fscore(np.asarray(pred, np.float64), _reference(np.asarray(gt, np.float64), distance), len(gt), distance)


def _scores(probs: np.ndarray, packed_gts: Sequence[bytes], thresholds: np.ndarray, num_points: int, seed: int,
            distance: float) -> np.ndarray:
    """(b, T) float64 F-scores of ``probs`` (b, D, D, D) against the packed GT grids, in this process. Thresholds
    compare in ``probs``' dtype (``thresholds`` has it), as :func:`psvh.evaluation.per_sample_iou` does."""
    b, D = probs.shape[0], probs.shape[-1]
    out = np.zeros((b, len(thresholds)))
    for i in range(b):  # a GT's surface and cells are built at its first view, then come from the caches
        num_gt = len(_cached_surface(packed_gts[i], D, num_points, seed))
        reference = _cached_reference(packed_gts[i], D, num_points, seed, distance)
        previous, score = None, 0.0
        for j, t in enumerate(thresholds):
            occupied = probs[i] >= t
            if previous is None or not np.array_equal(occupied, previous):   # same occupancy → same score
                pred = _cached_surface(np.packbits(occupied).tobytes(), D, num_points, seed)
                score = _fscore(pred, reference, num_gt, distance)
                previous = occupied
            out[i, j] = score
    return out


@functools.lru_cache(maxsize=None)
def _executor(workers: int) -> ProcessPoolExecutor:
    # fork on Linux (as DataLoader workers): the workers run numpy and scikit-image only, never torch or CUDA, and
    # fork needs no `if __name__ == "__main__":` guard in the caller's script, which spawn would re-run
    method = "fork" if sys.platform.startswith("linux") else "spawn"
    return ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context(method))


def _workers() -> int:
    """Processes for the per-sample work, as many as torch's intra-op threads: while the test epoch scores a batch,
    the forward's threads wait, so the scoring may use their cores. Processes, not threads: marching cubes and
    numpy's many small operations hold the GIL (threads gave 1.2× on 2 cores; processes about 2×). Every sample's
    score is computed alone, so the result does not depend on the count; 1 scores in this process."""
    return max(1, torch.get_num_threads())


def fscore_per_sample(probs: Tensor, target: Tensor, thresholds: Tensor | Sequence[float] = DEFAULT_VOXEL_THRESHOLDS,
                      num_points: int = FSCORE_NUM_POINTS, distance: float = FSCORE_DISTANCE,
                      seed: int = FSCORE_SEED) -> Tensor:
    """F-score@``distance`` of every sample at every threshold (see the module docstring).

    probs: (B, 1, D, D, D) or (B, D, D, D) occupancy probabilities, indexed [x, y, z]; target: same shape, binary;
    thresholds: (T,); distance: in units of the grid's side. Returns (B, T) float64 on the CPU. With several
    :func:`_workers`, the batch is cut into that many runs of consecutive samples (views of a model stay
    together), each scored in a worker process.
    """
    _check_spatial(probs, target, 3, "probs")
    if probs.shape[-1] != probs.shape[-2] or probs.shape[-2] != probs.shape[-3]:
        raise ValueError(f"probs must be a cubic grid (D, D, D), got spatial shape {tuple(probs.shape[-3:])}")
    if not distance > 0:
        raise ValueError(f"distance must be > 0 (a fraction of the grid's side), got {distance}")
    B, D = probs.shape[0], probs.shape[-1]
    num_points, seed, distance = int(num_points), int(seed), float(distance)
    thr = torch.as_tensor(thresholds, dtype=probs.dtype).reshape(-1)
    probs = probs.detach().to("cpu").reshape(B, D, D, D)
    gt = (target.detach().to("cpu").reshape(B, D, D, D).to(probs.dtype) >= 0.5).numpy()
    packed_gts = [np.packbits(gt[i]).tobytes() for i in range(B)]
    if probs.dtype == torch.bfloat16:  # numpy has no bfloat16; float32 holds its values (and thresholds) exactly
        probs, thr = probs.float(), thr.float()
    probs, thr = probs.numpy(), thr.numpy()
    workers = min(_workers(), B)
    if workers <= 1:
        out = _scores(probs, packed_gts, thr, num_points, seed, distance) if B else np.zeros((0, len(thr)))
        return torch.from_numpy(out)
    cuts = np.linspace(0, B, workers + 1).round().astype(int)
    jobs = [_executor(workers).submit(_scores, probs[a:b], packed_gts[a:b], thr, num_points, seed, distance)
            for a, b in zip(cuts[:-1], cuts[1:])]
    return torch.from_numpy(np.concatenate([job.result() for job in jobs]))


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
        self.last_per_sample = f  # (B, T) of this batch, for per-image rows (not a state: never synced)
        self.fscore_sum.index_add_(0, category.to(self.fscore_sum.device), f.to(self.fscore_sum.device))
        self.count += torch.bincount(category, minlength=self.num_categories).to(self.count.device)

    def compute(self) -> dict[str, Tensor]:
        dtype = torch.get_default_dtype()
        per_category = (self.fscore_sum / self.count[:, None]).to(dtype)
        sample_mean = (self.fscore_sum.sum(0) / self.count.sum()).to(dtype)   # NaN before any sample
        return {"per_category": per_category, "count": self.count.clone(),
                "mean": _masked_mean(per_category, self.count), "sample_mean": sample_mean,
                "thresholds": torch.tensor(self.thresholds, device=self.count.device)}
