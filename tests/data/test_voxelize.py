"""Voxeliser: analytic cube and sphere, thin rods, overlapping parts, header convention, any mesh."""

import time

import numpy as np
import pytest
import trimesh

from psvh.data.shapes import generate_shape
from psvh.data.voxelize import normalize_parts, voxel_centers, voxelize

D = 32


def _overlap_1d(m, h, lo, hi):
    """Per voxel: does [m + h i, m + h (i+1)] overlap (lo, hi) with positive length?"""
    i = np.arange(D)
    return (m + h * (i + 1) > lo) & (m + h * i < hi)


def test_box_matches_analytic_occupancy_and_header():
    ext = np.array([0.6, 0.31, 0.43])
    occ, translate, scale = voxelize(trimesh.creation.box(extents=ext))
    np.testing.assert_allclose(translate, -ext / 2)
    assert scale == pytest.approx(0.6)
    m, h = -0.3, 0.6 / D
    expected = np.einsum("i,j,k->ijk", *[_overlap_1d(m, h, -e / 2, e / 2) for e in ext]).astype(bool)
    np.testing.assert_array_equal(occ, expected)


def test_sphere_between_inscribed_and_circumscribed_analytic():
    r = 0.5
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=r)
    occ, translate, scale = voxelize(sphere)
    c = voxel_centers(translate, scale)
    h = scale / D
    X, Y, Z = np.meshgrid(c, c, c, indexing="ij")
    P = np.stack([X, Y, Z], -1)
    nearest = np.linalg.norm(np.clip(0, P - h / 2, P + h / 2), axis=-1)   # voxel point closest to the centre
    farthest = np.linalg.norm(np.abs(P) + h / 2, axis=-1)
    r_in = np.abs(np.einsum("ij,ij->i", sphere.face_normals, sphere.triangles_center)).min()
    must = farthest <= r_in            # voxel entirely inside the polytope
    may = nearest < r                  # voxel touches the circumscribed sphere
    assert occ[must].all()
    assert not occ[~may].any()
    assert must.sum() < occ.sum() <= may.sum()


def test_thin_rod_survives():
    rod = trimesh.creation.cylinder(radius=0.002, segment=[[-0.45, 0, 0], [0.45, 0, 0]], sections=8)
    occ, _, _ = voxelize(rod)
    assert occ.any(axis=(1, 2)).all(), "a rod much thinner than a voxel must occupy every voxel along it"
    assert occ.sum() <= 4 * D
    diag = trimesh.creation.cylinder(radius=0.003, segment=[[-0.3, -0.3, -0.3], [0.3, 0.3, 0.3]], sections=8)
    occ, _, _ = voxelize(diag)
    assert all(occ[i, i, i] for i in range(D))


def test_overlapping_parts_are_ored():
    a = trimesh.creation.box(extents=[0.6, 0.2, 0.2])
    b = trimesh.creation.box(extents=[0.2, 0.6, 0.2])
    occ, _, _ = voxelize([a, b])
    # the overlap (centre) is occupied: a parity test on the concatenated mesh would empty it
    assert occ[15:17, 15:17, 15:17].all()
    assert occ.sum() == (voxelize([a, b, a.copy()])[0]).sum()


def test_nonconvex_and_open_meshes():
    ring = trimesh.creation.annulus(r_min=0.2, r_max=0.4, height=0.2)   # watertight, not convex
    assert ring.is_watertight and not ring.is_convex
    occ, translate, scale = voxelize(ring)
    c = voxel_centers(translate, scale)
    i0 = np.argmin(np.abs(c))
    assert not occ[i0, i0, :].any(), "the hole of the ring must stay empty"
    assert occ[np.argmin(np.abs(c - 0.3)), i0, :].any()
    # a closed box with one tiny triangle missing: the shell is filled
    box = trimesh.creation.box(extents=[0.5, 0.4, 0.3]).subdivide().subdivide().subdivide()
    open_box = trimesh.Trimesh(box.vertices, box.faces[1:], process=False)
    assert not open_box.is_watertight
    np.testing.assert_array_equal(voxelize(open_box)[0], voxelize(box)[0])


def test_off_centre_mesh_rejected_and_normalize_parts():
    box = trimesh.creation.box(extents=[0.3, 0.2, 0.1]).apply_translation([1, 0, 0])
    with pytest.raises(ValueError, match="centre must be at the origin"):
        voxelize(box)
    (norm,) = normalize_parts([box])
    np.testing.assert_allclose(norm.bounds.mean(0), 0, atol=1e-12)
    assert np.linalg.norm(np.ptp(norm.bounds, axis=0)) == pytest.approx(1.0)
    assert box.bounds[0, 0] > 0.5, "normalize_parts must not modify its input"


def test_generated_model_is_fast():
    parts = generate_shape("couch", np.random.default_rng(0)).parts
    voxelize(parts)
    t = time.perf_counter()
    occ, _, _ = voxelize(parts)
    assert time.perf_counter() - t < 1.0
    assert occ.any()
