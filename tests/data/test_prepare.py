"""psvh.data.prepare on meshes built here with trimesh: voxels against analytic occupancy, open and
multi-component meshes, flipped normals, colours, bad files, resume, determinism and the doctor's hull recall."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from psvh.data.binvox import read_binvox
from psvh.data.datamodule import R2N2DataModule
from psvh.data.doctor import diagnose
from psvh.data.prepare import main, orientation, prepare
from psvh.data.voxelize import voxel_centers

SYNSET = "90000001"
VIEWS = 2
RED = np.array([200, 30, 30])
GREEN = np.array([40, 180, 60])
BOX = np.array([0.6, 0.3, 0.4])                      # extents before normalisation
R_MAJOR, R_MINOR = 0.3, 0.1


def _cup() -> trimesh.Trimesh:
    """A cylinder (axis +y after rotation) without its top cap: open, not watertight, zero-thickness walls."""
    c = trimesh.creation.cylinder(radius=0.3, height=0.5, sections=48)
    top = np.all(np.isclose(c.vertices[c.faces][:, :, 2], 0.25), axis=1)
    cup = trimesh.Trimesh(c.vertices, c.faces[~top])
    cup.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))  # z -> y: opening up
    assert not cup.is_watertight
    return cup


def _textured_box() -> trimesh.Trimesh:
    box = trimesh.creation.box(BOX)
    image = Image.fromarray(np.broadcast_to(GREEN.astype(np.uint8), (8, 8, 3)).copy())
    uv = np.full((len(box.vertices), 2), 0.5)
    box.visual = trimesh.visual.TextureVisuals(uv=uv, image=image)
    return box


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    src = tmp_path_factory.mktemp("meshes")
    trimesh.creation.box(BOX).export(src / "box.obj")
    trimesh.creation.torus(R_MAJOR, R_MINOR).export(src / "torus.ply")
    flipped = trimesh.creation.torus(R_MAJOR, R_MINOR)
    flipped.invert()
    flipped.export(src / "torus_flipped.stl")
    _cup().export(src / "cup.off")
    a, b = trimesh.creation.box(BOX), trimesh.creation.box(BOX)
    b.apply_translation([0.3, 0.1, 0.0])               # overlaps a by half its length
    trimesh.util.concatenate([a, b]).export(src / "two_boxes.obj")
    red = trimesh.creation.box(BOX)
    red.visual.face_colors = np.r_[RED, 255]
    red.export(src / "red.glb")
    _textured_box().export(src / "textured.glb")
    (src / "empty.obj").write_bytes(b"")
    (src / "corrupt.glb").write_bytes(b"glTF\x02\x00\x00\x00 this is not a mesh" * 4)
    root = tmp_path_factory.mktemp("tree")
    lines: list[str] = []
    results = prepare([src], root, "mine", SYNSET, views=VIEWS, seed=3, workers=1, log=lines.append)
    by_name = {Path(r.path).name: r for r in results}
    return src, root, by_name, lines


def _occ(root: Path, result):
    return read_binvox(root / "ShapeNetVox32" / SYNSET / result.model / "model.binvox")


def _centres(vox):
    c = voxel_centers(vox.translate, vox.scale)
    return np.stack(np.meshgrid(c, c, c, indexing="ij"), axis=-1), vox.scale / 32  # (32, 32, 32, 3), h


def _box_overlap_excess(points, centre, half):
    """max_i(|p_i - c_i| - half_i): a voxel cube of side h around p overlaps the box iff this is < h/2."""
    return (np.abs(points - centre) - half).max(axis=-1)


def test_bad_files_are_skipped_with_one_line_each_and_the_others_written(tree):
    _, root, by_name, lines = tree
    assert {n for n, r in by_name.items() if r.status == "skipped"} == {"empty.obj", "corrupt.glb"}
    assert all(r.status == "written" for n, r in by_name.items() if n not in ("empty.obj", "corrupt.glb"))
    assert len(lines) == 2 and any("empty.obj: empty file" in ln for ln in lines)
    assert any("corrupt.glb: cannot read it as a mesh" in ln for ln in lines)
    assert len(list((root / "ShapeNetVox32" / SYNSET).iterdir())) == 7


def test_box_voxels_are_the_surface_inclusive_analytic_occupancy(tree):
    """Axis-aligned box: a voxel overlaps the solid iff max_i(|c_i| - half_i) < h/2, exactly; ties (faces on
    voxel boundaries) are left free by a 1 % band."""
    _, root, by_name, _ = tree
    vox = _occ(root, by_name["box.obj"])
    pts, h = _centres(vox)
    excess = _box_overlap_excess(pts, 0.0, BOX / np.linalg.norm(BOX) / 2)
    assert vox.occupancy[excess < 0.49 * h].all()
    assert not vox.occupancy[excess > 0.51 * h].any()


def _torus_sdf(p, scale):
    """Signed distance to the normalised torus (axis z, centred): < 0 inside."""
    R, r = R_MAJOR * scale, R_MINOR * scale
    return np.sqrt((np.hypot(p[..., 0], p[..., 1]) - R) ** 2 + p[..., 2] ** 2) - r


@pytest.mark.parametrize("name", ["torus.ply", "torus_flipped.stl"])
def test_torus_is_solid_inside_and_empty_beyond_half_a_voxel_diagonal(tree, name):
    """Centre inside by > 0.1 voxel (the 32-gon facets cut up to 0.06 voxel): occupied. Centre farther than the
    half diagonal √3/2·h: the cube cannot touch the solid, so empty. Between: surface-inclusive, either."""
    _, root, by_name, _ = tree
    vox = _occ(root, by_name[name])
    pts, h = _centres(vox)
    d = _torus_sdf(pts, 1.0 / np.linalg.norm([2 * (R_MAJOR + R_MINOR)] * 2 + [2 * R_MINOR]))
    assert vox.occupancy[d < -0.1 * h].all()
    assert not vox.occupancy[d > np.sqrt(3) / 2 * h].any()
    assert vox.occupancy[d < -0.1 * h].sum() > 1000   # the test sees a real solid


def test_flipped_normals_give_the_same_voxels(tree):
    _, root, by_name, _ = tree
    np.testing.assert_array_equal(_occ(root, by_name["torus.ply"]).occupancy,
                                  _occ(root, by_name["torus_flipped.stl"]).occupancy)


def test_open_cup_has_walls_and_bottom_but_no_filled_interior(tree):
    _, root, by_name, _ = tree
    vox = _occ(root, by_name["cup.off"])
    pts, h = _centres(vox)
    s = 1.0 / np.linalg.norm([0.6, 0.5, 0.6])
    radial, y = np.hypot(pts[..., 0], pts[..., 2]), pts[..., 1]
    interior = (radial < 0.3 * s - 1.5 * h) & (np.abs(y) < 0.25 * s - 1.5 * h)
    wall = (np.abs(radial - 0.3 * s) < 0.3 * h) & (np.abs(y) < 0.25 * s - h)
    bottom = (np.abs(y + 0.25 * s) < 0.3 * h) & (radial < 0.3 * s - h)
    assert interior.sum() > 2000 and not vox.occupancy[interior].any()
    assert vox.occupancy[wall].all() and vox.occupancy[bottom].all()


def test_overlapping_components_are_their_union(tree):
    """One mesh of two overlapping closed boxes: a ray-parity test of the whole would empty the overlap."""
    _, root, by_name, _ = tree
    vox = _occ(root, by_name["two_boxes.obj"])
    pts, h = _centres(vox)
    lo, hi = np.array([-0.3, -0.15, -0.2]), np.array([0.6, 0.25, 0.2])   # joint bounds before normalisation
    s, mid = 1.0 / np.linalg.norm(hi - lo), (lo + hi) / 2
    half = BOX / 2 * s
    ex = np.minimum(_box_overlap_excess(pts, (0 - mid) * s, half),
                    _box_overlap_excess(pts, (np.array([0.3, 0.1, 0]) - mid) * s, half))
    assert vox.occupancy[ex < 0.49 * h].all()
    assert not vox.occupancy[ex > 0.51 * h].any()


@pytest.mark.parametrize("name, colour", [("red.glb", RED), ("textured.glb", GREEN)])
def test_rendering_has_the_mesh_colour(tree, name, colour):
    """Shading scales the colour: its chromaticity (rgb / sum) is the mesh's."""
    _, root, by_name, _ = tree
    ren = root / "ShapeNetRendering" / SYNSET / by_name[name].model / "rendering"
    assert (ren / "renderings.txt").read_text().split() == ["00.png", "01.png"]
    assert len((ren / "rendering_metadata.txt").read_text().splitlines()) == VIEWS
    for png in ("00.png", "01.png"):
        rgba = np.asarray(Image.open(ren / png))
        assert rgba.shape == (137, 137, 4)
        rgb = rgba[rgba[..., 3] == 255][:, :3].astype(float)
        assert len(rgb) > 500
        chroma = rgb.sum(0) / rgb.sum()
        np.testing.assert_allclose(chroma, colour / colour.sum(), atol=0.03)


def test_split_json_holds_every_model(tree):
    import json
    _, root, by_name, _ = tree
    split = json.loads((root / "split.json").read_text())
    ids = sorted(r.model for r in by_name.values() if r.status == "written")
    assert sorted(sum((split[s][SYNSET] for s in ("train", "val", "test")), [])) == ids
    assert split["test"][SYNSET] and split["train"][SYNSET]


def _digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.md5(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_resume_writes_nothing_new(tree):
    src, root, _, _ = tree
    before = {p: p.stat().st_mtime_ns for p in root.rglob("*.png")}
    again = prepare([src], root, "mine", SYNSET, views=VIEWS, seed=3, workers=1, log=lambda s: None)
    assert sorted(r.status for r in again) == ["present"] * 7 + ["skipped"] * 2
    assert {p: p.stat().st_mtime_ns for p in root.rglob("*.png")} == before


def test_same_seed_is_byte_identical_whatever_the_workers(tree, tmp_path):
    src, root, _, _ = tree
    files = [src / "box.obj", src / "cup.off", src / "red.glb"]
    prepare(files, tmp_path / "a", "mine", SYNSET, views=VIEWS, seed=3, workers=1, log=lambda s: None)
    prepare(files, tmp_path / "b", "mine", SYNSET, views=VIEWS, seed=3, workers=2, log=lambda s: None)
    a, b = _digest(tmp_path / "a"), _digest(tmp_path / "b")
    assert a == b and len(a) == 3 * (VIEWS + 3) + 1
    whole = _digest(root)
    assert all(whole[k] == v for k, v in a.items() if k != "split.json")   # same files as in the big run
    prepare(files[:1], tmp_path / "c", "mine", SYNSET, views=VIEWS, seed=4, workers=1, log=lambda s: None)
    c = _digest(tmp_path / "c")
    meta = [k for k in c if k.endswith("rendering_metadata.txt")]
    assert c[meta[0]] != a[meta[0]]                                          # another seed, other cameras


def test_doctor_hull_recall_per_voxel_cube_on_a_prepared_box(tree):
    _, root, by_name, _ = tree
    report = diagnose(root, progress=False)
    assert report["problems"] == []
    recall = {m["model"]: m["hull_recall_voxel"] for m in report["models"]}
    for name in ("box.obj", "red.glb", "textured.glb", "two_boxes.obj"):
        assert recall[by_name[name].model] >= 0.98, (name, recall[by_name[name].model])


def test_cli_exit_status_and_summary(tree, tmp_path, capsys):
    src, _, _, _ = tree
    assert main([str(src / "empty.obj"), str(src / "corrupt.glb"), "--out", str(tmp_path / "x"),
                 "--category", "mine", "--views", "1", "--workers", "1"]) == 1
    out = capsys.readouterr().out
    assert "skipped: " in out and "0 written" in out and "2 skipped" in out
    assert main([str(src / "box.obj"), str(src / "box.obj"), "--out", str(tmp_path / "y"), "--category", "mine",
                 "--synset", SYNSET, "--views", "1", "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert "1 written" in out and "1 duplicate" in out and f'data.synsets={{mine: "{SYNSET}"}}' in out


def test_orientation_maps_up_to_y_and_front_to_x():
    R = orientation("+z", "-y")
    np.testing.assert_array_equal(R @ [0, 0, 1], [0, 1, 0])
    np.testing.assert_array_equal(R @ [0, -1, 0], [1, 0, 0])
    assert np.isclose(np.linalg.det(R), 1.0)
    np.testing.assert_array_equal(orientation(), np.eye(3))
    with pytest.raises(ValueError, match="different axes"):
        orientation("+y", "-y")
    with pytest.raises(ValueError, match="axis must be one of"):
        orientation("up")


def test_data_module_takes_a_new_category_from_data_synsets(tree):
    _, root, _, _ = tree
    dm = R2N2DataModule(str(root), ["mine"], synsets={"mine": SYNSET}, cache_dir=None, background_prob=0.0,
                        batch_size=2, num_workers=0)
    assert dm.synsets == [SYNSET] and dm.category_names == ["mine"]
    dm.setup()
    assert len(dm.datasets["train"]) > 0
    with pytest.raises(ValueError, match=r"unknown categories \['mine'\].*data.synsets"):
        R2N2DataModule(str(root), ["mine"])
