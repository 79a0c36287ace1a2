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

import functools
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from psvh.geometry import full_precision, pose_to_rt, unit_grid_axis, unit_grid_centers, world_to_camera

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


_SAFE_DEPTH = 1e-2  # grid units; every point at least this far in front: no clamp or mask is needed
_EPS = 1e-4  # grid units; points at depth ≤ eps are behind the camera and read 0


def _needs_clamp(depth: Tensor) -> bool:
    """Whether some point is not safely in front of the camera. On CPU a read of the minimum depth lets the
    usual case skip the clamps and masks; on a GPU that read would stall the stream once per step, and the
    clamped path costs little there, so it is always taken (its values are the same when nothing clamps)."""
    return depth.device.type != "cpu" or bool(depth.min() <= _SAFE_DEPTH)


@functools.lru_cache(maxsize=8)
def _centers_and_one(resolution: int, dtype: torch.dtype, device: torch.device) -> Tensor:
    """(D³, 4) rows [q, 1] for the voxel centres q of :func:`unit_grid_centers`."""
    q = unit_grid_centers(resolution, dtype=dtype, device=device)
    return torch.cat([q, q.new_ones(q.shape[0], 1)], dim=1)


# Autograd's chain through the division, clamp and mask costs ~8 passes over (B, N, ·) tensors and made the
# layer 3× slower than its grid_sample; the two Functions below backpropagate in closed form instead.
class _SampleHomogeneous(torch.autograd.Function):
    """S (B, N) at g = h_xy / h_z for homogeneous points h_xy (B, N, 2), h_z (B, N, 1) in grid_sample's
    coordinates. Backward: one ``grid_sampler_2d_backward``, then dl/dh_xy = dl/dg / h_z and
    dl/dh_z = −(dl/dg · g) / h_z.

    Points at or behind the camera (h_z ≤ eps) are parked far outside the image, so they read exactly 0, and
    coordinates are clamped to ±4 so that near-zero depths stay finite. When every point is safely in front
    (the usual case) neither can matter, and both passes (and their gradient masks) are skipped.
    """

    @staticmethod
    def forward(ctx, silhouette, h_xy, h_z, mode: int, eps: float):
        clamped = _needs_clamp(h_z)
        inv_depth = (h_z.clamp(min=eps) if clamped else h_z).reciprocal()
        grid = h_xy * inv_depth
        if clamped:
            grid.clamp_(-4.0, 4.0).masked_fill_(h_z <= eps, 8.0)
        values = torch.grid_sampler_2d(silhouette, grid[:, None], mode, 0, False)[:, 0, 0]  # zeros padding
        ctx.save_for_backward(silhouette, grid, inv_depth)
        ctx.mode, ctx.clamped = mode, clamped
        return values

    @staticmethod
    def backward(ctx, grad_values):
        silhouette, grid, inv_depth = ctx.saved_tensors
        need_s, need_h = ctx.needs_input_grad[0], ctx.needs_input_grad[1] or ctx.needs_input_grad[2]
        grad_s, grad_grid = torch.ops.aten.grid_sampler_2d_backward(
            grad_values[:, None, None].contiguous(), silhouette, grid[:, None], ctx.mode, 0, False,
            [need_s, need_h])
        grad_xy = grad_z = None
        if need_h:
            grad_xy = grad_grid[:, 0].mul_(inv_depth)
            if ctx.clamped:  # clamped or parked coordinates (|g| ≥ 4) pass no gradient
                grad_xy.masked_fill_(grid.abs() >= 4.0, 0.0)
            grad_z = -torch.linalg.vecdot(grad_xy, grid)[..., None]
        return (grad_s if need_s else None), grad_xy, grad_z, None, None


class _SampleGrid(torch.autograd.Function):
    """S at the projections of every voxel centre q of the unit grid, h = G q + d with G (B, 3, 3), d (B, 3).

    The grid is separable, h[x, y, z] = G₀ c_x + G₁ c_y + G₂ c_z + d, so each of h_x, h_y, h_z is one
    broadcast addition of per-axis rows, and dl/d[G | d] = Σ_q dl/dh · [q, 1] is one (B, 3, D³) × (D³, 4)
    matmul. Everything is planar, (B, D³) per coordinate: elementwise ops over an innermost axis of 2 (x, y
    interleaved, as grid_sample stores them) run ~5× slower on CPU, so only grid_sample's own input and output
    are interleaved. When some point is not safely in front of the camera, it is :class:`_SampleHomogeneous`
    with its clamps and masks instead.
    """

    @staticmethod
    def forward(ctx, silhouette, G, d, resolution: int, mode: int, eps: float):
        B, D = G.shape[0], resolution
        axis = unit_grid_axis(D, G.dtype, G.device)  # (D,)
        rows = [G[:, :, i, None] * axis for i in range(3)]  # 3 × (B, 3, D): axis i's term of h_x, h_y, h_z
        rows[0] = rows[0] + d[..., None]
        # (B, 3, D, D) planes over (x, y), then (B, 3, D, D, D) = (B, 3, D³)
        h = (rows[0][..., :, None, None] + rows[1][..., None, :, None]) + rows[2][..., None, None, :]
        h = h.view(B, 3, D**3)
        ctx.resolution, ctx.mode = resolution, mode
        ctx.planar = not _needs_clamp(h[:, 2])
        if not ctx.planar:  # near or behind the camera: the general path
            h = h.transpose(1, 2)
            return _SampleHomogeneous.forward(ctx, silhouette, h[..., :2], h[..., 2:], mode, eps)
        inv_depth = h[:, 2].reciprocal()  # (B, N)
        grid = G.new_empty(B, 1, D**3, 2)
        torch.mul(h[:, 0], inv_depth, out=grid[:, 0, :, 0])
        torch.mul(h[:, 1], inv_depth, out=grid[:, 0, :, 1])
        values = torch.grid_sampler_2d(silhouette, grid, mode, 0, False)[:, 0, 0]  # zeros padding
        ctx.save_for_backward(silhouette, grid, inv_depth)
        return values

    @staticmethod
    def backward(ctx, grad_values):
        if not ctx.planar:
            grad_s, grad_xy, grad_z = _SampleHomogeneous.backward(ctx, grad_values)[:3]
            grad_h = None if grad_xy is None else torch.cat([grad_xy, grad_z], dim=2).transpose(1, 2)
        else:
            silhouette, grid, inv_depth = ctx.saved_tensors
            need_s, need_h = ctx.needs_input_grad[0], ctx.needs_input_grad[1] or ctx.needs_input_grad[2]
            B, N = inv_depth.shape
            grad_s, grad_grid = torch.ops.aten.grid_sampler_2d_backward(
                grad_values.reshape(B, 1, 1, N), silhouette, grid, ctx.mode, 0, False, [need_s, need_h])
            grad_h = None
            if need_h:  # dl/dh_xy = dl/dg / h_z,  dl/dh_z = −Σ dl/dh_xy · g
                grad_h = grad_grid.new_empty(B, 3, N)
                for c in range(2):
                    torch.mul(grad_grid[:, 0, :, c], inv_depth, out=grad_h[:, c])
                torch.mul(grad_h[:, 0], grid[:, 0, :, 0], out=grad_h[:, 2])
                grad_h[:, 2].addcmul_(grad_h[:, 1], grid[:, 0, :, 1]).neg_()
            grad_s = grad_s if need_s else None
        grad_G = grad_d = None
        if grad_h is not None:
            q1 = _centers_and_one(ctx.resolution, grad_h.dtype, grad_h.device)  # (N, 4): [q, 1]
            grad_Gd = grad_h @ q1  # (B, 3, 4)
            grad_G, grad_d = grad_Gd[..., :3], grad_Gd[..., 3]  # (B, 3, 3), (B, 3)
        return grad_s, grad_G, grad_d, None, None, None


_MODES = {"bilinear": 0, "nearest": 1}


def _to_grid_matrix(K: Tensor, height: int, width: int) -> Tensor:
    """M (B, 3, 3) = (pixel → grid_sample's [-1, 1], align_corners=False: pixel c's centre at c + 0.5) · K,
    so that for a camera point X, M X = (z·g_x, z·g_y, z). K gets no gradient: it is the fixed camera."""
    to_grid = torch.tensor([[2.0 / width, 0.0, -1.0], [0.0, 2.0 / height, -1.0], [0.0, 0.0, 1.0]],
                           dtype=K.dtype, device=K.device)
    return to_grid @ K.detach()


def sample_silhouette(silhouette: Tensor, points_cam: Tensor, K: Tensor, sampling: Sampling = "bilinear",
                      eps: float = _EPS) -> Tensor:
    """Read ``silhouette`` (B, 1, H, W) at the projections of camera-frame points (B, N, 3) → (B, N).

    Points outside the image or at depth ≤ eps read 0. Differentiable in ``silhouette`` and ``points_cam``.
    """
    h = points_cam @ _to_grid_matrix(K.to(points_cam.dtype), *silhouette.shape[-2:]).transpose(-1, -2)
    return _SampleHomogeneous.apply(silhouette.contiguous(), h[..., :2], h[..., 2:], _MODES[sampling], eps)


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


@full_precision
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
    offsets = _subvoxel_offsets(samples_per_voxel, resolution, dtype, device)  # (P, 3)
    R, t = pose_to_rt(pose, K)
    if pose_grad == "autograd" and samples_per_voxel == 1:
        # the common case, ~2× faster: from the grid's separability, without (B, D³, 3) camera points
        M = _to_grid_matrix(K, *silhouette.shape[-2:])
        G, d = M @ R, (M @ t[..., None])[..., 0]  # h = M (R q + t) = G q + d
        values = _SampleGrid.apply(silhouette.contiguous(), G, d, resolution, _MODES[sampling], _EPS)
        return values.reshape(B, 1, resolution, resolution, resolution)
    centers = unit_grid_centers(resolution, dtype=dtype, device=device)  # (N, 3)
    centers_cam = world_to_camera(centers, R, t)  # (B, N, 3)
    offsets_cam = offsets @ R.transpose(-1, -2)  # (B, P, 3): rotate sub-voxel offsets into the camera

    def hull_from_centers(s: Tensor, x_cam: Tensor, k: Tensor, off: Tensor = offsets_cam) -> Tensor:
        if off.shape[1] == 1:  # the voxel centre only: no offset, no max
            return sample_silhouette(s, x_cam, k, sampling).reshape(B, 1, resolution, resolution, resolution)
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
