"""Version-2 shape grammar: every family watertight, normalised, oriented and labelled; determinism; every
family reachable; no category collapsing to templates (nearest-training-shape IoU); the diversity CLI."""

import numpy as np
import pytest

from psvh.data.diversity import diversity, main, nearest_iou
from psvh.data.grammar import FAMILIES, MATERIALS, choose_family, generate_shape_v2
from psvh.data.shapes import CATEGORIES
from psvh.data.voxelize import voxelize

ALL = [(c, f) for c in sorted(FAMILIES) for f in FAMILIES[c]]
SEEDS = (0, 1, 2)

COLLAPSE_BOUND = {"airplane": 0.63, "car": 0.78, "chair": 0.52, "couch": 0.79}
"""Upper bounds on the mean nearest-training-shape IoU at 30 models per category, seed 0: measured airplane
0.573, car 0.717, chair 0.453, couch 0.734 (``python -m psvh.data.diversity --version 2
--models-per-category 30``), plus about 0.06; a category collapsing to a few templates exceeds them."""


def _shape(cat, fam, seed):
    return generate_shape_v2(cat, np.random.default_rng(seed), family=fam)


def _centroid(shape, prefixes):
    v = [p.vertices for p, n in zip(shape.parts, shape.names) if n.startswith(prefixes)]
    return np.concatenate(v).mean(0) if v else None


def _bounds(shape, prefixes):
    v = np.concatenate([p.vertices for p, n in zip(shape.parts, shape.names) if n.startswith(prefixes)])
    return v.min(0), v.max(0)


@pytest.mark.parametrize("cat,fam", ALL)
def test_family_watertight_normalised_labelled(cat, fam):
    for seed in SEEDS:
        s = _shape(cat, fam, seed)
        assert all(p.is_watertight for p in s.parts), f"{cat}/{fam} seed {seed}: a part is not watertight"
        lo, hi = s.bounds
        np.testing.assert_allclose((lo + hi) / 2, 0, atol=1e-6)
        assert np.linalg.norm(hi - lo) == pytest.approx(1.0, abs=1e-6)
        n = len(s.parts)
        assert len(s.names) == len(s.materials) == len(s.groups) == len(s.colors) == n
        assert set(s.materials) <= set(MATERIALS), set(s.materials) - set(MATERIALS)
        assert s.colors.shape == (n, 3) and np.all((s.colors >= 0) & (s.colors <= 1))


@pytest.mark.parametrize("cat,fam", ALL)
def test_family_orientation(cat, fam):
    """+y up and front +x on a known feature of each category."""
    for seed in SEEDS:
        s = _shape(cat, fam, seed)
        lo, hi = s.bounds
        ext = hi - lo
        if cat == "car":
            assert _bounds(s, "tyre")[0][1] == pytest.approx(lo[1]), "wheels are not the lowest parts"
            assert _centroid(s, ("headlight", "front_wing"))[0] > 0 > _centroid(s, ("taillight", "rear_wing"))[0]
            assert ext.argmax() == 0
        elif cat == "airplane":
            assert _bounds(s, ("nose", "spinner", "blade"))[1][0] == pytest.approx(hi[0]), "nose not at max x"
            assert _centroid(s, "fin")[0] < 0 and _centroid(s, "fin")[1] > _centroid(s, "fuselage")[1]
            assert ext[1] < min(ext[0], ext[2])
        else:  # chair, couch: back behind (-x) the seat, legs or base on the floor
            seat = _centroid(s, ("seat", "cushion"))
            back = _centroid(s, "back")
            if back is not None:
                assert back[0] < seat[0], "back not at -x of the seat"
                assert _bounds(s, "back")[1][1] > seat[1]
            low = _bounds(s, ("leg", "star", "caster", "frame", "base", "seat"))[0][1]
            assert low == pytest.approx(lo[1], abs=1e-9)
            if cat == "couch":
                assert ext.argmax() == 2 or fam in ("sectional", "curved")


@pytest.mark.parametrize("cat,fam", ALL)
def test_family_occupancy_neither_empty_nor_full(cat, fam):
    occ, _, _ = voxelize(_shape(cat, fam, 0).parts)
    assert 0.002 < occ.mean() < 0.7, f"{cat}/{fam}: occupancy {occ.mean():.3f}"


@pytest.mark.parametrize("cat", sorted(FAMILIES))
def test_deterministic_per_seed(cat):
    a, b, c = (generate_shape_v2(cat, np.random.default_rng(k)) for k in (5, 5, 6))
    assert a.names == b.names and a.materials == b.materials and a.groups == b.groups
    for pa, pb in zip(a.parts, b.parts):
        np.testing.assert_array_equal(pa.vertices, pb.vertices)
    assert a.names != c.names or not all(np.array_equal(p.vertices, q.vertices) for p, q in zip(a.parts, c.parts))


@pytest.mark.parametrize("cat", sorted(FAMILIES))
def test_every_registered_family_reachable(cat):
    rng = np.random.default_rng(0)
    drawn = {choose_family(cat, rng) for _ in range(400)}
    assert drawn == set(FAMILIES[cat])


def test_synset_accepted_unknown_rejected():
    a = generate_shape_v2(CATEGORIES["chair"], np.random.default_rng(3))
    b = generate_shape_v2("chair", np.random.default_rng(3))
    np.testing.assert_array_equal(a.parts[0].vertices, b.parts[0].vertices)
    with pytest.raises(ValueError, match="unknown category 'lamp'"):
        generate_shape_v2("lamp", np.random.default_rng(0))
    with pytest.raises(ValueError, match="unknown car family 'tank'"):
        generate_shape_v2("car", np.random.default_rng(0), family="tank")


def test_nearest_iou_hand_checked():
    a = np.zeros((2, 4, 4, 4), bool)
    a[0, :2] = True                       # half the grid
    a[1, 3] = True                        # one slab, disjoint from a[0]
    np.testing.assert_allclose(nearest_iou(a[:1], a), [1.0])        # identical shape present -> 1
    np.testing.assert_allclose(nearest_iou(a[1:], a[:1]), [0.0])    # disjoint only -> 0
    half = a[0].copy()
    half[1] = False                        # a quarter, inside a[0]: IoU 16/32
    np.testing.assert_allclose(nearest_iou(half[None], a), [0.5])
    with pytest.raises(ValueError, match="expected equal grid shapes"):
        nearest_iou(a, np.zeros((1, 3, 3, 3), bool))


def test_nearest_iou_matches_loop():
    rng = np.random.default_rng(0)
    test, train = rng.random((3, 5, 5, 5)) < 0.3, rng.random((4, 5, 5, 5)) < 0.3
    ref = [max((t & r).sum() / (t | r).sum() for r in train) for t in test]
    np.testing.assert_allclose(nearest_iou(test, train), ref)


def test_diversity_cli_tiny(capsys):
    assert main(["--version", "2", "--models-per-category", "3", "--categories", "chair"]) == 0
    out = capsys.readouterr().out
    assert "chair" in out and "mean" in out and "time:" in out


@pytest.mark.slow
def test_no_category_collapses_to_templates():
    """Mean nearest-training-shape IoU at 30 models per category (seed 0) stays below COLLAPSE_BOUND."""
    res = diversity(version=2, models_per_category=30, seed=0)
    for cat, bound in COLLAPSE_BOUND.items():
        assert res[cat] < bound, f"{cat}: nearest-shape IoU {res[cat]:.3f} >= {bound} (collapsing to templates?)"


@pytest.mark.parametrize("fam", sorted(FAMILIES["airplane"]))
def test_airplane_wing_tips_thin_in_voxels(fam):
    occ, _, _ = voxelize(_shape("airplane", fam, 0).parts)
    zs = np.nonzero(occ.any(axis=(0, 1)))[0]
    for z in (zs[1], zs[-2]):
        assert 1 <= occ[:, :, z].sum(axis=1).max() <= 3, f"{fam}: wing tip {occ[:, :, z].sum(axis=1).max()} voxels thick"


def test_chair_legs_thin_in_voxels():
    """Bottom voxel layer of a four-legged chair: four leg footprints of at most 3×3 voxels."""
    from scipy import ndimage
    for seed in SEEDS:
        occ, _, _ = voxelize(_shape("chair", "four_leg", seed).parts)
        y = np.nonzero(occ.any(axis=(0, 2)))[0][0]
        labels, n = ndimage.label(occ[:, y, :])
        assert n == 4 and np.bincount(labels.ravel())[1:].max() <= 9, f"seed {seed}: {n} footprints"
