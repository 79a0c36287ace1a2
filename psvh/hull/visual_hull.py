"""The probabilistic single-view visual hull (PSVH) layer (paper §PSVH layer).

``H(q) = S(π(K (R(p) q + t(p))))`` for every voxel centre ``q`` of the unit grid (frames in
:mod:`psvh.geometry`): each voxel reads the silhouette probability where it projects. One batched
``grid_sample`` call; no loops over voxels or images.

* **Out-of-image points read 0** (zero padding), and so do points at or behind the camera (depth ≤ eps):
  nothing outside the viewing frustum is inside the hull. Values stay finite for any pose.
* ``sampling="bilinear"`` is differentiable in S and in the pose; ``"nearest"`` reproduces the authors'
  TensorFlow demo (then pose gradients come only from ``pose_grad="paper"``).
* ``samples_per_voxel=8`` takes the max over the 8 points at ±1/4 voxel on each axis, ``27`` over the
  3×3×3 lattice at 0, ±1/3 voxel: a conservative hull that keeps parts thinner than a voxel (legs, wings)
  whose centre projects just outside the mask, as surface-inclusive voxels (ShapeNetVox32) have them.
* ``pose_grad="paper"`` replaces autograd's pose gradient by the paper's: dl/dp = Σ_q dl/dH(q) · ∇_q H(q) ·
  ∂q/∂p, with ∇_q H from three fixed central-difference 3-D convolution kernels. ``"autograd"`` differentiates
  the bilinear sampling exactly.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from psvh.geometry import camera_to_pixel, pose_to_rt, unit_grid_centers, world_to_camera

Sampling = Literal["bilinear", "nearest"]
PoseGrad = Literal["autograd", "paper"]


def _subvoxel_offsets(samples_per_voxel: int, resolution: int, dtype, device) -> Tensor:
    """(P, 3) offsets in grid units around a voxel centre."""
    if samples_per_voxel == 1:
        return torch.zeros(1, 3, dtype=dtype, device=device)
    if samples_per_voxel in (8, 27):
        # 8: the corners of the half-size cube (±1/4 voxel); 27: the 3×3×3 lattice at 0, ±1/3 voxel, which
        # contains the centre, so its hull is never smaller than the 1-sample hull
        steps, q = ((-1, 1), 0.25) if samples_per_voxel == 8 else ((-1, 0, 1), 1.0 / 3.0)
        lattice = torch.tensor([[sx, sy, sz] for sx in steps for sy in steps for sz in steps],
                               dtype=dtype, device=device)
        return lattice * (q / resolution)
    raise ValueError(f"samples_per_voxel must be 1, 8 or 27, got {samples_per_voxel}")


def sample_silhouette(silhouette: Tensor, points_cam: Tensor, K: Tensor, sampling: Sampling = "bilinear",
                      eps: float = 1e-4) -> Tensor:
    """Read ``silhouette`` (B, 1, H, W) at the projections of camera-frame points (B, N, 3) → (B, N).

    Points outside the image or at depth ≤ eps read 0.
    """
    B, _, H, W = silhouette.shape
    uv, depth = camera_to_pixel(points_cam, K, eps=eps)
    # continuous pixel coords (centre of pixel c at c+0.5) → grid_sample's [-1, 1] with align_corners=False
    scale = torch.tensor([2.0 / W, 2.0 / H], dtype=uv.dtype, device=uv.device)
    grid = uv * scale - 1.0
    in_front = depth > eps
    # park points behind the camera far outside the image, so they read exactly 0 without NaN/inf
    grid = torch.where(in_front[..., None], grid.clamp(-4.0, 4.0), torch.full_like(grid, 8.0))
    values = F.grid_sample(silhouette, grid[:, None], mode=sampling, padding_mode="zeros", align_corners=False)
    return values[:, 0, 0]


def spatial_gradient(volume: Tensor, resolution: int) -> Tensor:
    """∇_q of a (B, 1, D, D, D) volume indexed [x, y, z] in the unit grid, by three fixed central-difference
    kernels (one-sided at the border, via replicate padding). Returns (B, 3, D, D, D), per grid unit."""
    kernel = volume.new_zeros(3, 1, 3, 3, 3)
    kernel[0, 0, 0, 1, 1], kernel[0, 0, 2, 1, 1] = -0.5, 0.5
    kernel[1, 0, 1, 0, 1], kernel[1, 0, 1, 2, 1] = -0.5, 0.5
    kernel[2, 0, 1, 1, 0], kernel[2, 0, 1, 1, 2] = -0.5, 0.5
    padded = F.pad(volume, (1, 1, 1, 1, 1, 1), mode="replicate")
    return F.conv3d(padded, kernel) * resolution  # per voxel → per grid unit (voxel size = 1/D)


class _PaperPoseGradient(torch.autograd.Function):
    """H from centre points with the paper's pose gradient: dl/dX = dl/dH · R ∇_q H (camera frame)."""

    @staticmethod
    def forward(ctx, silhouette, points_cam, K, R, hull_fn):
        with torch.enable_grad():
            s = silhouette.detach().requires_grad_(silhouette.requires_grad)
            hull = hull_fn(s, points_cam.detach(), K.detach())
        ctx.save_for_backward(R)
        ctx.graph = (s, hull)
        return hull.detach()

    @staticmethod
    def backward(ctx, grad_hull):
        (R,) = ctx.saved_tensors
        s, hull = ctx.graph
        grad_s = None
        if s.requires_grad:
            (grad_s,) = torch.autograd.grad(hull, s, grad_hull, retain_graph=False)
        D = hull.shape[-1]
        grad_q = spatial_gradient(hull.detach(), D)  # (B, 3, D, D, D) per grid unit
        w = (grad_q * grad_hull).flatten(2).transpose(1, 2)  # (B, N, 3)  dl/dH · ∇_q H
        # q = Rᵀ(X − t) ⇒ ∇_X = R ∇_q
        grad_points = w @ R.transpose(-1, -2)
        return grad_s, grad_points, None, None, None


def visual_hull(silhouette: Tensor, pose: Tensor, K: Tensor, resolution: int = 32,
                sampling: Sampling = "bilinear", samples_per_voxel: int = 1,
                pose_grad: PoseGrad = "autograd") -> Tensor:
    """Probabilistic single-view visual hull.

    Args:
        silhouette: (B, 1, H, W) object probability S in [0, 1] on the input image.
        pose: (B, 6) ``[θ1, θ2, θ3, t_u, t_v, t_Z]`` mapping the unit grid into the camera
            (turns, pixels, grid units; :mod:`psvh.geometry`).
        K: (B, 3, 3) intrinsics of the image S is defined on (pixels).
        resolution: D, voxels per axis.
        sampling: ``"bilinear"`` or ``"nearest"`` lookup of S.
        samples_per_voxel: 1 (voxel centre), 8 or 27 (max over sub-voxel points).
        pose_grad: ``"autograd"`` or ``"paper"`` (spatial-gradient kernels).

    Returns:
        H: (B, 1, D, D, D), indexed [x, y, z] of the unit grid, values in [0, 1]; 0 outside the image
        and behind the camera.
    """
    if silhouette.dim() != 4 or silhouette.shape[1] != 1:
        raise ValueError(f"silhouette must be (B, 1, H, W), got {tuple(silhouette.shape)}")
    B = silhouette.shape[0]
    if pose.shape != (B, 6):
        raise ValueError(f"pose must be ({B}, 6), got {tuple(pose.shape)}")
    if K.shape != (B, 3, 3):
        raise ValueError(f"K must be ({B}, 3, 3), got {tuple(K.shape)}")
    if sampling not in ("bilinear", "nearest"):
        raise ValueError(f"sampling must be 'bilinear' or 'nearest', got {sampling!r}")
    if pose_grad not in ("autograd", "paper"):
        raise ValueError(f"pose_grad must be 'autograd' or 'paper', got {pose_grad!r}")
    dtype, device = pose.dtype, pose.device
    silhouette = silhouette.to(dtype)
    K = K.to(dtype)
    centers = unit_grid_centers(resolution, dtype=dtype, device=device)  # (N, 3)
    offsets = _subvoxel_offsets(samples_per_voxel, resolution, dtype, device)  # (P, 3)
    R, t = pose_to_rt(pose, K)
    centers_cam = world_to_camera(centers, R, t)  # (B, N, 3)
    offsets_cam = offsets @ R.transpose(-1, -2)  # (B, P, 3): rotate sub-voxel offsets into the camera

    def hull_from_centers(s: Tensor, x_cam: Tensor, k: Tensor, off: Tensor = offsets_cam) -> Tensor:
        pts = (x_cam[:, None] + off[:, :, None]).reshape(B, -1, 3)  # (B, P·N, 3)
        values = sample_silhouette(s, pts, k, sampling).reshape(B, off.shape[1], -1).amax(dim=1)
        return values.reshape(B, 1, resolution, resolution, resolution)

    if pose_grad == "autograd":
        return hull_from_centers(silhouette, centers_cam, K)
    return _PaperPoseGradient.apply(silhouette, centers_cam, K, R,
                                    lambda s, x, k: hull_from_centers(s, x, k, offsets_cam.detach()))


class VisualHull(nn.Module):
    """:func:`visual_hull` as a module with its options fixed (built from config with ``_target_``)."""

    def __init__(self, resolution: int = 32, sampling: Sampling = "bilinear", samples_per_voxel: int = 1,
                 pose_grad: PoseGrad = "autograd"):
        super().__init__()
        self.resolution, self.sampling = resolution, sampling
        self.samples_per_voxel, self.pose_grad = samples_per_voxel, pose_grad
        _subvoxel_offsets(samples_per_voxel, resolution, torch.float32, "cpu")  # validate early

    def forward(self, silhouette: Tensor, pose: Tensor, K: Tensor) -> Tensor:
        return visual_hull(silhouette, pose, K, self.resolution, self.sampling, self.samples_per_voxel,
                           self.pose_grad)

    def extra_repr(self) -> str:
        return (f"resolution={self.resolution}, sampling={self.sampling}, "
                f"samples_per_voxel={self.samples_per_voxel}, pose_grad={self.pose_grad}")
