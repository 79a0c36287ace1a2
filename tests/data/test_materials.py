"""Generator version 2's appearance (psvh.data.materials) and the version plumbing: v2 deterministic and
independent of workers, different from v1, alpha identical to v1, specular highlight where the half-vector puts
it, smooth normals without facet edges, palettes, material names, the version in dataset.json, the folder name
and the stage keys, unknown versions refused."""

import json
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.ndimage import binary_erosion

from psvh.data import materials
from psvh.data.generate import build_model, generate_dataset, main
from psvh.data.materials import (FINISHES, JITTER, MATERIALS, Appearance, Finish, appearance_for, draw_color,
                                 materials_from_names, palette)
from psvh.data.render import camera_center, project_points, render_views
from psvh.data.shapes import CATEGORIES, generate_shape
from psvh.data.version import check_version, generator_tag


@pytest.fixture
def v1_shapes_for_v2(monkeypatch):
    """Version 2 on version 1's shapes (as before psvh.data.grammar exists): shape and cameras equal v1's."""
    monkeypatch.setitem(sys.modules, "psvh.data.grammar", None)


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _appearance(parts, material="paint", color=(0.5, 0.5, 0.5), smooth_angle=50.0) -> Appearance:
    P = len(parts)
    return Appearance([material] * P, np.tile(color, (P, 1)), np.tile(np.eye(3), (P, 1, 1)), np.zeros((P, 3)),
                      np.ones(P), smooth_angle)


def _one_light(direction, intensity=0.7, ambient=0.1) -> dict:
    return {"lights": [(np.asarray(direction, float), intensity)], "ambient": ambient, "exposure": 1.0,
            "white_balance": np.ones(3)}


# ------------------------------------------------------------------ the version field
def test_unknown_version_is_refused(tmp_path):
    for bad in (0, 3, "two", None, True):
        with pytest.raises(ValueError, match=r"data.generate.version must be one of \[1, 2\]"):
            check_version(bad)
    with pytest.raises(ValueError, match=r"data.generate.version must be one of \[1, 2\], got 3"):
        generate_dataset(tmp_path, 1, version=3, progress=False)
    assert not (tmp_path / "dataset.json").exists()
    with pytest.raises(SystemExit):
        main(["--root", str(tmp_path), "--models-per-category", "1", "--version", "3"])


def test_generator_tag_names_v2_trees_only():
    assert generator_tag(1) == "" and generator_tag("1") == "" and generator_tag(2) == "-v2"


@pytest.mark.usefixtures("v1_shapes_for_v2")
def test_v2_differs_from_v1_with_the_same_silhouettes():
    synset = CATEGORIES["chair"]
    s1, cams1, im1, vox1 = build_model(synset, 0, seed=0, views=2, version=1)
    s2, cams2, im2, vox2 = build_model(synset, 0, seed=0, views=2, version=2)
    assert cams1 == cams2 and all(np.array_equal(a, b) for a, b in zip(vox1, vox2))
    np.testing.assert_array_equal(im1[..., 3], im2[..., 3])        # appearance never changes the geometry
    assert np.abs(im1[..., :3].astype(int) - im2[..., :3]).mean() > 5


def test_v2_tree_deterministic_across_workers_and_records_version(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    generate_dataset(a, 2, seed=3, workers=1, progress=False, views=1, categories="car", version=2)
    generate_dataset(b, 2, seed=3, workers=2, progress=False, views=1, categories="car", version=2)
    assert _files(a) == _files(b)
    assert json.loads((a / "dataset.json").read_text())["version"] == "2"
    with pytest.raises(ValueError, match="other parameters"):   # a v2 tree is never reused as v1
        generate_dataset(a, 2, seed=3, workers=1, progress=False, views=1, categories="car", version=1)


def test_config_folder_name_and_stage_keys(compose_psvh):
    from psvh.pipeline import stage_key

    base = ("+stage=finetune", "paths.cache_dir=/psvh-cache")
    v1, v1_explicit, v2 = (compose_psvh(*base, *extra) for extra in
                           ((), ("data.generate.version=1",), ("data.generate.version=2",)))
    assert Path(v1.data.root).name == "synthetic-n100-seed0"
    assert Path(v2.data.root).name == "synthetic-v2-n100-seed0"
    for stage in ("coarse", "refine", "finetune"):
        assert stage_key(v1, stage) == stage_key(v1_explicit, stage) != stage_key(v2, stage)
    # a v2 run on an explicit root (same folder as v1) still gets its own keys
    same_root = [f"data.root={v1.data.root}"]
    assert stage_key(compose_psvh(*base, *same_root, "data.generate.version=2"), "coarse") != stage_key(v1, "coarse")


# ------------------------------------------------------------------ shapes and materials
def test_generate_shape_dispatch(monkeypatch):
    rng = lambda: np.random.default_rng(5)    # noqa: E731
    monkeypatch.setitem(sys.modules, "psvh.data.grammar", None)
    fallback = generate_shape("car", rng(), version=2)
    v1 = generate_shape("car", rng())
    assert fallback.names == v1.names and fallback.materials is None and fallback.groups is None
    stub = types.ModuleType("psvh.data.grammar")
    stub.__spec__ = types.SimpleNamespace(name="psvh.data.grammar")
    stub.generate_shape_v2 = lambda synset, r: ("grammar", synset)
    monkeypatch.setitem(sys.modules, "psvh.data.grammar", stub)
    assert generate_shape("car", rng(), version=2) == ("grammar", CATEGORIES["car"])
    with pytest.raises(ValueError, match=r"version must be one of \[1, 2\], got 3"):
        generate_shape("car", rng(), version=3)


@pytest.mark.parametrize("category", ["car", "airplane", "chair", "couch"])
def test_materials_from_v1_part_names(category):
    for seed in range(12):
        shape = generate_shape(category, np.random.default_rng(seed))
        mats, groups = materials_from_names(category, shape.names, np.random.default_rng(seed))
        assert len(mats) == len(groups) == len(shape.parts) and set(mats) <= set(MATERIALS)
        by_name = dict(zip(shape.names, mats))
        for name, m in by_name.items():
            if category == "car" and name.startswith("wheel"):
                assert m == "rubber"
            if category == "car" and name == "cabin":
                assert m == "glass"
            if category in ("chair", "couch") and name.startswith("leg"):
                assert m in ("metal", "chrome", "wood", "plastic")
            if category == "airplane" and name in ("fuselage", "nose"):
                assert m == "paint"
        for g in set(groups):   # a group is one material
            assert len({m for m, gg in zip(mats, groups) if gg == g}) == 1


@pytest.mark.parametrize("category", ["car", "airplane", "chair", "couch", "lamp"])
def test_colors_stay_in_their_palette(category):
    rng = np.random.default_rng(0)
    for material in MATERIALS:
        entries = np.array([rgb for rgb, _ in palette(category, material)])
        for _ in range(40):
            c = draw_color(category, material, rng)
            assert np.abs(entries - c).max(1).min() <= JITTER + 1e-12, (category, material, c)
    for seed in range(6):   # and through appearance_for, group by group
        shape = generate_shape(category if category != "lamp" else "chair", np.random.default_rng(seed))
        look = appearance_for(shape, category, np.random.default_rng(seed))
        _, groups = materials_from_names(category, shape.names, np.random.default_rng(seed))
        for m, g, c in zip(look.materials, groups, look.colors):
            entries = np.array([rgb for rgb, _ in palette(category, "livery" if g == "livery" else m)])
            assert np.abs(entries - c).max(1).min() <= JITTER + 1e-12


def test_car_paint_is_mostly_neutral():
    rng = np.random.default_rng(1)
    paints = np.array([draw_color("car", "paint", rng) for _ in range(400)])
    neutral = np.ptp(paints, axis=1) < 0.1
    assert 0.65 < neutral.mean() < 0.9    # white, black, grey, silver: ~77 % of real cars


def test_appearance_checks_its_shapes():
    with pytest.raises(ValueError, match=r"unknown materials \['velvet'\]"):
        Appearance(["velvet"], np.zeros((1, 3)), np.eye(3)[None], np.zeros((1, 3)), np.ones(1))
    with pytest.raises(ValueError, match=r"Appearance.colors must have shape \(2, 3\), got \(1, 3\)"):
        Appearance(["paint"] * 2, np.zeros((1, 3)), np.tile(np.eye(3), (2, 1, 1)), np.zeros((2, 3)), np.ones(2))
    box = trimesh.creation.box()
    with pytest.raises(ValueError, match="appearance has 2 materials for 1 parts"):
        render_views([box], None, [(0, 20, 0.8)], appearance=_appearance([box, box]))


# ------------------------------------------------------------------ shading
def test_alpha_identical_to_v1_for_the_same_shape_and_cameras():
    shape = generate_shape("chair", np.random.default_rng(2))
    views = [(30.0, 25.0, 0.7), (200.0, 28.0, 0.9), (300.0, 26.0, 0.8)]
    v1 = render_views(shape.parts, shape.colors, views)
    v2 = render_views(shape.parts, None, views, rng=np.random.default_rng(0),
                      appearance=appearance_for(shape, "chair", np.random.default_rng(0)))
    np.testing.assert_array_equal(v1[..., 3], v2[..., 3])
    assert (v2[..., :3][v2[..., 3] == 0] == 0).all()


def test_specular_highlight_where_the_half_vector_puts_it(monkeypatch):
    """Black glossy sphere, one light: the brightest pixel is the projection of the point p whose normal is the
    half-vector of the light l and the direction to the camera, n(p) = (l + v(p)) / |l + v(p)| (solved by
    fixed-point iteration, as v depends on p under perspective)."""
    monkeypatch.setitem(FINISHES, "paint", Finish(1.0, 0.1, 200.0, 0.0, False, None))  # peak < 1: unclipped
    r = 0.3
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=r)
    view = (0.0, 0.0, 0.8)
    light = np.array([0.4, 0.8, -0.45])
    light /= np.linalg.norm(light)
    img = render_views([sphere], None, [view], lights=[_one_light(light, 0.7, 0.05)],
                       appearance=_appearance([sphere], color=(0.05, 0.05, 0.05)))[0]
    C = camera_center(*view)
    p = r * light
    for _ in range(50):
        v = (C - p) / np.linalg.norm(C - p)
        h = (light + v) / np.linalg.norm(light + v)
        p = r * h
    u_exp, v_exp = project_points(p[None], *view)[0]
    lum = img[..., :3].astype(float).sum(-1)
    assert lum.max() < 3 * 255 and lum.max() > 3 * np.median(lum[img[..., 3] == 255])
    row, col = np.unravel_index(np.argmax(lum), lum.shape)
    assert np.hypot(col + 0.5 - u_exp, row + 0.5 - v_exp) < 1.0


def test_smooth_normals_hide_the_facets(monkeypatch):
    """A coarse icosphere, matte: flat shading jumps between neighbouring pixels at every facet edge, smooth
    normals (barycentric interpolation of corner normals) vary by a level or two."""
    monkeypatch.setitem(FINISHES, "paint", Finish(1.0, 0.0, 1.0, 0.0, False, None))
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.35)
    view = (20.0, 25.0, 0.7)
    lights = [_one_light(materials.geometry.camera_direction(60.0, 50.0), 0.8, 0.1)]

    def jumps(smooth_angle):
        img = render_views([sphere], None, [view], lights=lights,
                           appearance=_appearance([sphere], color=(0.8, 0.8, 0.8), smooth_angle=smooth_angle))[0]
        g = img[..., 1].astype(int)
        inside = binary_erosion(img[..., 3] == 255, iterations=2)   # off the limb, where shading is steepest
        inner = binary_erosion(inside)[1:-1, 1:-1]
        lap = np.abs(4 * g[1:-1, 1:-1] - g[:-2, 1:-1] - g[2:, 1:-1] - g[1:-1, :-2] - g[1:-1, 2:])
        return lap[inner].max(), np.abs(np.diff(g, axis=1))[inside[:, 1:] & inside[:, :-1]].max()

    smooth_lap, smooth_step = jumps(50.0)
    flat_lap, flat_step = jumps(0.0)   # (measured: smooth 10 and 9 levels, flat 86 and 44)
    assert smooth_lap <= 15 and smooth_step <= 12
    assert flat_lap >= 4 * smooth_lap and flat_step >= 3 * smooth_step


def test_sharp_edges_stay_sharp():
    box = trimesh.creation.box(extents=(0.4, 0.4, 0.4))
    np.testing.assert_allclose(materials.corner_normals(box, 50.0),
                               np.repeat(box.face_normals[:, None], 3, axis=1), atol=1e-12)


def test_textures_vary_the_albedo_mildly():
    q = np.random.default_rng(0).uniform(-0.5, 0.5, (2000, 3))
    for kind in ("wood", "fabric", "brushed", "leather"):
        t = materials.texture(kind, q)
        assert 0.7 < t.min() and t.max() < 1.2 and t.std() > 0.005, kind
    with pytest.raises(ValueError, match="unknown texture 'plaid'"):
        materials.texture("plaid", q)


# ------------------------------------------------------------------ data.generate.shapes: appearance alone
def test_v2_on_v1_shapes_keeps_v1_geometry_and_gets_its_own_tree(tmp_path, compose_psvh):
    from psvh.data.version import check_shapes
    from psvh.pipeline import stage_key

    _, cams1, im1, vox1 = build_model(CATEGORIES["chair"], 1, seed=0, views=2, version=1)
    _, cams2, im2, vox2 = build_model(CATEGORIES["chair"], 1, seed=0, views=2, version=2, shapes="v1")
    _, _, _, vox_grammar = build_model(CATEGORIES["chair"], 1, seed=0, views=2, version=2)
    assert cams1 == cams2 and all(np.array_equal(a, b) for a, b in zip(vox1, vox2))   # v1's shape and cameras
    assert not np.array_equal(vox1[0], vox_grammar[0])                                  # the grammar's differs
    assert np.array_equal(im1[..., 3], im2[..., 3]) and not np.array_equal(im1[..., :3], im2[..., :3])
    assert generator_tag(2, "v1") == "-v2-v1shapes" and generator_tag(2) == "-v2" and generator_tag(1) == ""
    with pytest.raises(ValueError, match="needs data.generate.version=2"):
        check_shapes("v1", 1)
    with pytest.raises(ValueError, match="data.generate.shapes must be null"):
        generate_dataset(tmp_path, 1, version=2, shapes="v3", progress=False)
    generate_dataset(tmp_path / "t", 1, seed=0, views=1, categories="car", version=2, shapes="v1", progress=False)
    assert json.loads((tmp_path / "t" / "dataset.json").read_text())["shapes"] == "v1"
    base = ("+stage=coarse", "paths.cache_dir=/psvh-cache", "data.generate.version=2")
    own, v1_shapes = compose_psvh(*base), compose_psvh(*base, "data.generate.shapes=v1")
    assert Path(v1_shapes.data.root).name == "synthetic-v2-v1shapes-n100-seed0"
    assert stage_key(own, "coarse") != stage_key(v1_shapes, "coarse")
