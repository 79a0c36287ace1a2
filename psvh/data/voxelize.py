"""Solid, surface-inclusive voxelisation in the ShapeNetVox32 convention.

Grid (SPEC §6, :mod:`psvh.data.binvox`): for an object centred at the origin with per-axis bounding-box
minimum ``translate`` and largest extent ``s``, the grid is the cube ``[m, m + s]³`` with ``m = min(translate)``;
the centre of voxel ``i`` on every axis is ``m + s·(i + 0.5)/D``. ``occupancy`` is indexed ``[x, y, z]``.

A voxel is occupied where the solid overlaps it. Parts are tested **one at a time** and ORed (testing one
concatenated mesh of overlapping parts with a ray-parity test would cancel the overlaps):

* watertight part: ``supersample³`` points inside each voxel of the part's bounding box are tested for
  containment (exact half-space test for convex parts with few faces, trimesh's ray test otherwise);
  only voxels that the surface samples have not marked are tested;
* every part: points spread over its triangles (spacing ≤ ``surface_spacing`` voxels) mark the voxels they fall
  in, so thin legs, wings and walls thinner than a voxel survive (surface-inclusive, like binvox);
* a part that is not watertight contributes its surface voxels with enclosed cavities filled.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy import ndimage


def normalize_parts(parts) -> list[trimesh.Trimesh]:
    """Copies of ``parts`` jointly centred (bbox centre at 0) and scaled to bounding-box diagonal 1 (R2N2)."""
    parts = [p.copy() for p in _as_list(parts)]
    lo, hi = _joint_bounds(parts)
    for p in parts:
        p.apply_translation(-(lo + hi) / 2)
        p.apply_scale(1.0 / float(np.linalg.norm(hi - lo)))
    return parts


def _as_list(parts) -> list[trimesh.Trimesh]:
    parts = [parts] if isinstance(parts, trimesh.Trimesh) else list(parts)
    if not parts:
        raise ValueError("voxelize: no mesh given")
    return parts


def _joint_bounds(parts) -> tuple[np.ndarray, np.ndarray]:
    v = np.concatenate([np.asarray(p.vertices, float) for p in parts])
    return v.min(0), v.max(0)


def surface_points(mesh: trimesh.Trimesh, spacing: float) -> np.ndarray:
    """Deterministic points on every triangle (vertices included) with lattice spacing ≤ ``spacing``; (N, 3)."""
    tri = np.asarray(mesh.triangles, float)                         # (F, 3, 3)
    if len(tri) == 0:
        return np.zeros((0, 3))
    edges = np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2).max(1)
    n_sub = np.maximum(1, np.ceil(edges / spacing)).astype(int)
    out = []
    for n in np.unique(n_sub):
        t = tri[n_sub == n]
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = i + j <= n
        bary = np.stack([i[keep], j[keep]], axis=1) / n               # (K, 2)
        a, e1, e2 = t[:, 0], t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
        pts = a[:, None] + bary[None, :, :1] * e1[:, None] + bary[None, :, 1:] * e2[:, None]
        out.append(pts.reshape(-1, 3))
    return np.concatenate(out)


MAX_HALFSPACE_PLANES = 96
"""Convex parts with at most this many distinct face planes use the exact half-space test; others ray tests."""


def _face_planes(mesh: trimesh.Trimesh) -> np.ndarray:
    """Distinct face planes (K, 4) as (normal, offset): inside is ``n·p <= d``."""
    n = np.asarray(mesh.face_normals, float)
    d = np.einsum("ij,ij->i", n, np.asarray(mesh.triangles_center, float))
    return np.unique(np.round(np.c_[n, d], 10), axis=0)


def _halfspace_contains(planes: np.ndarray, points: np.ndarray, eps: float) -> np.ndarray:
    """Inside (or on) every plane: containment for a convex watertight mesh."""
    inside = np.ones(len(points), bool)
    for nx, ny, nz, dd in planes:
        inside &= points @ np.array([nx, ny, nz]) <= dd + eps
    return inside


def voxelize(parts, resolution: int = 32, supersample: int = 2, surface_spacing: float = 0.4,
             center_tol: float = 1e-4) -> tuple[np.ndarray, np.ndarray, float]:
    """Voxelise an object given as one mesh or a list of (possibly overlapping) part meshes.

    parts: ``trimesh.Trimesh`` or list of them, in the world frame, bounding box centred at the origin
        (R2N2 normalisation; see :func:`normalize_parts`).
    resolution: grid size D.
    supersample: containment points per voxel and axis (k³ per voxel).
    surface_spacing: surface sample spacing in voxel units.
    Returns ``(occupancy, translate, scale)``: bool (D, D, D) indexed [x, y, z]; translate (3,) = per-axis
    bounding-box minimum; scale = largest bounding-box extent (the grid side).
    """
    parts = _as_list(parts)
    lo, hi = _joint_bounds(parts)
    scale = float((hi - lo).max())
    if scale <= 0:
        raise ValueError("voxelize: the mesh has an empty bounding box")
    centre = (lo + hi) / 2
    if np.abs(centre).max() > center_tol * scale:
        raise ValueError(f"voxelize: bounding-box centre must be at the origin (R2N2 grid convention), got "
                         f"{centre.round(6).tolist()}; normalise first with psvh.data.voxelize.normalize_parts")
    D, k = int(resolution), int(supersample)
    m = float(lo.min())
    h = scale / D
    occ = np.zeros((D, D, D), bool)

    def to_index(p):
        return np.clip(np.floor((p - m) / h).astype(np.int64), 0, D - 1)

    for part in parts:
        surf = surface_points(part, surface_spacing * h)
        idx = to_index(surf)
        shell = np.zeros((D, D, D), bool)
        shell[idx[:, 0], idx[:, 1], idx[:, 2]] = True
        occ |= shell
        if not part.is_watertight:
            occ |= ndimage.binary_fill_holes(shell)
            continue
        plo, phi = np.asarray(part.bounds[0]), np.asarray(part.bounds[1])
        i0, i1 = to_index(plo), to_index(phi) + 1                       # voxel range [i0, i1) per axis
        axes = [m + h * (np.arange(i0[a] * k, i1[a] * k) + 0.5) / k for a in range(3)]
        gx, gy, gz = np.meshgrid(*axes, indexing="ij")
        pts = np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=1)
        n = i1 - i0
        # only voxels the surface did not already mark need a containment test
        todo = ~shell[i0[0]:i1[0], i0[1]:i1[1], i0[2]:i1[2]]
        todo = np.broadcast_to(todo[:, None, :, None, :, None], (n[0], k, n[1], k, n[2], k)).ravel()
        inside = np.zeros(len(pts), bool)
        planes = _face_planes(part) if part.is_convex else None
        if planes is not None and len(planes) <= MAX_HALFSPACE_PLANES:
            inside[todo] = _halfspace_contains(planes, pts[todo], eps=1e-9 * scale)
        elif todo.any():
            inside[todo] = part.contains(pts[todo])
        inside = inside.reshape(n[0], k, n[1], k, n[2], k).any(axis=(1, 3, 5))
        occ[i0[0]:i1[0], i0[1]:i1[1], i0[2]:i1[2]] |= inside
    return occ, lo.astype(np.float64), scale


def voxel_centers(translate, scale: float, resolution: int = 32) -> np.ndarray:
    """World coordinates (D,) of voxel centres along every axis: ``min(translate) + scale·(i + 0.5)/D``."""
    return float(np.min(translate)) + float(scale) * (np.arange(resolution) + 0.5) / resolution
