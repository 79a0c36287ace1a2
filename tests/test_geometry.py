"""psvh.geometry: projection, rotations, Euler angles in turns, poses and R2N2 cameras, against hand values."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from psvh.geometry import (camera_direction, camera_to_pixel, crop_intrinsics, euler_to_matrix, intrinsics_matrix,
                           look_at_rotation, matrix_to_euler, pose_to_rt, project_points, r2n2_camera,
                           r2n2_intrinsics, r2n2_pose, resize_intrinsics, rotation_geodesic_deg, rt_to_pose,
                           unit_grid_centers, world_to_camera, wrap_turns)

D64 = torch.float64


def _rot_z(deg: float) -> torch.Tensor:
    a = math.radians(deg)
    return torch.tensor([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]],
                        dtype=D64)


def _random_angles(n: int, seed: int = 0) -> torch.Tensor:
    """Random turns with θ2 within 0.2 turn of 0 (far from gimbal lock at ±1/4)."""
    g = torch.Generator().manual_seed(seed)
    a = torch.rand(n, 3, generator=g, dtype=D64)
    a[:, 1] = (torch.rand(n, generator=g, dtype=D64) - 0.5) * 0.4
    return a


# ---------------------------------------------------------------------------------------------- projection
def test_camera_to_pixel_hand_computed_point():
    K = intrinsics_matrix(100.0, 128, principal_point=(64.0, 64.0), dtype=D64)[None]
    X = torch.tensor([[[0.1, -0.2, 2.0], [0.0, 0.0, 5.0], [-0.4, 0.3, 4.0]]], dtype=D64)
    uv, depth = camera_to_pixel(X, K)
    expected = torch.tensor([[[69.0, 54.0], [64.0, 64.0], [54.0, 71.5]]], dtype=D64)
    torch.testing.assert_close(uv, expected)
    torch.testing.assert_close(depth, torch.tensor([[2.0, 5.0, 4.0]], dtype=D64))


def test_project_points_applies_rotation_then_translation():
    # X = R q + t: rotate (1, 0, 0) by 90° about z → (0, 1, 0), then shift to depth 4
    R = _rot_z(90.0)[None]
    t = torch.tensor([[0.0, 0.0, 4.0]], dtype=D64)
    K = intrinsics_matrix(100.0, 128, dtype=D64)[None]
    X = world_to_camera(torch.tensor([[1.0, 0.0, 0.0]], dtype=D64), R, t)
    torch.testing.assert_close(X, torch.tensor([[[0.0, 1.0, 4.0]]], dtype=D64))
    uv, depth = project_points(torch.tensor([[[1.0, 0.0, 0.0]]], dtype=D64), R, t, K)
    torch.testing.assert_close(uv, torch.tensor([[[64.0, 89.0]]], dtype=D64))
    assert depth.item() == pytest.approx(4.0)


def test_camera_to_pixel_behind_camera_is_finite():
    K = intrinsics_matrix(100.0, 128, dtype=D64)[None]
    uv, depth = camera_to_pixel(torch.tensor([[[0.3, 0.1, -1.0], [0.3, 0.1, 0.0]]], dtype=D64), K)
    assert torch.isfinite(uv).all()
    assert (depth <= 0).all()


def test_intrinsics_defaults():
    K = r2n2_intrinsics(137, dtype=D64)
    assert K[0, 0].item() == pytest.approx(149.84375)
    assert K[1, 1].item() == pytest.approx(149.84375)
    assert (K[0, 2].item(), K[1, 2].item(), K[2, 2].item()) == (68.5, 68.5, 1.0)
    assert K[0, 1].item() == 0.0 and K[1, 0].item() == 0.0
    # FOV 49.13° at W = 137 (SPEC §6)
    assert math.degrees(2 * math.atan(68.5 / K[0, 0].item())) == pytest.approx(49.13, abs=0.01)


def test_unit_grid_centers_order_and_values():
    c = unit_grid_centers(4, dtype=D64)
    assert c.shape == (64, 3)
    torch.testing.assert_close(c[0], torch.tensor([-0.375, -0.375, -0.375], dtype=D64))
    # [x, y, z] C-order, x slowest: voxel [1, 2, 3] is row 1·16 + 2·4 + 3
    torch.testing.assert_close(c[1 * 16 + 2 * 4 + 3], torch.tensor([-0.125, 0.125, 0.375], dtype=D64))


# ---------------------------------------------------------------------------------------------- intrinsics
def test_crop_intrinsics_hand_computed():
    K = r2n2_intrinsics(137, dtype=D64)
    Kc = crop_intrinsics(K, 5.0, 4.0)
    expected = K.clone()
    expected[0, 2], expected[1, 2] = 63.5, 64.5
    torch.testing.assert_close(Kc, expected)
    assert K[0, 2].item() == 68.5  # input not modified


def test_resize_intrinsics_hand_computed():
    K = intrinsics_matrix(150.0, 128, principal_point=(60.0, 70.0), dtype=D64)
    Kr = resize_intrinsics(K, 0.5, 2.0)
    expected = torch.tensor([[75.0, 0.0, 30.0], [0.0, 300.0, 140.0], [0.0, 0.0, 1.0]], dtype=D64)
    torch.testing.assert_close(Kr, expected)
    torch.testing.assert_close(resize_intrinsics(K, 0.5), resize_intrinsics(K, 0.5, 0.5))


def test_crop_and_resize_commute_with_projection():
    g = torch.Generator().manual_seed(1)
    X = torch.rand(1, 20, 3, generator=g, dtype=D64) - 0.5
    X[..., 2] += 3.0
    K = r2n2_intrinsics(137, dtype=D64)[None]
    uv, _ = camera_to_pixel(X, K)
    # centre crop 137 → 127 (3D-R2N2): offset 5 px on both axes
    uv_crop, _ = camera_to_pixel(X, crop_intrinsics(K, 5.0, 5.0))
    torch.testing.assert_close(uv_crop, uv - 5.0)
    # resize 137 → 128 in continuous coordinates: u' = u · 128/137
    s = 128.0 / 137.0
    uv_res, _ = camera_to_pixel(X, resize_intrinsics(K, s))
    torch.testing.assert_close(uv_res, uv * s)
    # anisotropic, then both: crop then resize
    uv_both, _ = camera_to_pixel(X, resize_intrinsics(crop_intrinsics(K, 3.0, 7.0), 0.5, 0.25))
    torch.testing.assert_close(uv_both, (uv - torch.tensor([3.0, 7.0], dtype=D64)) * torch.tensor([0.5, 0.25],
                                                                                                   dtype=D64))


# ---------------------------------------------------------------------------------------------- rotations
def test_euler_single_axis_matrices():
    # θ1 → Ry, θ2 → Rx, θ3 → Rz, a quarter turn each
    Ry = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], dtype=D64)
    Rx = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]], dtype=D64)
    Rz = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=D64)
    torch.testing.assert_close(euler_to_matrix(torch.tensor([0.25, 0.0, 0.0], dtype=D64)), Ry)
    torch.testing.assert_close(euler_to_matrix(torch.tensor([0.0, 0.25, 0.0], dtype=D64)), Rx)
    torch.testing.assert_close(euler_to_matrix(torch.tensor([0.0, 0.0, 0.25], dtype=D64)), Rz)
    # composition order R = Rz(θ3) Rx(θ2) Ry(θ1)
    a = torch.tensor([0.1, 0.05, 0.3], dtype=D64)
    parts = [euler_to_matrix(torch.tensor(v, dtype=D64)) for v in ([0.0, 0.0, 0.3], [0.0, 0.05, 0.0],
                                                                    [0.1, 0.0, 0.0])]
    torch.testing.assert_close(euler_to_matrix(a), parts[0] @ parts[1] @ parts[2])


def test_euler_to_matrix_is_proper_rotation():
    R = euler_to_matrix(_random_angles(50))
    eye = torch.eye(3, dtype=D64).expand(50, 3, 3)
    torch.testing.assert_close(R.transpose(-1, -2) @ R, eye)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(50, dtype=D64))


def test_euler_matrix_round_trip():
    angles = _random_angles(200, seed=3)
    back = matrix_to_euler(euler_to_matrix(angles))
    assert ((back >= 0) & (back < 1)).all()
    torch.testing.assert_close(wrap_turns(back - angles), torch.zeros_like(angles), atol=1e-9, rtol=0)
    # and matrix → euler → matrix
    R = euler_to_matrix(angles)
    torch.testing.assert_close(euler_to_matrix(matrix_to_euler(R)), R)


def test_euler_periodicity():
    angles = _random_angles(20, seed=4)
    shift = torch.tensor([1.0, -1.0, 2.0], dtype=D64)
    torch.testing.assert_close(euler_to_matrix(angles + shift), euler_to_matrix(angles))
    torch.testing.assert_close(euler_to_matrix(angles + 1.0), euler_to_matrix(angles))


def test_wrap_turns():
    d = wrap_turns(torch.tensor([0.98 - 0.02, 0.02 - 0.98, 0.3, -0.3, 0.5, 1.25, -0.75], dtype=D64))
    torch.testing.assert_close(d, torch.tensor([-0.04, 0.04, 0.3, -0.3, -0.5, 0.25, 0.25], dtype=D64))


def test_rotation_geodesic_deg():
    R30 = _rot_z(30.0)
    eye = torch.eye(3, dtype=D64)
    assert rotation_geodesic_deg(eye, R30).item() == pytest.approx(30.0, abs=1e-6)
    assert rotation_geodesic_deg(R30, eye).item() == pytest.approx(30.0, abs=1e-6)
    assert rotation_geodesic_deg(R30, R30).item() == pytest.approx(0.0, abs=1e-4)
    assert rotation_geodesic_deg(eye, _rot_z(180.0)).item() == pytest.approx(180.0, abs=1e-4)
    # independent of the frame: conjugating both by a rotation keeps the angle; a 0.1-turn Euler step = 36°
    A = euler_to_matrix(_random_angles(5, seed=5))
    torch.testing.assert_close(rotation_geodesic_deg(A @ eye, A @ R30), torch.full((5,), 30.0, dtype=D64))
    step = euler_to_matrix(torch.tensor([0.1, 0.0, 0.0], dtype=D64))
    assert rotation_geodesic_deg(eye, step).item() == pytest.approx(36.0, abs=1e-6)


# ---------------------------------------------------------------------------------------------- poses
def test_pose_to_rt_hand_computed():
    K = intrinsics_matrix(100.0, 128, dtype=D64)[None]
    pose = torch.tensor([[0.0, 0.0, 0.0, 10.0, -20.0, 2.0]], dtype=D64)
    R, t = pose_to_rt(pose, K)
    torch.testing.assert_close(R, torch.eye(3, dtype=D64)[None])
    torch.testing.assert_close(t, torch.tensor([[0.2, -0.4, 2.0]], dtype=D64))
    # (t_u, t_v) is the pixel offset of the projected grid centre from the principal point
    uv, _ = project_points(torch.zeros(1, 1, 3, dtype=D64), R, t, K)
    torch.testing.assert_close(uv, torch.tensor([[[74.0, 44.0]]], dtype=D64))


def test_pose_rt_round_trip():
    g = torch.Generator().manual_seed(6)
    n = 30
    pose = torch.cat([_random_angles(n, seed=6), (torch.rand(n, 2, generator=g, dtype=D64) - 0.5) * 20,
                      1.5 + torch.rand(n, 1, generator=g, dtype=D64)], dim=1)
    K = intrinsics_matrix(torch.full((n,), 120.0, dtype=D64), 128, dtype=D64)
    K[:, 1, 1] = 90.0  # fx ≠ fy
    R, t = pose_to_rt(pose, K)
    back = rt_to_pose(R, t, K)
    torch.testing.assert_close(wrap_turns(back[:, :3] - pose[:, :3]), torch.zeros(n, 3, dtype=D64), atol=1e-9,
                               rtol=0)
    torch.testing.assert_close(back[:, 3:], pose[:, 3:])
    R2, t2 = pose_to_rt(back, K)
    torch.testing.assert_close(R2, R)
    torch.testing.assert_close(t2, t)


# ---------------------------------------------------------------------------------------------- R2N2 cameras
def test_look_at_rotation_hand_computed():
    R, direction = look_at_rotation(torch.tensor(0.0, dtype=D64), torch.tensor(0.0, dtype=D64))
    # camera on +x looking at the origin: forward = −x, right = −z, down = −y
    expected = torch.tensor([[0.0, 0.0, -1.0], [0.0, -1.0, 0.0], [-1.0, 0.0, 0.0]], dtype=D64)
    torch.testing.assert_close(R, expected)
    torch.testing.assert_close(direction, torch.tensor([1.0, 0.0, 0.0], dtype=D64))
    _, direction = look_at_rotation(torch.tensor(90.0, dtype=D64), torch.tensor(30.0, dtype=D64))
    torch.testing.assert_close(direction, torch.tensor([0.0, 0.5, math.sqrt(3) / 2], dtype=D64))


def test_look_at_rotation_is_proper_and_looks_at_origin():
    g = torch.Generator().manual_seed(7)
    az = torch.rand(40, generator=g, dtype=D64) * 360
    el = torch.rand(40, generator=g, dtype=D64) * 120 - 60
    R, direction = look_at_rotation(az, el)
    eye = torch.eye(3, dtype=D64).expand(40, 3, 3)
    torch.testing.assert_close(R @ R.transpose(-1, -2), eye)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(40, dtype=D64))
    d = 2.3
    C = direction * d
    # world→camera X = R (p − C): the origin lands on the optical axis at depth d
    origin_cam = (R @ (-C)[..., None])[..., 0]
    torch.testing.assert_close(origin_cam, torch.tensor([0.0, 0.0, d], dtype=D64).expand(40, 3))
    # world +y (up) points up in the image, i.e. negative camera y (down); camera x has no world-y part
    up_cam = R[..., :, 1]
    assert (up_cam[:, 1] < 0).all()
    torch.testing.assert_close(up_cam[:, 0], torch.zeros(40, dtype=D64))


def test_camera_direction_numpy_matches_torch():
    g = torch.Generator().manual_seed(5)
    az = torch.rand(30, generator=g, dtype=D64) * 360
    el = torch.rand(30, generator=g, dtype=D64) * 120 - 60
    d_np = camera_direction(az.numpy(), el.numpy())
    assert isinstance(d_np, np.ndarray) and d_np.shape == (30, 3) and d_np.dtype == np.float64
    np.testing.assert_allclose(d_np, look_at_rotation(az, el)[1].numpy(), atol=1e-15, rtol=0)
    np.testing.assert_allclose(camera_direction(90.0, 30.0), [0.0, 0.5, math.sqrt(3) / 2], atol=1e-15)


def test_r2n2_camera_centre_and_translation():
    az = torch.tensor([0.0, 90.0, 217.0], dtype=D64)
    el = torch.tensor([0.0, 30.0, 26.5], dtype=D64)
    ratio = torch.tensor([1.0, 0.8, 0.7], dtype=D64)
    R, t, C = r2n2_camera(az, el, ratio)
    torch.testing.assert_close(R, look_at_rotation(az, el)[0], rtol=0, atol=0)
    torch.testing.assert_close(C[:2], torch.tensor([[1.75, 0.0, 0.0], [0.0, 0.7, 0.7 * math.sqrt(3)]], dtype=D64))
    torch.testing.assert_close(C.norm(dim=-1), 1.75 * ratio)
    torch.testing.assert_close(-(R.transpose(-1, -2) @ t[..., None])[..., 0], C)      # C = −Rᵀ t
    # the origin lands on the optical axis at depth 1.75·ratio; C maps to the camera origin
    torch.testing.assert_close(t, torch.stack([torch.zeros(3, dtype=D64), torch.zeros(3, dtype=D64), 1.75 * ratio], -1))
    torch.testing.assert_close(world_to_camera(C[:, None], R, t)[:, 0], torch.zeros(3, 3, dtype=D64))


def test_r2n2_pose_angle_mapping_and_translation():
    az = torch.tensor([0.0, 30.0, 197.92, 350.0], dtype=D64)
    el = torch.tensor([25.0, 26.0, 30.0, 27.5], dtype=D64)
    ratio = torch.tensor([0.65, 0.7, 0.95, 0.8], dtype=D64)
    s = torch.tensor([0.87, 0.69, 1.0, 0.5], dtype=D64)
    K = r2n2_intrinsics(137, dtype=D64).expand(4, 3, 3)
    pose = r2n2_pose(az, el, ratio, s, 0.0, K)
    expected_angles = torch.stack([(az + 90) / 360, torch.remainder(-el / 360, 1.0),
                                   torch.full_like(az, 0.5)], dim=1)
    torch.testing.assert_close(wrap_turns(pose[:, :3] - expected_angles), torch.zeros(4, 3, dtype=D64),
                               atol=1e-9, rtol=0)
    torch.testing.assert_close(pose[:, 3:5], torch.zeros(4, 2, dtype=D64), atol=1e-9, rtol=0)
    torch.testing.assert_close(pose[:, 5], 1.75 * ratio / s)


def test_r2n2_pose_maps_unit_grid_like_the_world_camera():
    """Projecting world points with the R2N2 camera = projecting their unit-grid coordinates with the pose."""
    g = torch.Generator().manual_seed(8)
    n = 6
    az = torch.rand(n, generator=g, dtype=D64) * 360
    el = 25 + 5 * torch.rand(n, generator=g, dtype=D64)
    ratio = 0.65 + 0.3 * torch.rand(n, generator=g, dtype=D64)
    s = 0.6 + 0.4 * torch.rand(n, generator=g, dtype=D64)
    c = torch.tensor([0.0, 0.02, -0.03, 0.01, 0.0, 0.05], dtype=D64)  # grid centre offsets
    in_plane = torch.tensor([0.0, 10.0, -20.0, 0.0, 5.0, 0.0], dtype=D64)
    K = crop_intrinsics(r2n2_intrinsics(137, dtype=D64).expand(n, 3, 3), 4.5, 4.5)
    pose = r2n2_pose(az, el, ratio, s, c, K, in_plane_deg=in_plane)
    R_pose, t_pose = pose_to_rt(pose, K)

    # world camera built by hand: C on the viewing sphere, look-at, then an in-plane roll about the optical axis
    azr, elr = torch.deg2rad(az), torch.deg2rad(el)
    C = 1.75 * ratio[:, None] * torch.stack([torch.cos(elr) * torch.cos(azr), torch.sin(elr),
                                             torch.cos(elr) * torch.sin(azr)], dim=1)
    R_look, _ = look_at_rotation(az, el)
    roll = torch.stack([_rot_z(float(a)) for a in in_plane])
    R_world = roll @ R_look
    q = torch.rand(n, 50, 3, generator=g, dtype=D64) - 0.5
    p = s[:, None, None] * q + c[:, None, None]
    uv_world, depth_world = project_points(p, R_world, -(R_world @ C[..., None])[..., 0], K)
    uv_grid, depth_grid = project_points(q, R_pose, t_pose, K)
    torch.testing.assert_close(uv_grid, uv_world)
    torch.testing.assert_close(depth_grid * s[:, None], depth_world)
    # the in-plane roll only moves θ3: θ3 = 0.5 + in_plane/360
    torch.testing.assert_close(wrap_turns(pose[:, 2] - (0.5 + in_plane / 360)), torch.zeros(n, dtype=D64),
                               atol=1e-9, rtol=0)


def test_pose_geometry_ignores_bf16_autocast():
    """Under bf16 autocast (the CPU training precision) rotations must keep float32 precision: a 1° azimuth
    difference measures 1°, not 0° or 7.2° (bf16 matmuls quantise the geodesic angle)."""
    from psvh.geometry import pose_to_rt, rotation_geodesic_deg
    from psvh.hull import visual_hull
    K = intrinsics_matrix(140.0, 128).expand(3, 3, 3)
    pose = torch.tensor([[0.30, 0.93, 0.5, 1.0, -2.0, 2.0]] * 3)
    pose[:, 0] += torch.tensor([0.0, 1.0, 2.5]) / 360.0
    R32, t32 = pose_to_rt(pose, K)
    H32 = visual_hull(torch.rand(3, 1, 128, 128, generator=torch.Generator().manual_seed(0)), pose, K)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        R, t = pose_to_rt(pose, K)
        error = rotation_geodesic_deg(R[:1].expand(3, 3, 3), R)
        H = visual_hull(torch.rand(3, 1, 128, 128, generator=torch.Generator().manual_seed(0)), pose, K)
    assert R.dtype == torch.float32 and H.dtype == torch.float32
    torch.testing.assert_close(R, R32)
    torch.testing.assert_close(t, t32)
    torch.testing.assert_close(H, H32)
    torch.testing.assert_close(error, torch.tensor([0.0, 1.0, 2.5]), atol=0.05, rtol=0)
