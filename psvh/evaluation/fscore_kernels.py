"""The per-point loops of :mod:`psvh.evaluation.fscore`, compiled by numba (``@njit(cache=True)``: compiled once,
then loaded from ``__pycache__``).

They do in one pass what numpy did with many temporaries (candidate pairs materialised by ``np.repeat``; the
sampler's ``cross``/``norm``/``searchsorted``/interpolation arrays), with the same float64 operations in the same
order, so the results are bit for bit those of the numpy expressions written in the docstrings (numba does not
contract ``a * b + c`` into fused multiply-adds without ``fastmath``). ``tests/evaluation/test_fscore.py``
checks them against a whole-grid numpy sampler and ``scipy.spatial.cKDTree``.

Imported by :mod:`psvh.evaluation.fscore` when a score is first computed, so that code importing the evaluation
modules without scoring F-score (e.g. the GPU check, whose machine has no numba) does not need numba.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def sample_triangles(tri: np.ndarray, u0: np.ndarray, r1: np.ndarray, r2: np.ndarray, D: int) -> np.ndarray:
    """Points uniformly by area on triangles, in the unit grid: (N, 3) float64.

    tri: (F, 3, 3) float64 triangles (≥ 1) in the one-voxel-padded ``D``-grid's index coordinates; u0, r1, r2: (N,)
    the draws (``u[0]``, ``sqrt(u[1])``, ``u[2]``). The numpy it replaces::

        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=-1)
        cumulative = np.cumsum(area)
        pick = np.minimum(np.searchsorted(cumulative, u0 * cumulative[-1], side="right"), F - 1)
        a, b, c = tri[pick, 0], tri[pick, 1], tri[pick, 2]
        points = (1 - r1)[:, None] * a + (r1 * (1 - r2))[:, None] * b + (r1 * r2)[:, None] * c
        points = (points - 0.5) / D - 0.5      # padded index j → (j − 1 + ½)/D − ½
    """
    F = tri.shape[0]
    cumulative = np.empty(F)
    total = 0.0
    for f in range(F):
        e1x, e1y, e1z = tri[f, 1, 0] - tri[f, 0, 0], tri[f, 1, 1] - tri[f, 0, 1], tri[f, 1, 2] - tri[f, 0, 2]
        e2x, e2y, e2z = tri[f, 2, 0] - tri[f, 0, 0], tri[f, 2, 1] - tri[f, 0, 1], tri[f, 2, 2] - tri[f, 0, 2]
        cx, cy, cz = e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x
        total += 0.5 * np.sqrt(cx * cx + cy * cy + cz * cz)
        cumulative[f] = total
    N = u0.shape[0]
    points = np.empty((N, 3))
    for i in range(N):
        value, lo, hi = u0[i] * total, 0, F            # searchsorted(side="right"): first cumulative > value
        while lo < hi:
            mid = (lo + hi) // 2
            if cumulative[mid] <= value:
                lo = mid + 1
            else:
                hi = mid
        pick = min(lo, F - 1)
        wa, wb, wc = 1 - r1[i], r1[i] * (1 - r2[i]), r1[i] * r2[i]
        for k in range(3):
            x = wa * tri[pick, 0, k] + wb * tri[pick, 1, k] + wc * tri[pick, 2, k]
            points[i, k] = (x - 0.5) / D - 0.5
    return points


@njit(cache=True)
def count_matches(bounds: np.ndarray, xyz: np.ndarray, origin: np.ndarray, cell: float, n: int,
                  queries: np.ndarray, distance: float) -> tuple[int, int]:
    """(queries within ``distance`` (≤) of some reference point, reference points within ``distance`` of some query).

    The reference is hashed into cubic cells (``psvh.evaluation.fscore._Reference``: cell side ``cell`` ≥
    ``distance``, ``n`` cells per axis, key ``(i·n + j)·n + k``, ``bounds[key]:bounds[key + 1]`` its points'
    columns of ``xyz`` (3, M)). A query in cell c meets cells c − 1 .. c + 1 along each axis: 3 × 3 runs of three
    consecutive keys; queries whose neighbourhood leaves the table reach no reference point. Distance
    ``sqrt(dx² + dy² + dz²)`` in float64, summed in that order, as ``cKDTree`` and the brute force."""
    hit_query = np.zeros(queries.shape[0], np.bool_)
    hit_ref = np.zeros(xyz.shape[1], np.bool_)
    for i in range(queries.shape[0]):
        qx, qy, qz = queries[i, 0], queries[i, 1], queries[i, 2]
        l0 = np.int64(np.floor((qx - origin[0]) / cell)) - 1
        l1 = np.int64(np.floor((qy - origin[1]) / cell)) - 1
        l2 = np.int64(np.floor((qz - origin[2]) / cell)) - 1
        if l0 < 0 or l0 > n - 3 or l1 < 0 or l1 > n - 3 or l2 < 0 or l2 > n - 3:
            continue
        k0 = (l0 * n + l1) * n + l2
        for a in range(3):
            for b in range(3):
                key = k0 + (a * n + b) * n
                for r in range(bounds[key], bounds[key + 3]):
                    dx, dy, dz = qx - xyz[0, r], qy - xyz[1, r], qz - xyz[2, r]
                    if np.sqrt(dx * dx + dy * dy + dz * dz) <= distance:
                        hit_query[i] = True
                        hit_ref[r] = True
    return int(hit_query.sum()), int(hit_ref.sum())


@njit(cache=True)
def _cube_case(padded: np.ndarray, i: int, j: int, k: int) -> int:
    """Case (0–255) of cube (i, j, k): bit b set where corner ``(i, j, k) + (b >> 2 & 1, b >> 1 & 1, b & 1)`` is 1."""
    case = 0
    for b in range(8):
        case |= np.int64(padded[i + (b >> 2 & 1), j + (b >> 1 & 1), k + (b & 1)]) << b
    return case


@njit(cache=True)
def case_triangles(padded: np.ndarray, table: np.ndarray, count: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Marching-cubes triangles of a binary grid at level 0.5 from per-cube case tables: (F, 3, 3) float64.

    padded: (X, Y, Z) uint8 {0, 1}, the grid with an empty border; cube (i, j, k) spans voxel centres i..i + 1,
    j..j + 1, k..k + 1, its case is ``Σ_b padded[(i, j, k) + corner_b] << b`` with corner b = ``(b >> 2 & 1,
    b >> 1 & 1, b & 1)``; table[start[c] : start[c] + count[c]] are case c's triangles in the cube's own
    coordinates (:func:`psvh.evaluation.fscore._case_tables`). Cubes are visited with i outermost and k
    innermost, each cube's triangles in table order: scikit-image's order."""
    X, Y, Z = padded.shape
    cases = np.empty((X - 1, Y - 1, Z - 1), np.int64)   # first pass: cases and the triangle count
    total = 0
    for i in range(X - 1):
        for j in range(Y - 1):
            for k in range(Z - 1):
                cases[i, j, k] = _cube_case(padded, i, j, k)
                total += count[cases[i, j, k]]
    out = np.empty((total, 3, 3))
    f = 0
    for i in range(X - 1):
        for j in range(Y - 1):
            for k in range(Z - 1):
                case = cases[i, j, k]
                for t in range(start[case], start[case] + count[case]):
                    for v in range(3):
                        out[f, v, 0] = table[t, v, 0] + i
                        out[f, v, 1] = table[t, v, 1] + j
                        out[f, v, 2] = table[t, v, 2] + k
                    f += 1
    return out
