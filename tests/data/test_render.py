"""Renderer: R2N2 camera on hand-computed cases and equal to psvh.geometry's, rays inverting the projection,
sphere disc radius, cube silhouette, alpha, determinism, input checks."""

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial import ConvexHull

from psvh import geometry
from psvh.data.render import (_cameras, _pixel_rays, camera_center, focal_length, project_points, render_view,
                              render_views, world_to_camera_rotation)

W = 137


def test_camera_axes_hand_computed():
    # az = 0, el = 0: camera on +x looking at the origin; right = -z, down = -y
    np.testing.assert_allclose(camera_center(0, 0, 1.0), [1.75, 0, 0])
    np.testing.assert_allclose(world_to_camera_rotation(0, 0), [[0, 0, -1], [0, -1, 0], [-1, 0, 0]], atol=1e-12)
    # az = 90: camera on +z, right = +x
    np.testing.assert_allclose(camera_center(90, 0, 1.0), [0, 0, 1.75], atol=1e-12)
    np.testing.assert_allclose(world_to_camera_rotation(90, 0)[0], [1, 0, 0], atol=1e-12)
    # elevation lifts the camera: C_y = d sin(el)
    assert camera_center(10, 30, 0.8)[1] == pytest.approx(1.75 * 0.8 * 0.5)
    assert focal_length(137) == pytest.approx(35 / 32 * 137)


def test_projection_hand_computed():
    d = 1.75 * 0.8
    f = 35 / 32 * W
    uv = project_points(np.array([[0, 0, 0], [0, 0.1, 0], [0, 0, -0.1]]), 0, 0, 0.8)
    np.testing.assert_allclose(uv[0], [W / 2, W / 2])
    np.testing.assert_allclose(uv[1], [W / 2, W / 2 - f * 0.1 / d])   # up in the world = up in the image
    np.testing.assert_allclose(uv[2], [W / 2 + f * 0.1 / d, W / 2])   # -z is to the right at azimuth 0


CUBE = np.array([[x, y, z] for x in (-0.25, 0.25) for y in (-0.25, 0.25) for z in (-0.25, 0.25)])


def _random_views(n: int, seed: int) -> np.ndarray:
    """(n, 3) metadata rows (azimuth, elevation, distance_ratio) over and beyond R2N2's ranges."""
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(0, 360, n), rng.uniform(-60, 60, n), rng.uniform(0.5, 1.2, n)], axis=1)


def test_renderer_camera_is_geometry_camera():
    """The renderer projects with psvh.geometry's camera: look_at_rotation, C = 1.75·ratio·direction,
    t = −R C, r2n2_intrinsics and project_points give the same pixels (float64) for the cube's corners."""
    views = _random_views(200, 0)
    az, el, dr = (torch.as_tensor(views[:, i]) for i in range(3))
    R, direction = geometry.look_at_rotation(az, el)
    C = geometry.R2N2_DISTANCE_SCALE * dr[:, None] * direction
    K = geometry.r2n2_intrinsics(W, dtype=torch.float64).expand(len(views), 3, 3)
    uv_geometry, _ = geometry.project_points(torch.as_tensor(CUBE).expand(len(views), 8, 3), R,
                                             -(R @ C[..., None])[..., 0], K)
    uv_render = np.stack([project_points(CUBE, *v) for v in views])
    np.testing.assert_allclose(uv_render, uv_geometry.numpy(), atol=1e-6, rtol=0)
    for v, Rv, Cv in zip(views, R.numpy(), C.numpy()):
        np.testing.assert_allclose(world_to_camera_rotation(*v[:2]), Rv, atol=1e-12, rtol=0)
        np.testing.assert_allclose(camera_center(*v), Cv, atol=1e-12, rtol=0)
    assert focal_length(W) == K[0, 0, 0].item() == geometry.R2N2_FOCAL_PER_WIDTH * W


def test_pixel_rays_invert_the_projection():
    """A point on the ray cast through pixel (u, v) from the camera centre projects back onto (u, v)."""
    views = _random_views(20, 1)
    R, _, C, K = _cameras(views, W)
    uv = np.random.default_rng(2).uniform(0, W, (len(views), 2))
    rays = _pixel_rays(R, K, uv)
    for v, (view, ray) in enumerate(zip(views, rays)):
        points = C[v] + np.array([[0.3], [1.0], [2.5]]) * ray
        np.testing.assert_allclose(project_points(points, *view), np.broadcast_to(uv[v], (3, 2)), atol=1e-9)


@pytest.mark.parametrize("az,el,dr", [(0, 0, 0.8), (123, 28, 0.66), (300, -40, 1.1)])
def test_cube_silhouette_is_hull_of_projected_corners(az, el, dr):
    """End to end through the ray caster: the alpha mask of a cube covers the convex hull of its corners
    projected with geometry's camera (area to 1 %, bounding box to under a pixel)."""
    img = render_view(trimesh.creation.box(extents=[0.5, 0.5, 0.5]), None, az, el, dr, supersample=4)
    alpha = img[..., 3] / 255.0
    uv = project_points(CUBE, az, el, dr)
    assert alpha.sum() == pytest.approx(ConvexHull(uv).volume, rel=0.01)   # a 2D hull's volume is its area
    rows, cols = np.nonzero(alpha > 0)
    lo, hi = np.array([cols.min(), rows.min()]), np.array([cols.max(), rows.max()]) + 1
    assert (np.abs(lo - uv.min(0)) < 1).all() and (np.abs(hi - uv.max(0)) < 1).all(), (lo, hi, uv.min(0), uv.max(0))


@pytest.mark.parametrize("az,el,dr", [(0, 0, 0.8), (37, 27, 0.7), (251, 29, 0.93)])
def test_sphere_renders_as_disc_of_expected_radius(az, el, dr):
    r = 0.3
    d = 1.75 * dr
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=r)
    img = render_view(sphere, [0.8, 0.8, 0.8], az, el, dr, supersample=4)
    alpha = img[..., 3] / 255.0
    expected = focal_length(W) * r / np.sqrt(d * d - r * r)
    radius = np.sqrt(alpha.sum() / np.pi)
    assert radius == pytest.approx(expected, rel=0.01)
    rr, cc = np.mgrid[0:W, 0:W]
    u, v = (alpha * (cc + 0.5)).sum() / alpha.sum(), (alpha * (rr + 0.5)).sum() / alpha.sum()
    assert u == pytest.approx(W / 2, abs=0.05) and v == pytest.approx(W / 2, abs=0.05)
    dist = np.hypot(cc + 0.5 - W / 2, rr + 0.5 - W / 2)
    assert (alpha[dist < expected - 1.5] == 1).all() and (alpha[dist > expected + 1.5] == 0).all()


def test_alpha_background_and_antialiasing():
    box = trimesh.creation.box(extents=[0.5, 0.3, 0.4])
    img = render_view(box, None, 30, 26, 0.8)
    assert img.shape == (W, W, 4) and img.dtype == np.uint8
    a = img[..., 3]
    assert a[0, 0] == 0 and (img[a == 0][:, :3] == 0).all()
    assert a[W // 2, W // 2] == 255
    partial = (a > 0) & (a < 255)
    assert partial.sum() > 50, "edges should be anti-aliased"
    # Lambertian: the visible faces get different shades
    rgb = img[a == 255][:, :3]
    assert len(np.unique(rgb[:, 0])) >= 2


def test_parts_colours_and_determinism():
    parts = [trimesh.creation.box(extents=[0.3, 0.3, 0.3]),
             trimesh.creation.icosphere(radius=0.2).apply_translation([0, 0.3, 0])]
    colors = np.array([[1.0, 0, 0], [0, 0, 1.0]])
    views = [(10, 25, 0.7), (200, 30, 0.9)]
    a = render_views(parts, colors, views, rng=np.random.default_rng(3))
    b = render_views(parts, colors, views, rng=np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    solid = a[0][a[0][..., 3] == 255]
    assert ((solid[:, 0] > 0) & (solid[:, 2] == 0)).any() and ((solid[:, 2] > 0) & (solid[:, 0] == 0)).any()
    # batching views = rendering them one by one
    one = render_view(parts, colors, *views[1], light={"direction": [0, 1, 0], "ambient": 0.3, "diffuse": 0.7})
    two = render_views(parts, colors, [views[1]], lights=[{"direction": [0, 1, 0], "ambient": 0.3, "diffuse": 0.7}])
    np.testing.assert_array_equal(one, two[0])


def test_bad_colours_rejected():
    box = trimesh.creation.box()
    with pytest.raises(ValueError, match=r"colors must have shape \(2, 3\)"):
        render_view([box, box.copy()], np.zeros((3, 3)), 0, 25, 0.8)
    with pytest.raises(ValueError, match="no mesh"):
        render_view([], None, 0, 25, 0.8)
