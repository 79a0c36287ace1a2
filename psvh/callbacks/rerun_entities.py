"""Rerun entities of one reconstruction, shared by the training callback (:mod:`.rerun_logger`) and
``python -m psvh.predict``. Pure functions: arrays in, Rerun archetypes out.

Frames (:mod:`psvh.geometry`): the unit grid ``[-0.5, 0.5]³`` is the world, right-handed, y up; a camera is
logged as the grid ← camera transform (Rᵀ, −Rᵀ t) of the pose X = R q + t, with an OpenCV (RDF) pinhole.
"""

from __future__ import annotations

import numpy as np

try:
    import rerun as rr
except ModuleNotFoundError as exc:  # the one place both users of rerun import it: say what to do
    if exc.name != "rerun":
        raise
    raise ModuleNotFoundError("rerun-sdk is not installed: `pip install rerun-sdk` (in the dev extras), or train "
                              "without the recording (callbacks=none, or ~callbacks.rerun to keep the other "
                              "callbacks)", name="rerun") from None

SILHOUETTE_ALPHA = 0.6
SILHOUETTE_RGB = {"silhouette_gt": (0, 255, 0), "silhouette_pred": (255, 0, 255)}  # overlay colours


def to_uint8(x: np.ndarray) -> np.ndarray:
    """Values in [0, 1] (clipped) → uint8, rounded."""
    return (np.clip(x, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def grid_frame(rec: rr.RecordingStream, root: str) -> None:
    """Static coordinate convention and the unit grid's bounding box under ``root``."""
    rec.log(root, rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)
    rec.log(f"{root}/grid_bounds", rr.Boxes3D(half_sizes=[[0.5, 0.5, 0.5]], colors=[[128, 128, 128]], radii=0.002),
            static=True)


def camera(K: np.ndarray, R: np.ndarray, t: np.ndarray, width: int, height: int) -> tuple[rr.Transform3D, rr.Pinhole]:
    """The camera of pose (R (3, 3), t (3,)) and intrinsics K (3, 3, pixels): its grid ← camera transform and
    its pinhole, with the image plane drawn just behind the unit grid."""
    R_t = np.asarray(R, np.float32).T
    t = np.asarray(t, np.float32)
    depth = float(t[2])
    plane = depth + 0.5 * np.sqrt(3.0) if np.isfinite(depth) and depth > 0 else 1.0
    transform = rr.Transform3D(translation=-R_t @ t, mat3x3=R_t, relation=rr.TransformRelation.ParentFromChild)
    pinhole = rr.Pinhole(image_from_camera=K, resolution=[width, height], camera_xyz=rr.ViewCoordinates.RDF,
                         image_plane_distance=plane)
    return transform, pinhole


def silhouette_overlay(prob: np.ndarray, rgb: tuple[int, int, int]) -> np.ndarray:
    """(H, W) probability → (H, W, 4) uint8 overlay of colour ``rgb`` with alpha ``0.6·p``."""
    out = np.empty(prob.shape + (4,), dtype=np.uint8)
    out[..., :3] = rgb
    out[..., 3] = to_uint8(SILHOUETTE_ALPHA * prob)
    return out


def voxel_points(probs: np.ndarray, threshold: float, colormap: str = "viridis") -> rr.Points3D:
    """Voxels with p ≥ threshold of a (D, D, D) grid indexed [x, y, z], as points at their centres
    ``((i, j, k) + 0.5) / D − 0.5`` with radius half a voxel, coloured by p through a matplotlib colormap."""
    import matplotlib

    index = np.argwhere(probs >= threshold)
    size = probs.shape[0]
    centres = (index.astype(np.float32) + 0.5) / size - 0.5
    p = probs[tuple(index.T)]
    colors = (matplotlib.colormaps[colormap](np.clip(p, 0.0, 1.0))[:, :3] * 255).astype(np.uint8)
    return rr.Points3D(centres, colors=colors, radii=0.5 / size)
