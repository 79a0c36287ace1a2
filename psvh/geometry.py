"""Camera and pose geometry. **The one place where psvh's conventions are defined**; other modules point here.

Frames
------
* **World** = ShapeNet v1 model frame (+y up), the frame of R2N2's renderings and binvox files.
* **Unit grid**: the network's 32³ voxels live in ``q ∈ [-0.5, 0.5]³``; voxel ``[i, j, k]`` (axes x, y, z)
  has centre ``q = ((i, j, k) + 0.5) / D - 0.5``. A model's binvox grid maps to world by
  ``p = s·q + c`` (``s`` = header scale, ``c`` = grid centre, ≈ 0 for R2N2; see :mod:`psvh.data.binvox`).
* **Camera** (OpenCV): x right, y down, z forward (viewing direction). A point maps by ``X = R q + t``.
* **Pixels**: continuous coordinates ``(u, v)``; u grows along columns, v along rows, and the pixel at
  (row r, column c) has its centre at ``(c + 0.5, r + 0.5)``. The image spans ``[0, W] × [0, H]``.
  Projection: ``u = fx·X/Z + cx``, ``v = fy·Y/Z + cy``.

Pose (paper §Pose parametrization)
----------------------------------
``p = [θ1, θ2, θ3, t_u, t_v, t_Z]``. Angles are **turns** (radians / 2π), periodic with period 1, normalised
to ``[0, 1)``: ``R = Rz(2πθ3) · Rx(2πθ2) · Ry(2πθ1)``. For R2N2 cameras this gives
``θ1 = (azimuth + 90°)/360``, ``θ2 = -elevation/360 (mod 1)``, ``θ3 = 0.5 + in_plane/360`` — the middle angle stays
far from gimbal lock and θ3 far from the wrap-around. ``(t_u, t_v)`` is the pixel offset of the projected
object (grid) centre from the principal point, ``t_Z`` its depth in **grid units**:
``t = [t_u/fx·t_Z, t_v/fy·t_Z, t_Z]``.

R2N2 cameras (SPEC §6)
----------------------
Metadata ``azimuth elevation in_plane distance_ratio fov`` (degrees): camera centre
``C = d·(cos el·cos az, sin el, cos el·sin az)``, ``d = 1.75·distance_ratio``, looking at the origin, up +y;
``f = 35/32·W`` px, principal point at the image centre. Because projection is invariant to scaling the camera
frame, the pose that maps the *unit grid* into the image is ``(R, (R(c·1 − C))/s)`` — so
``t_Z = 1.75·distance_ratio / s``.

Precision
---------
Every function here runs with autocast disabled (:func:`full_precision`): under bf16 autocast a rotation
built by matmuls keeps ~3 significant digits, which quantises geodesic errors into 0°, 7.2°, 10.1°, …
"""

from __future__ import annotations

import contextlib
import functools
import math

import numpy as np
import torch
from torch import Tensor


def full_precision(fn):
    """Run ``fn`` with CPU and CUDA autocast disabled, so its matmuls keep their inputs' dtype."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with contextlib.ExitStack() as stack:
            for device in ("cpu", "cuda"):
                if torch.is_autocast_enabled(device):
                    stack.enter_context(torch.autocast(device, enabled=False))
            return fn(*args, **kwargs)

    return wrapper

TWO_PI = 2.0 * math.pi
R2N2_DISTANCE_SCALE = 1.75
R2N2_FOCAL_PER_WIDTH = 35.0 / 32.0


# --------------------------------------------------------------------------------------------- intrinsics
def intrinsics_matrix(focal: float | Tensor, width: float, height: float | None = None,
                      principal_point: tuple[float, float] | None = None,
                      dtype: torch.dtype = torch.float32) -> Tensor:
    """Pinhole K (3×3, or B×3×3 when ``focal`` is a B-tensor). Principal point defaults to the image centre
    ``(W/2, H/2)`` in the continuous pixel convention above."""
    height = width if height is None else height
    cx, cy = (width / 2.0, height / 2.0) if principal_point is None else principal_point
    focal = torch.as_tensor(focal, dtype=dtype)
    K = torch.zeros(focal.shape + (3, 3), dtype=dtype, device=focal.device)
    K[..., 0, 0] = focal
    K[..., 1, 1] = focal
    K[..., 0, 2] = cx
    K[..., 1, 2] = cy
    K[..., 2, 2] = 1.0
    return K


def r2n2_intrinsics(width: int = 137, dtype: torch.dtype = torch.float32) -> Tensor:
    """K of an R2N2 rendering: f = 35/32·W, principal point at the centre (149.84 px at W = 137)."""
    return intrinsics_matrix(R2N2_FOCAL_PER_WIDTH * width, width, dtype=dtype)


def crop_intrinsics(K: Tensor, x0: float | Tensor, y0: float | Tensor) -> Tensor:
    """K after cropping the image at top-left pixel offset ``(x0, y0)`` (columns, rows): cx -= x0, cy -= y0.

    K: (..., 3, 3); x0, y0: scalars or (...) tensors. Focal lengths are unchanged.
    """
    K = K.clone()
    K[..., 0, 2] = K[..., 0, 2] - torch.as_tensor(x0, dtype=K.dtype)
    K[..., 1, 2] = K[..., 1, 2] - torch.as_tensor(y0, dtype=K.dtype)
    return K


@full_precision
def resize_intrinsics(K: Tensor, scale_x: float, scale_y: float | None = None) -> Tensor:
    """K after resizing the image by ``scale_x`` (width) and ``scale_y`` (height): u' = s·u scales f and c."""
    scale_y = scale_x if scale_y is None else scale_y
    S = torch.diag(torch.tensor([scale_x, scale_y, 1.0], dtype=K.dtype, device=K.device))
    return S @ K


# ---------------------------------------------------------------------------------------------- rotations
def _axis_rotation(axis: str, angle: Tensor) -> Tensor:
    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(angle), torch.zeros_like(angle)
    if axis == "x":
        rows = (one, zero, zero, zero, c, -s, zero, s, c)
    elif axis == "y":
        rows = (c, zero, s, zero, one, zero, -s, zero, c)
    else:
        rows = (c, -s, zero, s, c, zero, zero, zero, one)
    return torch.stack(rows, dim=-1).reshape(angle.shape + (3, 3))


@full_precision
def euler_to_matrix(angles: Tensor) -> Tensor:
    """Rotation matrices from Euler angles in turns. angles: (..., 3) [θ1, θ2, θ3] → (..., 3, 3) with
    ``R = Rz(2πθ3) Rx(2πθ2) Ry(2πθ1)``. Periodic: θ and θ + 1 give the same R."""
    a = angles * TWO_PI
    return _axis_rotation("z", a[..., 2]) @ _axis_rotation("x", a[..., 1]) @ _axis_rotation("y", a[..., 0])


@full_precision
def matrix_to_euler(R: Tensor) -> Tensor:
    """Inverse of :func:`euler_to_matrix`: (..., 3, 3) → (..., 3) turns in [0, 1).

    Ambiguous only at gimbal lock (θ2 = ±1/4 turn), which R2N2 cameras (|elevation| ≤ 30°) never reach.
    """
    # R = Rz(c) Rx(b) Ry(a): R[2,1] = sin b, R[2,0] = -cos b sin a, R[2,2] = cos b cos a,
    # R[0,1] = -sin c cos b, R[1,1] = cos c cos b
    b = torch.asin(R[..., 2, 1].clamp(-1.0, 1.0))
    a = torch.atan2(-R[..., 2, 0], R[..., 2, 2])
    c = torch.atan2(-R[..., 0, 1], R[..., 1, 1])
    return torch.remainder(torch.stack([a, b, c], dim=-1) / TWO_PI, 1.0)


def wrap_turns(delta: Tensor) -> Tensor:
    """Signed angle difference in turns, wrapped to [-0.5, 0.5): 0.98 − 0.02 → −0.04."""
    return torch.remainder(delta + 0.5, 1.0) - 0.5


@full_precision
def rotation_geodesic_deg(R1: Tensor, R2: Tensor) -> Tensor:
    """Geodesic angle between rotations (..., 3, 3) in degrees: arccos((tr(R1ᵀR2) − 1)/2)."""
    trace = (R1.transpose(-1, -2) @ R2).diagonal(dim1=-2, dim2=-1).sum(-1)
    cos = ((trace - 1.0) / 2.0).clamp(-1.0, 1.0)
    return torch.rad2deg(torch.acos(cos))


# ------------------------------------------------------------------------------------------------ poses
@full_precision
def pose_to_rt(pose: Tensor, K: Tensor) -> tuple[Tensor, Tensor]:
    """6-D pose (B, 6) and K (B, 3, 3) → R (B, 3, 3), t (B, 3), with t = [t_u/fx·t_Z, t_v/fy·t_Z, t_Z]."""
    R = euler_to_matrix(pose[..., :3])
    tz = pose[..., 5]
    t = torch.stack([pose[..., 3] / K[..., 0, 0] * tz, pose[..., 4] / K[..., 1, 1] * tz, tz], dim=-1)
    return R, t


@full_precision
def rt_to_pose(R: Tensor, t: Tensor, K: Tensor) -> Tensor:
    """Inverse of :func:`pose_to_rt`: R (B, 3, 3), t (B, 3) with t_Z > 0, K (B, 3, 3) → pose (B, 6)."""
    tz = t[..., 2]
    tu = t[..., 0] / tz * K[..., 0, 0]
    tv = t[..., 1] / tz * K[..., 1, 1]
    return torch.cat([matrix_to_euler(R), torch.stack([tu, tv, tz], dim=-1)], dim=-1)


def camera_direction(azimuth_deg: Tensor | np.ndarray | float,
                     elevation_deg: Tensor | np.ndarray | float) -> Tensor | np.ndarray:
    """Unit world direction (..., 3) from the origin towards an R2N2 camera: (cos el cos az, sin el, cos el sin az).

    Angles in degrees, (...). Tensors give a tensor; numpy arrays or floats give a float64 numpy array (the
    renderer's lights use it without a round trip through torch).
    """
    xp = torch if isinstance(azimuth_deg, Tensor) else np
    az, el = xp.deg2rad(azimuth_deg), xp.deg2rad(elevation_deg)
    return xp.stack([xp.cos(el) * xp.cos(az), xp.sin(el), xp.cos(el) * xp.sin(az)], -1)


@full_precision
def look_at_rotation(azimuth_deg: Tensor, elevation_deg: Tensor) -> tuple[Tensor, Tensor]:
    """R2N2 camera: world→camera rotation R (..., 3, 3) and unit camera direction C/|C| (..., 3).

    The camera sits at :func:`camera_direction`, looks at the origin, up = +y.
    """
    direction = camera_direction(azimuth_deg, elevation_deg)
    forward = -direction
    up = torch.zeros_like(forward)
    up[..., 1] = 1.0
    right = torch.nn.functional.normalize(torch.linalg.cross(forward, up), dim=-1)
    down = torch.linalg.cross(forward, right)
    return torch.stack([right, down, forward], dim=-2), direction


@full_precision
def r2n2_camera(azimuth_deg: Tensor, elevation_deg: Tensor, distance_ratio: Tensor
                ) -> tuple[Tensor, Tensor, Tensor]:
    """R2N2 camera in the **world** frame (SPEC §6) for metadata angles in degrees and distance ratios, all (...).

    Returns R (..., 3, 3) world→camera (:func:`look_at_rotation`), t (..., 3) with ``X = R p + t``, and the
    camera centre C (..., 3) ``= 1.75·distance_ratio·(cos el cos az, sin el, cos el sin az) = −Rᵀt``.
    Project world points with :func:`project_points` and :func:`r2n2_intrinsics`; a pixel's ray leaves C along
    ``Rᵀ K⁻¹ (u, v, 1)``.
    """
    R, direction = look_at_rotation(azimuth_deg, elevation_deg)
    C = direction * (R2N2_DISTANCE_SCALE * distance_ratio)[..., None]
    return R, -(R @ C[..., None])[..., 0], C


@full_precision
def r2n2_pose(azimuth_deg: Tensor, elevation_deg: Tensor, distance_ratio: Tensor, grid_scale: Tensor,
              grid_center: Tensor | float, K: Tensor, in_plane_deg: Tensor | float = 0.0) -> Tensor:
    """Ground-truth 6-D pose **in grid units** for R2N2 metadata (SPEC §6).

    azimuth_deg, elevation_deg, distance_ratio: (B,) from ``rendering_metadata.txt``.
    grid_scale: (B,) binvox header scale s; grid_center: (B,) or scalar, world coordinate c of the grid centre
    on every axis (``Voxels.center_offset``, ≈ 0). K: (B, 3, 3) intrinsics of the image the pose refers to.
    Returns (B, 6) with t_Z = 1.75·distance_ratio/s for a centred grid.
    """
    R, _, C = r2n2_camera(azimuth_deg, elevation_deg, distance_ratio)
    in_plane = torch.as_tensor(in_plane_deg, dtype=R.dtype)
    if torch.any(in_plane != 0):
        R = _axis_rotation("z", torch.deg2rad(in_plane).expand(R.shape[:-2])) @ R
    c = torch.as_tensor(grid_center, dtype=R.dtype).expand(distance_ratio.shape)[..., None].expand(C.shape)
    t = (R @ (c - C)[..., None])[..., 0] / grid_scale[..., None]
    return rt_to_pose(R, t, K)


# ------------------------------------------------------------------------------------------- projection
def unit_grid_axis(resolution: int = 32, dtype: torch.dtype = torch.float32,
                   device: torch.device | str | None = None) -> Tensor:
    """(D,) voxel-centre coordinates along one axis of the unit grid: ``(i + 0.5) / D − 0.5``."""
    return (torch.arange(resolution, dtype=dtype, device=device) + 0.5) / resolution - 0.5


def unit_grid_centers(resolution: int = 32, dtype: torch.dtype = torch.float32,
                      device: torch.device | str | None = None) -> Tensor:
    """Voxel centres of the unit grid, (D³, 3), flattened in [x, y, z] C-order (x slowest), so that values
    computed per point reshape to a (D, D, D) volume indexed [x, y, z]."""
    axis = unit_grid_axis(resolution, dtype, device)
    return torch.stack(torch.meshgrid(axis, axis, axis, indexing="ij"), dim=-1).reshape(-1, 3)


@full_precision
def world_to_camera(points: Tensor, R: Tensor, t: Tensor) -> Tensor:
    """X = R q + t. points: (B, N, 3) or (N, 3); R: (B, 3, 3); t: (B, 3) → (B, N, 3)."""
    return points @ R.transpose(-1, -2) + t[..., None, :]


def camera_to_pixel(X: Tensor, K: Tensor, eps: float = 1e-6) -> tuple[Tensor, Tensor]:
    """Perspective projection. X: (B, N, 3) camera frame; K: (B, 3, 3) → uv (B, N, 2) pixels, depth (B, N).

    Depths ≤ eps are clamped to eps before dividing (the result is then meaningless but finite); callers
    mask such points using the returned depth.
    """
    depth = X[..., 2]
    z = depth.clamp(min=eps)
    u = K[..., None, 0, 0] * X[..., 0] / z + K[..., None, 0, 2]
    v = K[..., None, 1, 1] * X[..., 1] / z + K[..., None, 1, 2]
    return torch.stack([u, v], dim=-1), depth


@full_precision
def project_points(points: Tensor, R: Tensor, t: Tensor, K: Tensor) -> tuple[Tensor, Tensor]:
    """World/grid points (B, N, 3) → pixels (B, N, 2) and camera depth (B, N) under pose (R, t) and K."""
    return camera_to_pixel(world_to_camera(points, R, t), K)
