"""Ray-cast renderer for R2N2-style views: 137×137 RGBA, transparent background, Lambertian shading.

Camera (SPEC §6; conventions written once in :mod:`psvh.geometry`): for a metadata line
``azimuth elevation 0 distance_ratio 25`` (degrees) the camera centre is
``C = d·(cos el·cos az, sin el, cos el·sin az)`` with ``d = 1.75·distance_ratio``, looking at the origin with
world up +y. Camera axes (OpenCV): forward ``z = -C/|C|``, right ``x = normalize(z × up)``, down ``y = z × x``.
Pinhole with ``f = 35/32·W`` px and principal point ``(W/2, W/2)``; pixel (row r, col c) is centred at
``(u, v) = (c + 0.5, r + 0.5)``.

Rays are cast with trimesh's embree backend, all pixels of all requested views in one call. Pixels whose
3×3 neighbourhood mixes hits and misses are re-cast with ``supersample²`` rays for an
anti-aliased alpha edge.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import trimesh

R2N2_DISTANCE_SCALE = 1.75
R2N2_FOCAL_PER_WIDTH = 35.0 / 32.0
WORLD_UP = np.array([0.0, 1.0, 0.0])


def camera_center(azimuth: float, elevation: float, distance_ratio: float) -> np.ndarray:
    """World position (3,) of an R2N2 camera; angles in degrees."""
    az, el = np.deg2rad(azimuth), np.deg2rad(elevation)
    d = R2N2_DISTANCE_SCALE * distance_ratio
    return d * np.array([np.cos(el) * np.cos(az), np.sin(el), np.cos(el) * np.sin(az)])


def world_to_camera_rotation(azimuth: float, elevation: float) -> np.ndarray:
    """(3, 3) rotation R whose rows are the camera x (right), y (down), z (forward) axes in world coordinates,
    so that a world point p maps to the camera frame by ``R @ (p - C)``."""
    c = camera_center(azimuth, elevation, 1.0)
    z = -c / np.linalg.norm(c)
    x = np.cross(z, WORLD_UP)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])


def focal_length(image_size: int = 137) -> float:
    """R2N2 focal length in pixels for a square image of side ``image_size``."""
    return R2N2_FOCAL_PER_WIDTH * image_size


def project_points(points: np.ndarray, azimuth: float, elevation: float, distance_ratio: float,
                   image_size: int = 137) -> np.ndarray:
    """Project world points (N, 3) to continuous pixel coordinates (N, 2) as (u, v) = (column, row)."""
    R = world_to_camera_rotation(azimuth, elevation)
    X = (np.asarray(points, float) - camera_center(azimuth, elevation, distance_ratio)) @ R.T
    f, c = focal_length(image_size), image_size / 2.0
    return np.stack([f * X[:, 0] / X[:, 2] + c, f * X[:, 1] / X[:, 2] + c], axis=1)


def _pixel_rays(R: np.ndarray, uv: np.ndarray, image_size: int) -> np.ndarray:
    """World ray directions (N, 3), not normalised, through continuous pixel positions uv (N, 2);
    R is one world-to-camera rotation (3, 3) or one per ray (N, 3, 3)."""
    f, c = focal_length(image_size), image_size / 2.0
    d_cam = np.stack([(uv[:, 0] - c) / f, (uv[:, 1] - c) / f, np.ones(len(uv))], axis=1)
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
    c = camera_center(azimuth, elevation, 1.0)
    d = c / np.linalg.norm(c) + WORLD_UP * rng.uniform(0.3, 1.2) + rng.normal(0, 0.5, 3)
    return {"direction": d / np.linalg.norm(d), "ambient": float(rng.uniform(0.25, 0.4)),
            "diffuse": float(rng.uniform(0.6, 0.8))}


def render_views(parts_or_mesh, colors, views: Sequence[tuple[float, float, float]], image_size: int = 137,
                 lights: Sequence[dict] | None = None, rng: np.random.Generator | None = None,
                 supersample: int = 2) -> np.ndarray:
    """Render several views of one object.

    parts_or_mesh: a ``trimesh.Trimesh`` or a list of them (parts; any triangle meshes).
    colors: (P, 3) RGB per part, or (F, 3) per face of the concatenated parts, in [0, 1] (or 0–255); None = grey.
    views: (azimuth, elevation, distance_ratio) per view, degrees.
    lights: one dict per view (``direction`` (3,) towards the light, ``ambient``, ``diffuse``); when None they
        are drawn from ``rng`` (default: a fixed light from the camera side).
    Returns uint8 (V, H, W, 4) RGBA; background alpha 0, object alpha 255, anti-aliased edges.
    """
    mesh, face_color = _as_mesh(parts_or_mesh, colors)
    V, S = len(views), int(image_size)
    if lights is None:
        if rng is not None:
            lights = [random_light(rng, az, el) for az, el, _ in views]
        else:
            lights = [{"direction": _default_dir(az, el), "ambient": 0.3, "diffuse": 0.7} for az, el, _ in views]
    normals = mesh.face_normals
    light_dir = np.array([np.asarray(li["direction"], float) / np.linalg.norm(li["direction"]) for li in lights])
    light_amb = np.array([float(li["ambient"]) for li in lights])
    light_dif = np.array([float(li["diffuse"]) for li in lights])
    intersector = mesh.ray  # embree when available; cached on the mesh

    rots = np.array([world_to_camera_rotation(az, el) for az, el, _ in views])   # (V, 3, 3)
    centers = [camera_center(az, el, dr) for az, el, dr in views]

    # pass 1: one ray per pixel centre, only inside each view's projected bounding rectangle
    verts = np.asarray(mesh.vertices, float)
    pix_v, pix_r, pix_c = [], [], []
    for v, (az, el, dr) in enumerate(views):
        uvp = project_points(verts, az, el, dr, S)
        c0, r0 = np.clip(np.floor(uvp.min(0)).astype(int) - 1, 0, S)
        c1, r1 = np.clip(np.ceil(uvp.max(0)).astype(int) + 1, 0, S)
        rr, cc = np.meshgrid(np.arange(r0, r1), np.arange(c0, c1), indexing="ij")
        pix_v.append(np.full(rr.size, v))
        pix_r.append(rr.ravel())
        pix_c.append(cc.ravel())
    pix_v, pix_r, pix_c = np.concatenate(pix_v), np.concatenate(pix_r), np.concatenate(pix_c)
    dirs = _pixel_rays(rots[pix_v], np.stack([pix_c + 0.5, pix_r + 0.5], axis=1), S)
    origins = np.asarray(centers)[pix_v]
    tri = np.full((V, S, S), -1, np.int64)
    tri[pix_v, pix_r, pix_c] = intersector.intersects_first(origins, dirs)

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
            sdirs = _pixel_rays(rots[sview], suv, S)
            sorig = np.asarray(centers)[sview]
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
    c = camera_center(azimuth, elevation, 1.0)
    d = c / np.linalg.norm(c) + 0.8 * WORLD_UP
    return d / np.linalg.norm(d)


def render_view(parts_or_mesh, colors, azimuth: float, elevation: float, distance_ratio: float,
                image_size: int = 137, light: dict | None = None, rng: np.random.Generator | None = None,
                supersample: int = 2) -> np.ndarray:
    """Render one view; uint8 (H, W, 4) RGBA. See :func:`render_views` for the arguments."""
    return render_views(parts_or_mesh, colors, [(azimuth, elevation, distance_ratio)], image_size,
                        lights=None if light is None else [light], rng=rng, supersample=supersample)[0]
