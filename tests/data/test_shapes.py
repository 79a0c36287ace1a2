"""Procedural shapes: determinism, normalisation, watertight parts, thin parts, intra-class variety."""

import numpy as np
import pytest
from scipy import ndimage

from psvh.data.shapes import CATEGORIES, SYNSET_TO_NAME, generate_shape
from psvh.data.voxelize import voxelize


def _shape(cat, seed):
    return generate_shape(CATEGORIES[cat], np.random.default_rng(seed))


def test_categories_are_r2n2_synsets():
    assert CATEGORIES == {"airplane": "02691156", "car": "02958343", "chair": "03001627", "couch": "04256520"}
    assert SYNSET_TO_NAME["04256520"] == "couch"


@pytest.mark.parametrize("cat", sorted(CATEGORIES))
def test_same_seed_same_shape_different_seed_differs(cat):
    a, b, c = _shape(cat, 7), _shape(cat, 7), _shape(cat, 8)
    assert len(a.parts) == len(b.parts) == len(a.colors) == len(a.names)
    for pa, pb in zip(a.parts, b.parts):
        np.testing.assert_array_equal(pa.vertices, pb.vertices)
        np.testing.assert_array_equal(pa.faces, pb.faces)
    np.testing.assert_array_equal(a.colors, b.colors)
    assert len(a.parts) != len(c.parts) or not all(
        pa.vertices.shape == pc.vertices.shape and np.allclose(pa.vertices, pc.vertices)
        for pa, pc in zip(a.parts, c.parts))


@pytest.mark.parametrize("cat", sorted(CATEGORIES))
def test_normalised_watertight_coloured(cat):
    for seed in range(5):
        s = _shape(cat, seed)
        lo, hi = s.bounds
        np.testing.assert_allclose((lo + hi) / 2, 0, atol=1e-9)
        assert np.linalg.norm(hi - lo) == pytest.approx(1.0, abs=1e-9)
        assert all(p.is_watertight for p in s.parts)
        assert s.colors.shape == (len(s.parts), 3) and s.colors.min() >= 0 and s.colors.max() <= 1


def test_synset_and_name_accepted_unknown_rejected():
    a = generate_shape("chair", np.random.default_rng(1))
    b = generate_shape("03001627", np.random.default_rng(1))
    np.testing.assert_array_equal(a.parts[0].vertices, b.parts[0].vertices)
    with pytest.raises(ValueError, match="unknown category 'lamp'"):
        generate_shape("lamp", np.random.default_rng(0))


def test_front_axis_conventions():
    """Cars and airplanes are longest along x; couches along z; every object has +y up (height along y)."""
    for seed in range(4):
        ext = {c: np.ptp(_shape(c, seed).bounds, axis=0) for c in CATEGORIES}
        assert ext["car"].argmax() == 0
        assert ext["couch"].argmax() == 2
        assert ext["chair"].argmax() == 1   # chairs are taller than wide
        assert ext["airplane"][1] < min(ext["airplane"][0], ext["airplane"][2])


def test_chair_legs_are_thin_in_voxels():
    """Bottom voxel layer of a chair = four separate leg footprints of at most 3×3 voxels."""
    for seed in range(6):
        occ, _, _ = voxelize(_shape("chair", seed).parts)
        ys = np.nonzero(occ.any(axis=(0, 2)))[0]
        for y in ys[:2]:
            labels, n = ndimage.label(occ[:, y, :])
            assert n == 4, f"seed {seed}: {n} leg footprints in layer {y}"
            sizes = np.bincount(labels.ravel())[1:]
            assert sizes.max() <= 9, f"seed {seed}: leg footprint of {sizes.max()} voxels"


def test_airplane_wings_are_thin_in_voxels():
    for seed in range(6):
        occ, _, _ = voxelize(_shape("airplane", seed).parts)
        # span runs along z: near the wing tips the wing is at most 2-3 voxels thick in y
        zs = np.nonzero(occ.any(axis=(0, 1)))[0]
        for z in (zs[1], zs[-2]):
            thickness = occ[:, :, z].sum(axis=1).max()
            assert 1 <= thickness <= 3, f"seed {seed}: wing {thickness} voxels thick at z={z}"


@pytest.mark.parametrize("cat", sorted(CATEGORIES))
def test_intra_class_variety(cat):
    shapes = [_shape(cat, seed) for seed in range(16)]
    structures = {tuple(sorted(s.names)) for s in shapes}
    assert len(structures) >= 4, f"{cat}: only {len(structures)} part structures in 16 samples"
    aspect = np.array([np.ptp(s.bounds, axis=0) for s in shapes])
    assert aspect.std(axis=0).max() > 0.02


def test_car_body_types_include_pickup_and_cabin():
    names = [set(_shape("car", seed).names) for seed in range(30)]
    assert all({"body", "cabin"} <= n and sum(x.startswith("wheel") for x in n) == 4 for n in names)
    assert any("tailgate" in n for n in names)
