"""psvh.hull.visual_hull: the PSVH layer against finite differences, a naive loop, and analytic hulls."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from psvh.geometry import intrinsics_matrix, pose_to_rt, project_points, rt_to_pose, unit_grid_centers
from psvh.hull import VisualHull, spatial_gradient, visual_hull

D64 = torch.float64
# a generic pose: the unit grid seen obliquely, off-centre, 2.5 grid units away
POSE = torch.tensor([[0.13, 0.93, 0.52, 1.5, -2.0, 2.5]], dtype=D64)


def _blob(width: int, cx: float, cy: float, sigma: float) -> torch.Tensor:
    """A smooth silhouette (1, 1, W, W): a Gaussian centred at pixel coordinates (cx, cy)."""
    centres = torch.arange(width, dtype=D64) + 0.5
    v, u = torch.meshgrid(centres, centres, indexing="ij")
    return torch.exp(-((u - cx) ** 2 + (v - cy) ** 2) / (2 * sigma**2))[None, None]


def _K(width: int) -> torch.Tensor:
    return intrinsics_matrix(35.0 / 32.0 * width, width, dtype=D64)[None]


def _projections(pose: torch.Tensor, K: torch.Tensor, resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """uv (B, D, D, D, 2) and depth (B, D, D, D) of the voxel centres."""
    R, t = pose_to_rt(pose, K)
    uv, depth = project_points(unit_grid_centers(resolution, dtype=D64)[None], R, t, K)
    D = resolution
    return uv.reshape(-1, D, D, D, 2).numpy(), depth.reshape(-1, D, D, D).numpy()


# ------------------------------------------------------------------------------------ naive loop reference
def _rotation_numpy(turns: np.ndarray) -> np.ndarray:
    a, b, c = 2 * math.pi * turns
    Ry = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    Rx = np.array([[1, 0, 0], [0, math.cos(b), -math.sin(b)], [0, math.sin(b), math.cos(b)]])
    Rz = np.array([[math.cos(c), -math.sin(c), 0], [math.sin(c), math.cos(c), 0], [0, 0, 1]])
    return Rz @ Rx @ Ry


def _naive_hull(S: np.ndarray, pose: np.ndarray, K: np.ndarray, D: int, sampling: str) -> np.ndarray:
    """One voxel at a time: project its centre, look S up by hand (zero outside the image)."""
    H, W = S.shape
    R = _rotation_numpy(pose[:3])
    tz = pose[5]
    t = np.array([pose[3] / K[0, 0] * tz, pose[4] / K[1, 1] * tz, tz])

    def pixel(r: int, c: int) -> float:
        return float(S[r, c]) if 0 <= r < H and 0 <= c < W else 0.0

    out = np.zeros((D, D, D))
    for i in range(D):
        for j in range(D):
            for k in range(D):
                X = R @ ((np.array([i, j, k]) + 0.5) / D - 0.5) + t
                if X[2] <= 1e-4:
                    continue
                u = K[0, 0] * X[0] / X[2] + K[0, 2]
                v = K[1, 1] * X[1] / X[2] + K[1, 2]
                if sampling == "nearest":  # the pixel whose square [c, c+1) × [r, r+1) holds (u, v)
                    out[i, j, k] = pixel(math.floor(v), math.floor(u))
                    continue
                x, y = u - 0.5, v - 0.5  # pixel centres at integer (x, y)
                c0, r0 = math.floor(x), math.floor(y)
                wx, wy = x - c0, y - r0
                out[i, j, k] = ((1 - wx) * (1 - wy) * pixel(r0, c0) + wx * (1 - wy) * pixel(r0, c0 + 1)
                                + (1 - wx) * wy * pixel(r0 + 1, c0) + wx * wy * pixel(r0 + 1, c0 + 1))
    return out


@pytest.mark.parametrize("sampling", ["bilinear", "nearest"])
def test_matches_naive_loop_reference(sampling):
    g = torch.Generator().manual_seed(0)
    S = torch.rand(1, 1, 12, 14, generator=g, dtype=D64)  # non-square on purpose
    K = intrinsics_matrix(15.0, 14, 12, principal_point=(6.5, 6.0), dtype=D64)[None]
    # off-centre and close: part of the grid projects outside the image
    pose = torch.tensor([[0.31, 0.07, 0.66, 3.0, -1.0, 1.6]], dtype=D64)
    H = visual_hull(S, pose, K, resolution=4, sampling=sampling)
    ref = _naive_hull(S[0, 0].numpy(), pose[0].numpy(), K[0].numpy(), 4, sampling)
    assert H.shape == (1, 1, 4, 4, 4)
    np.testing.assert_allclose(H[0, 0].numpy(), ref, atol=1e-12)
    assert (ref == 0).sum() > 0 and (ref > 0).sum() > 32  # both inside and outside the image are exercised


# ------------------------------------------------------------------------------------------- gradients
def test_gradcheck_silhouette():
    S = _blob(16, 8.5, 7.5, 3.0).requires_grad_()
    assert torch.autograd.gradcheck(lambda s: visual_hull(s, POSE, _K(16), resolution=6), (S,))


@pytest.mark.parametrize("component", range(6), ids=["theta1", "theta2", "theta3", "t_u", "t_v", "t_Z"])
def test_gradcheck_pose(component):
    S, K = _blob(32, 17.0, 15.0, 6.0), _K(32)

    def hull_of(x):
        pose = torch.cat([POSE[:, :component], x, POSE[:, component + 1:]], dim=1)
        return visual_hull(S, pose, K, resolution=6)

    x = POSE[:, component:component + 1].clone().requires_grad_()
    assert torch.autograd.gradcheck(hull_of, (x,), eps=1e-6, atol=1e-6, rtol=1e-4)
    (grad,) = torch.autograd.grad(hull_of(x).sum(), x)
    assert grad.abs().item() > 1e-3  # the hull does depend on this component


def test_paper_pose_gradient_agrees_with_autograd():
    width, D = 64, 16
    S, K = _blob(width, 35.0, 30.0, 8.0), _K(width)
    q = unit_grid_centers(D, dtype=D64).reshape(D, D, D, 3)
    weight = torch.exp(-((q - torch.tensor([0.1, -0.05, 0.15], dtype=D64)) ** 2).sum(-1) / 0.08)[None, None]
    grads = {}
    for mode in ("autograd", "paper"):
        pose = POSE.clone().requires_grad_()
        s = S.clone().requires_grad_()
        hull = visual_hull(s, pose, K, resolution=D, pose_grad=mode)
        (hull * weight).sum().backward()
        grads[mode] = (pose.grad[0], s.grad, hull.detach())
    torch.testing.assert_close(grads["paper"][2], grads["autograd"][2])  # same forward
    torch.testing.assert_close(grads["paper"][1], grads["autograd"][1])  # same exact gradient w.r.t. S
    a, p = grads["autograd"][0], grads["paper"][0]
    assert torch.nn.functional.cosine_similarity(a, p, dim=0).item() > 0.9
    assert 0.5 < p.norm().item() / a.norm().item() < 2.0


def test_paper_pose_gradient_with_nearest_sampling():
    """Nearest sampling has no autograd pose gradient; the paper's kernels still give one, close to bilinear's."""
    width, D = 64, 16
    S, K = _blob(width, 35.0, 30.0, 8.0), _K(width)
    pose = POSE.clone().requires_grad_()
    visual_hull(S, pose, K, resolution=D, sampling="nearest", pose_grad="paper").sum().backward()
    nearest = pose.grad[0].clone()
    pose.grad = None
    visual_hull(S, pose, K, resolution=D).sum().backward()
    assert torch.isfinite(nearest).all() and nearest.norm() > 0
    assert torch.nn.functional.cosine_similarity(nearest, pose.grad[0], dim=0).item() > 0.9


def test_spatial_gradient_of_linear_volume():
    D = 8
    q = unit_grid_centers(D, dtype=D64).reshape(D, D, D, 3)
    volume = (2.0 * q[..., 0] - 3.0 * q[..., 1] + 0.5 * q[..., 2])[None, None]
    grad = spatial_gradient(volume, D)
    assert grad.shape == (1, 3, D, D, D)
    inner = grad[0, :, 1:-1, 1:-1, 1:-1]
    for axis, slope in enumerate((2.0, -3.0, 0.5)):
        torch.testing.assert_close(inner[axis], torch.full_like(inner[axis], slope))
    # one-sided at the border: half the slope (replicate padding)
    torch.testing.assert_close(grad[0, 0, 0], torch.full((D, D), 1.0, dtype=D64))


# ------------------------------------------------------------------------------------------- analytic hulls
@pytest.mark.parametrize("sampling", ["bilinear", "nearest"])
@pytest.mark.parametrize("angles", [(0.0, 0.0, 0.0), (0.37, 0.93, 0.5), (0.81, 0.12, 0.27)])
def test_hull_contains_sphere(sampling, angles):
    """Sphere of radius r at the grid centre, camera on its axis: its silhouette is a disc of radius
    ρ = f·r/√(d² − r²) around the principal point, and its hull is the cone through that disc."""
    width, f, d, r, D = 128, 140.0, 2.0, 0.3, 32
    K = intrinsics_matrix(f, width, dtype=D64)[None]
    rho = f * r / math.sqrt(d * d - r * r)
    centres = torch.arange(width, dtype=D64) + 0.5
    v, u = torch.meshgrid(centres, centres, indexing="ij")
    radius = torch.sqrt((u - width / 2) ** 2 + (v - width / 2) ** 2)
    # conservative rasterisation: every pixel a lookup inside the disc can touch (within √2) is set
    S = (radius <= rho + math.sqrt(2)).to(D64)[None, None]
    pose = torch.tensor([[*angles, 0.0, 0.0, d]], dtype=D64)
    H = visual_hull(S, pose, K, resolution=D, sampling=sampling)[0, 0].numpy()

    q = unit_grid_centers(D, dtype=D64).reshape(D, D, D, 3).numpy()
    in_sphere = np.linalg.norm(q, axis=-1) < r
    uv, _ = _projections(pose, K, D)
    dist = np.linalg.norm(uv[0] - width / 2, axis=-1)
    assert in_sphere.sum() > 400
    assert (H[in_sphere] >= 0.5).all()
    assert (H[dist < rho] > 1 - 1e-9).all()  # the whole cone, not just the sphere
    assert (dist < rho).sum() > 2 * in_sphere.sum()
    far = dist > rho + 3 * math.sqrt(2)
    assert far.sum() > 1000
    assert (H[far] == 0.0).all()


def test_out_of_image_reads_zero():
    width, D = 32, 8
    S = torch.ones(1, 1, width, width, dtype=D64)  # an all-ones silhouette: only padding can give 0
    K = _K(width)
    H_in = visual_hull(S, POSE, K, resolution=D)
    assert (H_in > 0.99).float().mean() > 0.5
    for sampling in ("bilinear", "nearest"):
        far_right = torch.tensor([[0.13, 0.93, 0.52, 200.0, 0.0, 2.5]], dtype=D64)
        assert (visual_hull(S, far_right, K, resolution=D, sampling=sampling) == 0).all()
    # close to the camera: part of the grid projects outside the image and reads exactly 0 there
    close = torch.tensor([[0.13, 0.93, 0.52, 0.0, 0.0, 0.9]], dtype=D64)
    uv, depth = _projections(close, K, D)
    outside = ((uv < -1) | (uv > width + 1)).any(-1) & (depth > 0)
    inside = ((uv > 1) & (uv < width - 1)).all(-1) & (depth > 0)
    assert outside.sum() > 20 and inside.sum() > 20
    for sampling in ("bilinear", "nearest"):
        H = visual_hull(S, close, K, resolution=D, sampling=sampling).numpy()[:, 0]
        assert (H[outside] == 0).all()
        assert (H[inside] > 1 - 1e-9).all()


def test_gradcheck_with_points_near_and_behind_the_camera():
    """The clamped path (some voxel centres within 1e-2 of the camera plane or behind it) has the same
    hand-written gradients as the fast one: checked against finite differences in S and in the pose."""
    from psvh.geometry import unit_grid_centers, world_to_camera
    S = _blob(32, 17.0, 15.0, 9.0).requires_grad_()
    K = _K(32)
    pose = torch.tensor([[0.13, 0.93, 0.52, 0.5, -0.5, 0.45]], dtype=D64, requires_grad=True)
    R, t = pose_to_rt(pose.detach(), K)
    depth = world_to_camera(unit_grid_centers(6, dtype=D64), R, t)[..., 2]
    assert (depth <= 1e-2).any() and (depth > 0.2).any()  # the clamped path, with points in view
    assert torch.autograd.gradcheck(lambda s, p: visual_hull(s, p, K, resolution=6), (S, pose),
                                    eps=1e-6, atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("sampling", ["bilinear", "nearest"])
@pytest.mark.parametrize("pose_grad", ["autograd", "paper"])
@pytest.mark.parametrize("t_z", [-2.5, 0.2, 0.0])
def test_behind_camera_reads_zero_and_stays_finite(sampling, pose_grad, t_z):
    """t_Z < 0: the grid is behind the camera; t_Z = 0.2 or 0: the grid straddles the camera plane."""
    width, D = 32, 8
    S = torch.ones(1, 1, width, width, dtype=D64, requires_grad=True)
    K = _K(width)
    pose = torch.tensor([[0.13, 0.02, 0.52, 0.5, -0.5, t_z]], dtype=D64, requires_grad=True)
    H = visual_hull(S, pose, K, resolution=D, sampling=sampling, pose_grad=pose_grad)
    assert torch.isfinite(H).all() and (H >= 0).all() and (H <= 1).all()
    _, depth = _projections(pose.detach(), K, D)
    behind = depth[0] <= 1e-4
    assert behind.sum() > (D**3 if t_z < 0 else 100) - 1
    assert (H[0, 0].detach().numpy()[behind] == 0).all()
    if t_z > 0:
        assert (H > 0).any()  # points in front of the camera still see the silhouette
    weight = torch.linspace(-1.0, 1.0, D**3, dtype=D64).reshape(1, 1, D, D, D)
    (H * weight).sum().backward()
    assert torch.isfinite(S.grad).all()
    if pose.grad is not None:
        assert torch.isfinite(pose.grad).all()


def test_nearest_and_bilinear_agree_away_from_edges():
    width, D = 64, 16
    S = torch.zeros(1, 1, width, width, dtype=D64)
    S[..., 10:41, 12:51] = 1.0  # covers u ∈ [12, 51], v ∈ [10, 41]
    K = _K(width)
    pose = torch.tensor([[0.21, 0.95, 0.47, 2.0, 3.0, 2.2]], dtype=D64)
    Hb = visual_hull(S, pose, K, resolution=D)[0, 0].numpy()
    Hn = visual_hull(S, pose, K, resolution=D, sampling="nearest")[0, 0].numpy()
    uv, _ = _projections(pose, K, D)
    u, v = uv[0, ..., 0], uv[0, ..., 1]
    m = 1.01  # a bilinear lookup touches pixel centres within 1 px per axis
    well_inside = (u > 12 + m) & (u < 51 - m) & (v > 10 + m) & (v < 41 - m)
    well_outside = (u < 12 - m) | (u > 51 + m) | (v < 10 - m) | (v > 41 + m)
    assert well_inside.sum() > 200 and well_outside.sum() > 200
    np.testing.assert_allclose(Hb[well_inside], 1.0, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(Hn[well_inside], 1.0)
    np.testing.assert_array_equal(Hb[well_outside], 0.0)
    np.testing.assert_array_equal(Hn[well_outside], 0.0)
    assert set(np.unique(Hn)) <= {0.0, 1.0}
    edge = ~(well_inside | well_outside)
    assert ((Hb[edge] > 0) & (Hb[edge] < 1)).any()  # bilinear does interpolate at the edges


# ------------------------------------------------------------------------------------------ sub-voxel samples
@pytest.mark.parametrize("sampling", ["bilinear", "nearest"])
@pytest.mark.parametrize("samples, steps, fraction", [(8, (-1, 1), 0.25), (27, (-1, 0, 1), 1 / 3)])
def test_sub_voxel_samples_are_max_over_shifted_grids(sampling, samples, steps, fraction):
    """H8 (H27) = max over the unit grids shifted by ±1/4 voxel (0, ±1/3 voxel): q + o ↦ R q + (t + R o)."""
    D = 8
    g = torch.Generator().manual_seed(1)
    S = torch.rand(1, 1, 32, 32, generator=g, dtype=D64)
    K = _K(32)
    H8 = visual_hull(S, POSE, K, resolution=D, sampling=sampling, samples_per_voxel=samples)
    R, t = pose_to_rt(POSE, K)
    shifted = []
    for o in [(sx, sy, sz) for sx in steps for sy in steps for sz in steps]:
        offset = torch.tensor(o, dtype=D64) * fraction / D
        pose_o = rt_to_pose(R, t + (R @ offset[:, None])[..., 0], K)
        shifted.append(visual_hull(S, pose_o, K, resolution=D, sampling=sampling))
    torch.testing.assert_close(H8, torch.stack(shifted).amax(0))


@pytest.mark.parametrize("sampling", ["bilinear", "nearest"])
def test_eight_samples_contain_one_sample_hull(sampling):
    width, D = 128, 32
    K = _K(width)
    S = _blob(width, 60.0, 70.0, 25.0)
    S = (S > 0.5).to(D64)  # a binary disc, larger than a voxel's footprint
    for angles in [(0.13, 0.93, 0.52), (0.6, 0.05, 0.45), (0.9, 0.9, 0.1)]:
        pose = torch.tensor([[*angles, 2.0, -3.0, 2.0]], dtype=D64)
        H1 = visual_hull(S, pose, K, resolution=D, sampling=sampling)
        H8 = visual_hull(S, pose, K, resolution=D, sampling=sampling, samples_per_voxel=8)
        assert (H8 >= H1).all()
        assert (H8 >= 0.5).sum() > (H1 >= 0.5).sum()


@pytest.mark.parametrize("sampling", ["bilinear", "nearest"])
def test_27_samples_contain_one_sample_hull_for_any_silhouette(sampling):
    """The 3×3×3 lattice holds the voxel centre, so H27 ≥ H1 even where S has sub-voxel detail."""
    g = torch.Generator().manual_seed(4)
    S = (torch.rand(2, 1, 64, 64, generator=g, dtype=D64) > 0.7).to(D64)
    pose = torch.tensor([[0.13, 0.93, 0.52, 2.0, -3.0, 2.0], [0.6, 0.05, 0.45, 0.0, 1.0, 1.8]], dtype=D64)
    K = _K(64).expand(2, 3, 3)
    H1 = visual_hull(S, pose, K, resolution=16, sampling=sampling)
    H27 = visual_hull(S, pose, K, resolution=16, sampling=sampling, samples_per_voxel=27)
    assert (H27 >= H1 - 1e-12).all()  # the 1-sample hull takes a faster path: equal up to rounding
    assert (H27 > H1 + 1e-6).any()


def test_eight_samples_keep_thin_parts():
    """A one-pixel line that voxel centres mostly miss: 8 samples per voxel find more of it."""
    width, D = 128, 16
    S = torch.zeros(1, 1, width, width, dtype=D64)
    S[..., :, 64] = 1.0
    K = _K(width)
    pose = torch.tensor([[0.13, 0.93, 0.52, 0.3, 0.0, 2.0]], dtype=D64)
    H1 = visual_hull(S, pose, K, resolution=D, sampling="nearest")
    H8 = visual_hull(S, pose, K, resolution=D, sampling="nearest", samples_per_voxel=8)
    assert (H8 >= 0.5).sum() > 2 * (H1 >= 0.5).sum()


@pytest.mark.parametrize("sampling", ["bilinear", "nearest"])
def test_fast_one_sample_path_matches_camera_points(sampling):
    """The 1-sample hull is built from the grid's separability; it equals sampling S at R q + t, in value
    and in its gradients."""
    from psvh.geometry import unit_grid_centers, world_to_camera
    from psvh.hull.visual_hull import sample_silhouette
    g = torch.Generator().manual_seed(5)
    D, width = 8, 32
    S = torch.rand(2, 1, width, width, generator=g, dtype=D64, requires_grad=True)
    pose = torch.tensor([[0.13, 0.93, 0.52, 2.0, -3.0, 2.0], [0.6, 0.05, 0.45, 0.0, 1.0, 1.8]], dtype=D64,
                        requires_grad=True)
    K = _K(width).expand(2, 3, 3)
    w = torch.rand(2, 1, D, D, D, generator=g, dtype=D64)
    fast = visual_hull(S, pose, K, resolution=D, sampling=sampling)
    grads_fast = torch.autograd.grad((fast * w).sum(), (S, pose))
    R, t = pose_to_rt(pose, K)
    slow = sample_silhouette(S, world_to_camera(unit_grid_centers(D, dtype=D64), R, t), K, sampling)
    slow = slow.reshape(2, 1, D, D, D)
    grads_slow = torch.autograd.grad((slow * w).sum(), (S, pose))
    torch.testing.assert_close(fast, slow)
    for a, b in zip(grads_fast, grads_slow):
        torch.testing.assert_close(a, b)


# ------------------------------------------------------------------------------------------- batching, API
def test_batch_items_are_independent():
    g = torch.Generator().manual_seed(2)
    B, width, D = 3, 24, 8
    S = torch.rand(B, 1, width, width, generator=g, dtype=D64)
    pose = POSE.repeat(B, 1) + torch.tensor([[0.0] * 6, [0.1, 0.02, -0.05, 2.0, -1.0, 0.3],
                                             [0.5, -0.03, 0.1, -3.0, 2.0, -0.4]], dtype=D64)
    K = intrinsics_matrix(torch.tensor([20.0, 26.0, 30.0], dtype=D64), width, dtype=D64)
    for kwargs in ({}, {"sampling": "nearest", "samples_per_voxel": 8}):
        H = visual_hull(S, pose, K, resolution=D, **kwargs)
        assert H.shape == (B, 1, D, D, D)
        for b in range(B):
            torch.testing.assert_close(H[b:b + 1], visual_hull(S[b:b + 1], pose[b:b + 1], K[b:b + 1],
                                                               resolution=D, **kwargs))
        assert not torch.equal(H[0], H[1])


def test_module_matches_function_and_dtype_follows_pose():
    S = _blob(32, 17.0, 15.0, 6.0).float()
    layer = VisualHull(resolution=8, sampling="nearest", samples_per_voxel=8, pose_grad="paper")
    assert "samples_per_voxel=8" in repr(layer)
    H = layer(S, POSE.float(), _K(32).float())
    assert H.dtype == torch.float32
    torch.testing.assert_close(H, visual_hull(S, POSE.float(), _K(32).float(), 8, "nearest", 8, "paper"))


@pytest.mark.parametrize("kwargs, match", [
    ({"silhouette": torch.zeros(1, 32, 32)}, r"silhouette must be \(B, 1, H, W\), got \(1, 32, 32\)"),
    ({"silhouette": torch.zeros(1, 2, 32, 32)}, r"silhouette must be \(B, 1, H, W\), got \(1, 2, 32, 32\)"),
    ({"pose": torch.zeros(1, 5)}, r"pose must be \(1, 6\), got \(1, 5\)"),
    ({"pose": torch.zeros(2, 6)}, r"pose must be \(1, 6\), got \(2, 6\)"),
    ({"K": torch.zeros(3, 3)}, r"K must be \(1, 3, 3\), got \(3, 3\)"),
    ({"sampling": "bicubic"}, r"sampling must be 'bilinear' or 'nearest', got 'bicubic'"),
    ({"pose_grad": "numeric"}, r"pose_grad must be 'autograd' or 'paper', got 'numeric'"),
    ({"samples_per_voxel": 4}, r"samples_per_voxel must be 1, 8 or 27, got 4"),
])
def test_bad_inputs_raise(kwargs, match):
    args = {"silhouette": torch.zeros(1, 1, 32, 32), "pose": POSE.float(), "K": _K(32).float(),
            "resolution": 4} | kwargs
    with pytest.raises(ValueError, match=match):
        visual_hull(**args)


def test_module_validates_options_early():
    with pytest.raises(ValueError, match="samples_per_voxel must be 1, 8 or 27, got 3"):
        VisualHull(samples_per_voxel=3)
