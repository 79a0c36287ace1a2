"""One image's reconstruction (:class:`Prediction`), its surface (:func:`probabilities_to_mesh`) and the surface's
colours seen from the input view (:func:`sample_vertex_colors`).

Frames, voxel axes and the pose convention are those of :mod:`psvh.geometry` (``X = R q + t``); the grid is the
unit grid, voxel ``[i, j, k]`` centred at ``(i + 0.5)/D − 0.5`` on each axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from psvh.geometry import project_points
from psvh.predict.images import Prepared


def probabilities_to_mesh(probs: np.ndarray, threshold: float = 0.4):
    """Closed surface of ``probs`` (D, D, D) [x, y, z] at ``threshold`` as a trimesh in the unit-grid frame
    (voxel [i, j, k] centre at ``(i + 0.5)/D − 0.5``), outward normals; ``None`` when nothing reaches it."""
    import trimesh
    from skimage.measure import marching_cubes

    probs = np.asarray(probs, dtype=np.float32)
    if probs.ndim != 3 or len(set(probs.shape)) != 1:
        raise ValueError(f"probs must be (D, D, D), got {probs.shape}")
    if not (probs >= threshold).any():
        return None
    size = probs.shape[0]
    padded = np.pad(probs, 1, constant_values=0.0)  # zeros all round: the surface closes at the boundary
    try:
        verts, faces, _, _ = marching_cubes(padded, level=float(threshold))
    except (ValueError, RuntimeError):  # e.g. every value ≥ threshold equals it exactly: no crossing
        return None
    mesh = trimesh.Trimesh((verts - 1.0 + 0.5) / size - 0.5, faces, process=True)
    if len(mesh.faces) and mesh.volume < 0:
        mesh.invert()
    return mesh


def sample_vertex_colors(vertices: np.ndarray, image: torch.Tensor | np.ndarray, R: np.ndarray, t: np.ndarray,
                         K: torch.Tensor | np.ndarray) -> np.ndarray:
    """The input view's colour at each vertex's projection: (N, 4) uint8 RGBA (alpha 255).

    vertices: (N, 3) unit-grid points; image: (3, H, W) RGB in [0, 1]; R (3, 3), t (3,): grid → camera
    (``X = R q + t``, :mod:`psvh.geometry`); K (3, 3) of that image. Bilinear between pixel centres (pixel
    ``(r, c)`` centred at ``(c + 0.5, r + 0.5)``), clamped to the border pixels outside the image. No
    visibility test: a vertex on the far side gets the colour of the point in front of it."""
    image = torch.as_tensor(image, dtype=torch.float32)
    if image.ndim != 3 or image.shape[0] != 3:
        raise ValueError(f"image must be (3, H, W), got shape {tuple(image.shape)}")
    points = torch.as_tensor(np.asarray(vertices), dtype=torch.float64).reshape(1, -1, 3)
    uv, _ = project_points(points, torch.as_tensor(np.asarray(R), dtype=torch.float64)[None],
                           torch.as_tensor(np.asarray(t), dtype=torch.float64)[None],
                           torch.as_tensor(np.asarray(K), dtype=torch.float64)[None])   # (1, N, 2) px
    height, width = image.shape[1:]
    grid = torch.stack([2.0 * uv[..., 0] / width - 1.0, 2.0 * uv[..., 1] / height - 1.0], dim=-1)
    rgb = torch.nn.functional.grid_sample(image[None], grid[:, None].float(), mode="bilinear",
                                          padding_mode="border", align_corners=False)[0, :, 0].T   # (N, 3)
    rgba = np.full((rgb.shape[0], 4), 255, np.uint8)
    rgba[:, :3] = (rgb.clamp(0.0, 1.0).numpy() * 255.0 + 0.5).astype(np.uint8)
    return rgba


@dataclass
class Prediction:
    """What the model made of one image, on the CPU.

    source: the input file; prep: its :class:`~psvh.predict.images.Prepared` (image, K, crop box);
    probs: (D, D, D) float32 occupancy probabilities [x, y, z] — V⁺, or V for a model without a trained R-Net;
    silhouette: (128, 128) float32 S-Net probabilities; pose: (6,) float32 P-Net's
    ``[θ1, θ2, θ3 (turns), t_u, t_v (px), t_Z (grid units)]``; R: (3, 3), t: (3,) float32 grid → camera
    (``X = R q + t``, t in grid units).
    """

    source: Path
    prep: Prepared
    probs: np.ndarray
    silhouette: np.ndarray
    pose: np.ndarray
    R: np.ndarray
    t: np.ndarray
    _meshes: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def occupied(self, threshold: float) -> np.ndarray:
        """(D, D, D) bool: ``probs ≥ threshold``."""
        return self.probs >= threshold

    def mesh(self, threshold: float):
        """:func:`probabilities_to_mesh` at ``threshold``, computed once per threshold; None when it has no face."""
        if threshold not in self._meshes:
            mesh = probabilities_to_mesh(self.probs, threshold)
            self._meshes[threshold] = None if mesh is None or not len(mesh.faces) else mesh
        return self._meshes[threshold]

    def vertex_colors(self, threshold: float) -> np.ndarray | None:
        """(N, 4) uint8 RGBA of :meth:`mesh`'s vertices seen from the input view (:func:`sample_vertex_colors`
        with this prediction's R, t and K); None when the mesh is."""
        mesh = self.mesh(threshold)
        if mesh is None:
            return None
        return sample_vertex_colors(mesh.vertices, self.prep.image, self.R, self.t, self.prep.K)
