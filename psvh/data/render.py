"""Ray-cast renderer for R2N2-style views: 137×137 RGBA, transparent background; Lambertian shading of flat
colours (generator version 1) or, given an ``appearance``, the materials of :mod:`psvh.data.materials`
(version 2). Geometry (which triangle each ray hits, hence alpha) does not depend on the appearance.

Camera: the R2N2 camera of :mod:`psvh.geometry` (SPEC §6), the one definition the hull, poses and previews
use. For a metadata line ``azimuth elevation 0 distance_ratio 25`` (degrees) :func:`psvh.geometry.r2n2_camera`
gives the world→camera rotation R, translation t and centre C, :func:`psvh.geometry.r2n2_intrinsics` the pinhole
K (``f = 35/32·W`` px, principal point ``(W/2, W/2)``); pixel (row r, col c) is centred at
``(u, v) = (c + 0.5, r + 0.5)``. Each view's camera is built once in float64 torch and used here as numpy.

Rays are cast with trimesh's embree backend, all pixels of all requested views in one call. Pixels whose
3×3 neighbourhood mixes hits and misses are re-cast with ``supersample²`` rays for an
anti-aliased alpha edge.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
import trimesh

from psvh import geometry

WORLD_UP = np.array([0.0, 1.0, 0.0])   # world +y (psvh.geometry's frames); lights come from above


def _cameras(views: Sequence[Sequence[float]], image_size: int) -> tuple[np.ndarray, ...]:
    """geometry's R2N2 cameras of views (azimuth, elevation, distance_ratio) as float64 numpy:
    R (V, 3, 3), t (V, 3), C (V, 3) and K (3, 3)."""
    a = torch.as_tensor(np.asarray(views, np.float64).reshape(-1, 3))
    R, t, C = geometry.r2n2_camera(a[:, 0], a[:, 1], a[:, 2])
    K = geometry.r2n2_intrinsics(int(image_size), dtype=torch.float64)
    return R.numpy(), t.numpy(), C.numpy(), K.numpy()


def camera_center(azimuth: float, elevation: float, distance_ratio: float) -> np.ndarray:
    """World position (3,) of an R2N2 camera; angles in degrees."""
    return _cameras([(azimuth, elevation, distance_ratio)], 1)[2][0]


def world_to_camera_rotation(azimuth: float, elevation: float) -> np.ndarray:
    """(3, 3) rotation R whose rows are the camera x (right), y (down), z (forward) axes in world coordinates,
    so that a world point p maps to the camera frame by ``R @ (p - C)``."""
    return _cameras([(azimuth, elevation, 1.0)], 1)[0][0]


def focal_length(image_size: int = 137) -> float:
    """R2N2 focal length in pixels for a square image of side ``image_size``."""
    return float(geometry.r2n2_intrinsics(int(image_size), dtype=torch.float64)[0, 0])


def _project(points: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray) -> np.ndarray:
    """World points (N, 3) → pixels (V, N, 2) as (u, v) under V cameras R (V, 3, 3), t (V, 3) and K (3, 3),
    by :func:`psvh.geometry.project_points`."""
    R, t = torch.from_numpy(R), torch.from_numpy(t)
    K = torch.from_numpy(K).expand(len(R), 3, 3)
    return geometry.project_points(torch.as_tensor(points, dtype=torch.float64), R, t, K)[0].numpy()


def project_points(points: np.ndarray, azimuth: float, elevation: float, distance_ratio: float,
                   image_size: int = 137) -> np.ndarray:
    """Project world points (N, 3) to continuous pixel coordinates (N, 2) as (u, v) = (column, row)."""
    R, t, _, K = _cameras([(azimuth, elevation, distance_ratio)], image_size)
    return _project(np.asarray(points, np.float64).reshape(-1, 3), R, t, K)[0]


def _pixel_rays(R: np.ndarray, K: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """World ray directions (N, 3), not normalised, through continuous pixel positions uv (N, 2):
    ``Rᵀ K⁻¹ (u, v, 1)`` for K (3, 3) and one world-to-camera rotation R (3, 3) or one per ray (N, 3, 3)."""
    d_cam = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(uv))], axis=1)
    if R.ndim == 2:
        return d_cam @ R   # = (R.T @ d_cam.T).T
    return np.einsum("ni,nij->nj", d_cam, R)


def _as_mesh(parts_or_mesh, colors) -> tuple[trimesh.Trimesh, np.ndarray]:
    """Concatenate parts; return the mesh and per-face RGB (F, 3) floats in [0, 1]."""
    parts = [parts_or_mesh] if isinstance(parts_or_mesh, trimesh.Trimesh) else list(parts_or_mesh)
    if not parts:
        raise ValueError("render: no mesh given")
    if colors is None:
        colors = np.full((len(parts), 3), 0.7)
    colors = np.asarray(colors, float)
    if colors.ndim == 1:
        colors = np.broadcast_to(colors, (len(parts), 3))
    n_faces = sum(len(p.faces) for p in parts)
    if colors.shape not in ((len(parts), 3), (n_faces, 3)):
        raise ValueError(f"colors must have shape ({len(parts)}, 3) (one RGB per part) or ({n_faces}, 3) (one "
                         f"per face of the concatenated parts), got {colors.shape}")
    if colors.max() > 1.0:
        colors = colors / 255.0
    mesh = parts[0] if len(parts) == 1 else trimesh.util.concatenate(parts)
    per_face = len(colors) == n_faces  # (P == F: each part is one face, both readings agree)
    face_color = colors if per_face else np.repeat(colors, [len(p.faces) for p in parts], axis=0)
    return mesh, face_color


def random_light(rng: np.random.Generator, azimuth: float, elevation: float) -> dict:
    """A directional light roughly from the camera side and above, plus ambient level."""
    d = geometry.camera_direction(azimuth, elevation) + WORLD_UP * rng.uniform(0.3, 1.2) + rng.normal(0, 0.5, 3)
    return {"direction": d / np.linalg.norm(d), "ambient": float(rng.uniform(0.25, 0.4)),
            "diffuse": float(rng.uniform(0.6, 0.8))}


def render_views(parts_or_mesh, colors, views: Sequence[tuple[float, float, float]], image_size: int = 137,
                 lights: Sequence[dict] | None = None, rng: np.random.Generator | None = None,
                 supersample: int = 2, appearance=None) -> np.ndarray:
    """Render several views of one object.

    parts_or_mesh: a ``trimesh.Trimesh`` or a list of them (parts; any triangle meshes).
    colors: (P, 3) RGB per part, or (F, 3) per face of the concatenated parts, in [0, 1] (or 0–255); None = grey.
    views: (azimuth, elevation, distance_ratio) per view, degrees.
    lights: one dict per view (``direction`` (3,) towards the light, ``ambient``, ``diffuse``); when None they
        are drawn from ``rng`` (default: a fixed light from the camera side).
    appearance: a :class:`psvh.data.materials.Appearance` (one material per part; ``colors`` is then unused):
        version 2's shading, ``lights`` being :func:`psvh.data.materials.random_lights` dicts (None: drawn
        from ``rng``, else :func:`psvh.data.materials.default_lights`). None: version 1's flat shading.
    Returns uint8 (V, H, W, 4) RGBA; background alpha 0, object alpha 255, anti-aliased edges.
    """
    mesh, face_color = _as_mesh(parts_or_mesh, colors)
    S = int(image_size)
    if appearance is not None:
        return _render_v2(parts_or_mesh, mesh, views, S, lights, rng, supersample, appearance)
    if lights is None:
        if rng is not None:
            lights = [random_light(rng, az, el) for az, el, _ in views]
        else:
            lights = [{"direction": _default_dir(az, el), "ambient": 0.3, "diffuse": 0.7} for az, el, _ in views]
    return _render(mesh, views, S, supersample, _flat_shader(mesh.face_normals, face_color, lights))


def _flat_shader(normals: np.ndarray, face_color: np.ndarray, lights: Sequence[dict]):
    """Version 1's shading: per-face colour × (ambient + diffuse × Lambert) of one directional light."""
    light_dir = np.array([np.asarray(li["direction"], float) / np.linalg.norm(li["direction"]) for li in lights])
    light_amb = np.array([float(li["ambient"]) for li in lights])
    light_dif = np.array([float(li["diffuse"]) for li in lights])

    def shade(tri_idx, ray_dirs, view_idx):
        hit = tri_idx >= 0
        out = np.zeros((len(tri_idx), 3))
        n = normals[tri_idx[hit]]
        d = ray_dirs[hit]
        n = np.where((np.einsum("ij,ij->i", n, d) > 0)[:, None], -n, n)  # two-sided: face the camera
        vh = view_idx[hit]
        lam = np.clip(np.einsum("ij,ij->i", n, light_dir[vh]), 0, None)
        out[hit] = face_color[tri_idx[hit]] * (light_amb[vh] + light_dif[vh] * lam)[:, None]
        return np.clip(out, 0, 1), hit

    return shade


def _render_v2(parts_or_mesh, mesh, views, S, lights, rng, supersample, appearance) -> np.ndarray:
    """Version 2: :class:`psvh.data.materials.Shader` of ``appearance`` on the same ray casting."""
    from psvh.data import materials

    parts = [parts_or_mesh] if isinstance(parts_or_mesh, trimesh.Trimesh) else list(parts_or_mesh)
    if len(appearance.materials) != len(parts):
        raise ValueError(f"appearance has {len(appearance.materials)} materials for {len(parts)} parts")
    if lights is None:
        lights = [materials.random_lights(rng, az, el) if rng is not None else materials.default_lights(az, el)
                  for az, el, _ in views]
    face_part = np.repeat(np.arange(len(parts)), [len(p.faces) for p in parts])
    centers = _cameras(views, S)[2]
    return _render(mesh, views, S, supersample, materials.Shader(mesh, face_part, appearance, lights, centers))


def _render(mesh: trimesh.Trimesh, views, S: int, supersample: int, shade) -> np.ndarray:
    """Cast the rays of every view and shade the hits: ``shade(tri (N,), dirs (N, 3), view (N,))`` gives
    RGB (N, 3) in [0, 1] and the hit mask (N,)."""
    V = len(views)
    intersector = mesh.ray  # embree when available; cached on the mesh

    rots, trans, centers, K = _cameras(views, S)   # (V, 3, 3), (V, 3), (V, 3), (3, 3)

    # pass 1: one ray per pixel centre, only inside each view's projected bounding rectangle
    uv_verts = _project(np.asarray(mesh.vertices, np.float64), rots, trans, K)   # (V, N, 2)
    pix_v, pix_r, pix_c = [], [], []
    for v, uvp in enumerate(uv_verts):
        c0, r0 = np.clip(np.floor(uvp.min(0)).astype(int) - 1, 0, S)
        c1, r1 = np.clip(np.ceil(uvp.max(0)).astype(int) + 1, 0, S)
        rr, cc = np.meshgrid(np.arange(r0, r1), np.arange(c0, c1), indexing="ij")
        pix_v.append(np.full(rr.size, v))
        pix_r.append(rr.ravel())
        pix_c.append(cc.ravel())
    pix_v, pix_r, pix_c = np.concatenate(pix_v), np.concatenate(pix_r), np.concatenate(pix_c)
    dirs = _pixel_rays(rots[pix_v], K, np.stack([pix_c + 0.5, pix_r + 0.5], axis=1))
    origins = centers[pix_v]
    tri = np.full((V, S, S), -1, np.int64)
    tri[pix_v, pix_r, pix_c] = intersector.intersects_first(origins, dirs)

    rgb = np.zeros((V, S, S, 3))
    alpha = np.zeros((V, S, S))
    prgb, phit = shade(tri[pix_v, pix_r, pix_c], dirs, pix_v)
    rgb[pix_v, pix_r, pix_c] = prgb
    alpha[pix_v, pix_r, pix_c] = phit

    if supersample > 1:
        # edge pixels: the 3×3 neighbourhood mixes hits and misses
        h0 = tri >= 0
        hitp = np.pad(h0, ((0, 0), (1, 1), (1, 1)), mode="edge")
        edge = np.zeros((V, S, S), bool)
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                if dr or dc:
                    edge |= hitp[:, 1 + dr:1 + dr + S, 1 + dc:1 + dc + S] != h0
        vi, ri, ci = np.nonzero(edge)
        if len(vi):
            k = supersample
            off = (np.arange(k) + 0.5) / k
            ou, ov = np.meshgrid(off, off, indexing="xy")
            sub = np.stack([ou.ravel(), ov.ravel()], axis=1)                       # (k², 2)
            suv = (np.stack([ci, ri], axis=1)[:, None, :] + sub[None]).reshape(-1, 2)
            sview = np.repeat(vi, k * k)
            sdirs = _pixel_rays(rots[sview], K, suv)
            sorig = centers[sview]
            stri = intersector.intersects_first(sorig, sdirs)
            srgb, shit = shade(stri, sdirs, sview)
            srgb = srgb.reshape(-1, k * k, 3)
            shit = shit.reshape(-1, k * k)
            cnt = shit.sum(1)
            a = cnt / (k * k)
            col = np.where(cnt[:, None] > 0, srgb.sum(1) / np.maximum(cnt, 1)[:, None], 0)
            rgb[vi, ri, ci] = col
            alpha[vi, ri, ci] = a

    out = np.zeros((V, S, S, 4), np.uint8)
    out[..., :3] = (rgb * 255 + 0.5).astype(np.uint8)
    out[..., 3] = (alpha * 255 + 0.5).astype(np.uint8)
    out[..., :3][out[..., 3] == 0] = 0
    return out


def _default_dir(azimuth: float, elevation: float) -> np.ndarray:
    d = geometry.camera_direction(azimuth, elevation) + 0.8 * WORLD_UP
    return d / np.linalg.norm(d)


def render_view(parts_or_mesh, colors, azimuth: float, elevation: float, distance_ratio: float,
                image_size: int = 137, light: dict | None = None, rng: np.random.Generator | None = None,
                supersample: int = 2) -> np.ndarray:
    """Render one view; uint8 (H, W, 4) RGBA. See :func:`render_views` for the arguments."""
    return render_views(parts_or_mesh, colors, [(azimuth, elevation, distance_ratio)], image_size,
                        lights=None if light is None else [light], rng=rng, supersample=supersample)[0]
