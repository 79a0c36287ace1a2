"""Tests of psvh.evaluation.fscore: a brute-force reference, exact cases, a hand-derived shift and the Metric."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree
from skimage.measure import marching_cubes, mesh_surface_area

from psvh.evaluation import VoxelFScore, fscore_per_sample, surface_points
from psvh.evaluation.fscore import fscore_of_points
from psvh.evaluation.fscore_bench import shapes

NAN = float("nan")
KEYS = {"per_category", "count", "mean", "sample_mean", "thresholds"}


# ------------------------------------------------------------------------------------ naive reference
def naive_fscore(pred: np.ndarray, gt: np.ndarray, distance: float) -> float:
    """Full pairwise distance matrix, no KD-tree; the rules of the module docstring written out."""
    if len(pred) == 0 and len(gt) == 0:
        return 1.0
    if len(pred) == 0 or len(gt) == 0:
        return 0.0
    dist = np.sqrt(((pred[:, None, :] - gt[None, :, :]) ** 2).sum(-1))        # (N, M)
    precision = (dist.min(1) <= distance).mean()
    recall = (dist.min(0) <= distance).mean()
    return 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)


def naive_surface_points(occupancy: np.ndarray, num_points: int, seed: int) -> np.ndarray:
    """The sampler as first written: marching cubes of the whole padded grid, fresh draws for every surface."""
    D = occupancy.shape[0]
    verts, faces, _, _ = marching_cubes(np.pad(occupancy.astype(np.float32), 1), level=0.5)
    tri = verts.astype(np.float64)[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=-1)
    u = np.random.default_rng(seed).random((3, num_points))
    cumulative = np.cumsum(area)
    pick = np.minimum(np.searchsorted(cumulative, u[0] * cumulative[-1], side="right"), len(area) - 1)
    r1, r2 = np.sqrt(u[1]), u[2]
    a, b, c = tri[pick, 0], tri[pick, 1], tri[pick, 2]
    points = (1 - r1)[:, None] * a + (r1 * (1 - r2))[:, None] * b + (r1 * r2)[:, None] * c
    return (points - 0.5) / D - 0.5


def kdtree_fscore(pred: np.ndarray, gt: np.ndarray, distance: float) -> float:
    """The first implementation's nearest-neighbour queries, both ways, without an upper bound."""
    precision = (cKDTree(gt).query(pred, k=1)[0] <= distance).mean()
    recall = (cKDTree(pred).query(gt, k=1)[0] <= distance).mean()
    return 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)


def grids(n: int, size: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Random blobby probabilities and a GT that overlaps them (so that P, R are neither 0 nor 1)."""
    g = torch.Generator().manual_seed(seed)
    base = torch.rand(n, 1, size, size, size, generator=g)
    probs = (base + 0.3 * torch.rand(n, 1, size, size, size, generator=g)) / 1.3
    target = (base > 0.5).float()
    return probs, target


def block(size: int, lo: tuple[int, int, int], hi: tuple[int, int, int]) -> torch.Tensor:
    grid = torch.zeros(size, size, size)
    grid[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = 1
    return grid


# --------------------------------------------------------------------------------------------- tests
def test_matches_bruteforce_reference_on_small_grids():
    probs, target = grids(4, 6, seed=0)
    thresholds, num_points, distance = (0.3, 0.5), 300, 0.04      # 0.24 voxel at D = 6
    got = fscore_per_sample(probs, target, thresholds, num_points, distance, seed=3)
    assert got.shape == (4, 2) and got.dtype == torch.float64
    expected = np.zeros((4, 2))
    for i in range(4):
        gt_points = surface_points(target[i, 0].numpy() >= 0.5, num_points, seed=3)
        for j, t in enumerate(thresholds):
            pred_points = surface_points(probs[i, 0].numpy() >= t, num_points, seed=3)
            expected[i, j] = naive_fscore(pred_points, gt_points, distance)
    np.testing.assert_allclose(got.numpy(), expected, rtol=0, atol=1e-12)
    assert ((expected > 0.05) & (expected < 0.95)).any()            # the cases are not all trivial


def test_surface_points_equal_the_whole_grid_sampler():
    """Meshing the occupied box only and drawing once per (num_points, seed) give the same points, same order."""
    rng = np.random.default_rng(0)
    cases = [rng.random((10, 10, 10)) > q for q in (0.2, 0.6, 0.95)]        # scattered, touching every border
    cases += [np.ones((6, 6, 6), bool), np.zeros((8, 8, 8), bool)]
    cases[-1][7, 0, 3] = True                                                # one voxel in a corner
    for seed, occupancy in enumerate(cases):
        for _ in range(2):                                                   # the second call reuses the draws
            np.testing.assert_array_equal(surface_points(occupancy, 700, seed), naive_surface_points(occupancy, 700,
                                                                                                     seed))


def test_fast_fscore_equals_the_kdtree_definition_on_32_grids():
    """fscore_per_sample (cell hashing, cached GT surfaces) = the first implementation's definition (whole-grid
    sampler, full nearest-neighbour queries), bit for bit, at the default 8192 points and 1 %."""
    probs, target = shapes(3, 1, seed=5)      # unions of ellipsoids and blurred, noisy copies (the bench's)
    probs[2] = probs[1]                       # a repeated prediction and ground truth: served from the caches
    target[2] = target[1]
    thresholds = (0.2, 0.3, 0.4, 0.5)
    got = fscore_per_sample(probs, target, thresholds)
    expected = np.zeros((3, 4))
    for i in range(3):
        gt_points = naive_surface_points(target[i, 0].numpy() >= 0.5, 8192, 0)
        for j, t in enumerate(thresholds):
            expected[i, j] = kdtree_fscore(naive_surface_points(probs[i, 0].numpy() >= t, 8192, 0), gt_points, 0.01)
    np.testing.assert_array_equal(got.numpy(), expected)
    assert ((expected > 0.2) & (expected < 0.9)).any()


@pytest.mark.parametrize("distance", [1e-4, 0.003, 0.05, 0.4, 2.0])
def test_fscore_of_points_equals_brute_force_at_any_distance(distance):
    """Clouds of different spreads and offsets; tiny distances (the cells then grow past 2 · distance, up to
    the table's cap), distances above the clouds' size, points far outside the other cloud."""
    rng = np.random.default_rng(int(distance * 1e4))
    gt = rng.normal(0, 0.1, (400, 3))
    pred = np.concatenate([gt[:150] + rng.normal(0, distance, (150, 3)), rng.normal(0.3, 0.2, (250, 3)),
                           [[5.0, -3.0, 1.0]]])
    assert fscore_of_points(pred, gt, distance) == naive_fscore(pred, gt, distance)
    assert fscore_of_points(gt, gt, distance) == 1.0
    assert fscore_of_points(pred[:0], gt, distance) == 0.0 and fscore_of_points(pred[:0], gt[:0], distance) == 1.0


def test_surface_points_frame_is_the_unit_grid():
    """One voxel at index 0 of a D = 4 grid: centre (0 + ½)/4 − ½ = −0.375, faces at −0.5 and −0.25."""
    grid = np.zeros((4, 4, 4), bool)
    grid[0, 0, 3] = True
    points = surface_points(grid, 2000, seed=0)
    assert points.shape == (2000, 3)
    lo, hi = np.array([-0.5, -0.5, 0.25]), np.array([-0.25, -0.25, 0.5])
    assert (points >= lo - 1e-9).all() and (points <= hi + 1e-9).all()
    np.testing.assert_allclose(points.mean(0), (lo + hi) / 2, atol=0.01)   # symmetric octahedron about the centre
    assert surface_points(np.zeros((4, 4, 4), bool), 10).shape == (0, 3)
    np.testing.assert_array_equal(surface_points(grid, 50, seed=1), surface_points(grid, 50, seed=1))


def test_identical_occupancy_scores_exactly_one():
    probs, target = grids(3, 8, seed=1)
    target[0] = 1                                   # full grid: the padding gives it a surface at the border
    probs[0] = 0.9
    out = fscore_per_sample(target * 0.7 + 0.2, target, (0.5, 0.9), num_points=500)
    assert torch.equal(out[:, 0], torch.ones(3, dtype=torch.float64))       # {0.2, 0.9} ≥ 0.5 is the target
    assert torch.equal(fscore_per_sample(probs[:1], target[:1], (0.5,), 500), torch.ones(1, 1, dtype=torch.float64))


def test_disjoint_far_blocks_score_zero():
    pred = block(10, (0, 0, 0), (3, 3, 3))[None]
    gt = block(10, (6, 6, 6), (10, 10, 10))[None]
    assert fscore_per_sample(pred, gt, (0.5,), 1000).item() == 0.0


def test_empty_prediction_and_empty_ground_truth():
    gt = block(8, (2, 2, 2), (5, 5, 5))[None]
    empty = torch.zeros_like(gt)
    assert fscore_per_sample(empty, gt, (0.5,), 200).item() == 0.0          # no predicted surface
    assert fscore_per_sample(gt, empty, (0.5,), 200).item() == 0.0          # surface where GT has none
    assert fscore_per_sample(empty, empty, (0.5,), 200).item() == 1.0       # both empty, as IoU


def test_threshold_is_inclusive():
    gt = block(8, (1, 2, 2), (6, 5, 7))[None, None]
    probs = gt * 0.4                                            # float32 0.4 vs threshold 0.4 in float32
    out = fscore_per_sample(probs, gt, (0.3, 0.4, 0.5), num_points=300)
    assert out.tolist() == [[1.0, 1.0, 0.0]]                    # p ≥ t occupied; at 0.5 the prediction is empty


def test_one_voxel_shift_of_a_thin_slab_hand_derived():
    """GT: a slab one voxel thick, x = 6, y, z ∈ [1, 15) (n = 14) in a D = 16 grid; prediction: the same at x = 7.
    distance 0.025 of the side = d = 0.4 voxel (all lengths below in voxels).

    Marching cubes at 0.5 of a binary grid puts the surface on the voxel faces, chamfered at edges. For the
    slab: two flat faces (x = 5.5 and 6.5) of (n − 1)² each; along each of the 4 rims, two 45° strips of width
    √2/2 and length n − 1; at each of the 4 corners, two equilateral triangles of side √2/2 (area √3/8):
    A = 2(n − 1)² + 4√2(n − 1) + √3 = 413.271 (checked against the mesh below).

    The prediction's low face (x = 6.5) is the GT's high face: distance 0, matched. Its high face (x = 7.5) is 1
    voxel from any GT point: unmatched. A point on one of its low strips at distance s from the shared rim
    edge is at distance s from the GT (the GT's face and strip both leave that edge at ≥ 90°): matched iff
    s ≤ d, an area d(n − 1) per rim. On a low corner triangle the nearest GT point is the shared corner
    vertex, so the matched part is the 60° sector of radius d: πd²/6. The high strips and triangles are
    ≥ √2/2 > d away. Matched area M = (n − 1)² + 4d(n − 1) + 4πd²/6 = 190.135, so P = M/A = 0.46007; by the
    mirror symmetry of the set-up R = P, hence F = 0.46007.

    Tolerance 0.01: with N = 100,000 points, P is a binomial fraction (σ = √(P(1−P)/N) = 0.0016); sampling the
    GT surface instead of using it continuously only loses matches for points within ≈ 0.02 voxel of the
    d-boundary of the strips (where the GT patch within d holds < 1 expected point at 242 points/voxel²),
    a bias ≈ −4·13·0.02/413 = −0.0025. 0.01 covers both with margin, and is far tighter than the bracket
    [(n − 1)²/A, 1/2] = [0.409, 0.500] that the rim geometry alone allows.
    """
    D, n, d_voxel = 16, 14, 0.4
    gt = block(D, (6, 1, 1), (7, 1 + n, 1 + n))
    pred = block(D, (7, 1, 1), (8, 1 + n, 1 + n))
    verts, faces, _, _ = marching_cubes(np.pad(gt.numpy(), 1), 0.5)
    area = 2 * (n - 1) ** 2 + 4 * math.sqrt(2) * (n - 1) + math.sqrt(3)
    assert mesh_surface_area(verts, faces) == pytest.approx(area, rel=1e-6)
    matched = (n - 1) ** 2 + 4 * d_voxel * (n - 1) + 4 * math.pi * d_voxel ** 2 / 6
    expected = matched / area
    assert expected == pytest.approx(0.46007, abs=1e-5)
    got = fscore_per_sample(pred[None], gt[None], (0.5,), num_points=100_000, distance=d_voxel / D, seed=0)
    assert got.item() == pytest.approx(expected, abs=0.01)


def test_metric_category_mean_vs_sample_mean_unbalanced():
    """Category 0: scores 1, 1, 0 (mean 2/3); category 1: one score 0; category 2: none (NaN, left out).
    Category mean = (2/3 + 0)/2 = 1/3; per-sample mean = 2/4 = 1/2."""
    cube = block(8, (2, 2, 2), (5, 5, 5))
    far = block(8, (6, 6, 6), (8, 8, 8))
    probs = torch.stack([cube, cube, far, far])[:, None]
    target = torch.stack([cube, cube, cube, cube])[:, None]
    metric = VoxelFScore(3, thresholds=(0.3, 0.5), num_points=200)
    metric.update(probs[:3], target[:3], torch.tensor([0, 0, 0]))
    metric.update(probs[3:, 0], target[3:, 0], torch.tensor([1]))          # also the (B, D, D, D) layout
    out = metric.compute()
    assert set(out) == KEYS
    torch.testing.assert_close(out["per_category"], torch.tensor([[2 / 3] * 2, [0.0] * 2, [NAN] * 2]),
                               equal_nan=True)
    torch.testing.assert_close(out["mean"], torch.tensor([1 / 3, 1 / 3]))
    torch.testing.assert_close(out["sample_mean"], torch.tensor([0.5, 0.5]))
    torch.testing.assert_close(out["count"], torch.tensor([3, 1, 0]))
    torch.testing.assert_close(out["thresholds"], torch.tensor([0.3, 0.5]))


def test_metric_merged_halves_equal_one_process():
    """What DDP does to the states (sum-reduce of sums and counts), by merge_state of two shards."""
    probs, target = grids(5, 6, seed=4)
    category = torch.tensor([0, 1, 1, 0, 1])
    whole, a, b = (VoxelFScore(2, num_points=200) for _ in range(3))
    assert whole._reductions["fscore_sum"] is not None and whole._defaults["count"].dtype == torch.long
    whole.update(probs, target, category)
    a.update(probs[:3], target[:3], category[:3])
    b.update(probs[3:], target[3:], category[3:])
    a.merge_state(b)
    got, expected = a.compute(), whole.compute()
    for key in KEYS:
        torch.testing.assert_close(got[key], expected[key], equal_nan=True)


def test_metric_one_category_reads_as_c_by_t():
    cube = block(6, (1, 1, 1), (4, 4, 4))[None, None]
    metric = VoxelFScore(1, num_points=100)
    metric.update(cube * 0.45, cube, torch.tensor([0]))
    out = metric.compute()
    assert out["per_category"].reshape(1, 4).tolist() == [[1.0, 1.0, 1.0, 0.0]]   # 0.45 ≥ 0.2, 0.3, 0.4
    assert out["count"].reshape(1).tolist() == [1]                                # 0-d after torchmetrics
    one = VoxelFScore(1, thresholds=(0.4,), num_points=100)
    one.update(cube * 0.45, cube, torch.tensor([0]))
    assert one.compute()["per_category"].reshape(1, 1).item() == 1.0


def test_input_checks():
    probs = torch.rand(2, 1, 4, 4, 4)
    target = (probs > 0.5).float()
    with pytest.raises(ValueError, match=r"shape \(B, 1, D, D, D\) or \(B, D, D, D\), got \(2, 4, 4\)"):
        fscore_per_sample(probs[:, 0, 0], target[:, 0, 0], (0.5,))
    with pytest.raises(ValueError, match=r"cubic grid \(D, D, D\), got spatial shape \(4, 4, 3\)"):
        fscore_per_sample(probs[..., :3], target[..., :3], (0.5,))
    with pytest.raises(ValueError, match="distance must be > 0"):
        fscore_per_sample(probs, target, (0.5,), distance=0.0)
    with pytest.raises(ValueError, match=r"cubic \(D, D, D\) grid, got shape \(4, 4\)"):
        surface_points(np.ones((4, 4), bool))
    with pytest.raises(ValueError, match="num_points must be ≥ 1, got 0"):
        VoxelFScore(2, num_points=0)
    with pytest.raises(ValueError, match=r"thresholds must be a non-empty sequence in"):
        VoxelFScore(2, thresholds=(0.4, 1.5))
    with pytest.raises(ValueError, match=r"category values must lie in \[0, 2\), got min 0 and max 2"):
        VoxelFScore(2).update(probs, target, torch.tensor([0, 2]))
    with pytest.raises(ValueError, match=r"probs must lie in \[0, 1\], got min"):
        VoxelFScore(2).update(probs + 1, target, torch.tensor([0, 1]))


def test_worker_processes_change_no_score():
    """fscore_per_sample scores samples in as many processes as torch's intra-op threads: 1 (in this process) or
    3 worker processes, a batch whose views share GTs or not, one with more GTs than the reference cache holds,
    and each sample alone give the same scores bit for bit (this process's caches cleared between; the workers
    keep theirs across calls, so a cached surface must score as a fresh one)."""
    from psvh.evaluation import fscore

    probs, gt = shapes(3, 4)                            # 12 grids, 4 views per GT
    mixed = torch.cat([probs[::4], probs[1::4]]), torch.cat([gt[::4], gt[1::4]])  # no two neighbours share one
    threads = torch.get_num_threads()

    def scored(p, g, n):
        fscore._cached_surface.cache_clear()
        fscore._cached_reference.cache_clear()
        torch.set_num_threads(n)
        try:
            return fscore_per_sample(p, g)
        finally:
            torch.set_num_threads(threads)

    many = shapes(10, 1, seed=2)                        # 10 GTs > the cache's 8
    for p, g in ((probs, gt), mixed, many):
        alone = torch.cat([scored(p[i:i + 1], g[i:i + 1], 1) for i in range(len(p))])
        assert torch.equal(scored(p, g, 1), alone) and torch.equal(scored(p, g, 3), alone)


def test_numba_is_imported_only_to_score():
    """The evaluation modules import without numba (the GPU machine has none); the kernels load at the first score."""
    import subprocess
    import sys
    code = ("import sys; import psvh.evaluation.evaluator, psvh.evaluation.baselines; "
            "assert 'numba' not in sys.modules, 'numba imported before any score'; "
            "from psvh.evaluation.fscore import surface_points; import numpy as np; "
            "surface_points(np.ones((2, 2, 2), bool), 10); assert 'numba' in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_case_table_meshing_equals_marching_cubes_of_the_grid():
    """Emitting each cube's case from the 256-case table gives scikit-image's triangles of the whole padded grid:
    same values, same order, same vertex order (random grids of every density exercise the ambiguous cases)."""
    from psvh.evaluation.fscore import _triangles

    rng = np.random.default_rng(7)
    cases = [rng.random((s, s + 1, s + 2)) > rng.uniform(0.05, 0.95) for s in (2, 4, 7, 12) for _ in range(6)]
    cases += [np.ones((5, 5, 5), bool)]
    for occupancy in cases:
        if not occupancy.any():
            continue
        verts, faces, _, _ = marching_cubes(np.pad(occupancy.astype(np.float32), 1), level=0.5)
        np.testing.assert_array_equal(_triangles(occupancy), verts.astype(np.float64)[faces])
