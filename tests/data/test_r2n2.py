"""psvh.data.r2n2: scanning the real tree, and every reading error naming the offending file."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from psvh.data.r2n2 import (R2N2Error, read_metadata, read_rendering_list, read_rgba, read_voxels,
                            rgba_to_image_and_silhouette, scan_tree)

CHAIR = ("03001627", "real_chair_0")


def _copy_model(real_root: Path, root: Path, synset: str, model: str) -> tuple[Path, Path]:
    """Copy one real model (renderings + voxels) into ``root``; returns (rendering dir, binvox path)."""
    for top in ("ShapeNetRendering", "ShapeNetVox32"):
        shutil.copytree(real_root / top / synset / model, root / top / synset / model)
    return root / "ShapeNetRendering" / synset / model / "rendering", \
        root / "ShapeNetVox32" / synset / model / "model.binvox"


@pytest.fixture
def chair_tree(real_r2n2_root, tmp_path):
    """A one-model R2N2 tree in tmp_path: (root, rendering dir, binvox path)."""
    root = tmp_path / "r2n2"
    rendering, binvox = _copy_model(real_r2n2_root, root, *CHAIR)
    return root, rendering, binvox


def _match(path: Path, what: str = "") -> str:
    return re.escape(str(path)) + (".*" + what if what else "")


# ------------------------------------------------------------------------------------------- the real tree
def test_scan_real_tree(real_r2n2_root):
    records, problems = scan_tree(real_r2n2_root)
    assert problems == []
    assert len(records) == 7
    assert {r.category for r in records} == {"airplane", "car", "chair", "bench", "watercraft", "lamp", "rifle"}
    for r in records:
        assert r.image_names == [f"{i:02d}.png" for i in range(24)]
        assert r.voxel_path.is_file() and r.metadata_path.is_file()
        assert r.model == f"real_{r.category}_0"


def test_scan_real_tree_by_category(real_r2n2_root):
    records, problems = scan_tree(real_r2n2_root, synsets=["chair", "02691156"])
    assert sorted(r.category for r in records) == ["airplane", "chair"]
    assert problems == []
    records, problems = scan_tree(real_r2n2_root, synsets=["sofa"])
    assert records == []
    assert [p.path for p in problems] == [str(real_r2n2_root / "ShapeNetRendering" / "04256520")]


def test_read_real_model(real_r2n2_root):
    (record,) = scan_tree(real_r2n2_root, synsets=["chair"])[0]
    meta = read_metadata(record.metadata_path, views=24)
    assert meta.shape == (24, 5)
    assert ((meta[:, 0] >= 0) & (meta[:, 0] < 360)).all()
    assert ((meta[:, 1] >= 25) & (meta[:, 1] <= 30)).all()
    assert (meta[:, 2] == 0).all() and (meta[:, 4] == 25).all()
    assert ((meta[:, 3] >= 0.65) & (meta[:, 3] <= 0.95)).all()
    np.testing.assert_allclose(meta[0], [197.921409122, 26.0315051746, 0, 0.658486712062, 25])
    rgba = read_rgba(record.rendering_dir / "00.png")
    assert rgba.shape == (137, 137, 4) and rgba.dtype == np.uint8
    _, silhouette = rgba_to_image_and_silhouette(rgba)
    assert 0.05 < silhouette.mean() < 0.6
    assert not silhouette[0].any() and not silhouette[:, 0].any()  # transparent border
    assert read_voxels(record).occupancy.sum() == 1755


def test_not_an_r2n2_tree(tmp_path):
    with pytest.raises(R2N2Error, match=_match(tmp_path / "nowhere", "does not exist")):
        scan_tree(tmp_path / "nowhere")
    (tmp_path / "ShapeNetRendering").mkdir()
    with pytest.raises(R2N2Error, match=_match(tmp_path, "not an R2N2 tree")):
        scan_tree(tmp_path)


# -------------------------------------------------------------------------------------- broken files
def test_truncated_png(chair_tree):
    _, rendering, _ = chair_tree
    png = rendering / "00.png"
    png.write_bytes(png.read_bytes()[:300])
    with pytest.raises(R2N2Error, match=_match(png, "truncated")):
        read_rgba(png)


def test_png_without_alpha(chair_tree):
    _, rendering, _ = chair_tree
    png = rendering / "01.png"
    Image.open(png).convert("RGB").save(png)
    with pytest.raises(R2N2Error, match=_match(png, "no alpha channel")):
        read_rgba(png)


def test_wrong_size_png(chair_tree):
    _, rendering, _ = chair_tree
    png = rendering / "02.png"
    Image.open(png).resize((64, 64)).save(png)
    with pytest.raises(R2N2Error, match=_match(png, "64×64, expected 137×137")):
        read_rgba(png)
    assert read_rgba(png, size=None).shape == (64, 64, 4)


def test_missing_binvox(chair_tree):
    root, _, binvox = chair_tree
    binvox.unlink()
    records, problems = scan_tree(root)
    assert records == []
    assert [p.path for p in problems] == [str(binvox)]
    assert "model.binvox" in problems[0].error


def test_missing_listed_rendering(chair_tree):
    root, rendering, _ = chair_tree
    (rendering / "05.png").unlink()
    records, problems = scan_tree(root)
    assert records == []
    assert [p.path for p in problems] == [str(rendering / "05.png")]
    assert scan_tree(root, check_files=False)[0] != []


def test_corrupt_binvox_is_an_r2n2_error(chair_tree):
    root, _, binvox = chair_tree
    binvox.write_bytes(binvox.read_bytes()[:-10])
    (record,) = scan_tree(root)[0]
    with pytest.raises(R2N2Error, match=_match(binvox, "truncated")):
        read_voxels(record)


def test_metadata_non_numeric_line(chair_tree):
    _, rendering, _ = chair_tree
    meta = rendering / "rendering_metadata.txt"
    lines = meta.read_text().splitlines()
    lines[3] = "197.9 twenty-six 0 0.66 25"
    meta.write_text("\n".join(lines) + "\n")
    with pytest.raises(R2N2Error, match=_match(meta, "line 4 is not numeric")):
        read_metadata(meta)


def test_metadata_too_few_lines(chair_tree):
    _, rendering, _ = chair_tree
    meta = rendering / "rendering_metadata.txt"
    meta.write_text("\n".join(meta.read_text().splitlines()[:10]) + "\n")
    assert read_metadata(meta).shape == (10, 5)
    with pytest.raises(R2N2Error, match=_match(meta, "10 metadata lines for 24 renderings")):
        read_metadata(meta, views=24)


@pytest.mark.parametrize("text, what", [
    ("", "empty"),
    ("10 20 0\n", "3 fields, expected 5"),
    ("10 20 0 nan 25\n", "non-finite"),
    ("10 20 0 0 25\n", "distance_ratio must be > 0"),
])
def test_metadata_bad_values(tmp_path, text, what):
    meta = tmp_path / "rendering_metadata.txt"
    meta.write_text(text)
    with pytest.raises(R2N2Error, match=_match(meta, what)):
        read_metadata(meta)


def test_metadata_four_fields_default_fov(tmp_path):
    meta = tmp_path / "rendering_metadata.txt"
    meta.write_text("10 20 0 0.7\n")
    np.testing.assert_array_equal(read_metadata(meta), [[10, 20, 0, 0.7, 25]])


def test_rendering_list_falls_back_to_sorted_pngs(tmp_path):
    for name in ("b.png", "a.png", "notes.txt"):
        (tmp_path / name).write_bytes(b"")
    assert read_rendering_list(tmp_path) == ["a.png", "b.png"]
    (tmp_path / "renderings.txt").write_text("b.png\n\n")
    assert read_rendering_list(tmp_path) == ["b.png"]
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(R2N2Error, match=_match(empty, "no renderings")):
        read_rendering_list(empty)


# ---------------------------------------------------------------------------------------------- pixels
def test_rgba_to_image_and_silhouette():
    rgba = np.array([[[255, 0, 0, 0], [0, 255, 0, 127]],
                     [[0, 0, 255, 128], [10, 20, 30, 255]]], dtype=np.uint8)
    image, silhouette = rgba_to_image_and_silhouette(rgba, background=0.5)
    np.testing.assert_array_equal(silhouette, [[False, False], [True, True]])
    assert image.dtype == np.float32 and image.shape == (2, 2, 3)
    a1, a2 = 127 / 255, 128 / 255
    expected = np.array([[[0.5, 0.5, 0.5], [0.5 * (1 - a1), a1 + 0.5 * (1 - a1), 0.5 * (1 - a1)]],
                         [[0.5 * (1 - a2), 0.5 * (1 - a2), a2 + 0.5 * (1 - a2)], [10 / 255, 20 / 255, 30 / 255]]])
    np.testing.assert_allclose(image, expected, rtol=1e-6, atol=1e-7)
    white, _ = rgba_to_image_and_silhouette(rgba)
    np.testing.assert_allclose(white[0, 0], [1.0, 1.0, 1.0])
