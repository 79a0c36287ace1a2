"""The contact sheet draws one row per object with four panels, and fails clearly on an empty tree."""

from __future__ import annotations

import pytest
from PIL import Image

from psvh.data.generate import generate_dataset
from psvh.data.preview import contact_sheet, main, voxel_view
from psvh.data.r2n2 import R2N2Error


def test_contact_sheet_has_a_row_per_object(tmp_path):
    root = tmp_path / "tree"
    generate_dataset(root, models_per_category=2, seed=0, workers=1, categories=["chair", "car"], progress=False,
                     views=2)
    out = contact_sheet(root, tmp_path / "sheet.png", per_category=2)
    with Image.open(out) as im:
        width, height = im.size
    assert width == 800 and height == pytest.approx(4 * 210, abs=2)  # 4 rows (2 per category) of 2.1 inch
    assert main([str(root), "--out", str(tmp_path / "cli.png"), "--per-category", "1"]) == 0


def test_voxel_view_lands_inside_the_silhouette(tmp_path):
    import numpy as np
    import torch

    from psvh.data.r2n2 import load_model_views
    from psvh.data.r2n2 import scan_tree
    from psvh.geometry import r2n2_intrinsics, r2n2_pose

    root = tmp_path / "tree"
    generate_dataset(root, models_per_category=1, seed=1, workers=1, categories=["car"], progress=False, views=1)
    record = scan_tree(root)[0][0]
    voxels, meta, rgba = load_model_views(record)
    K = r2n2_intrinsics(137, torch.float64)
    m = torch.from_numpy(meta[0])
    pose = r2n2_pose(m[None, 0], m[None, 1], m[None, 3], torch.tensor([voxels.scale], dtype=torch.float64),
                     voxels.center_offset, K[None])[0]
    splat = voxel_view(voxels.occupancy, pose, K, 137) > 0
    mask = rgba[0, ..., 3] > 127
    assert (splat & mask).sum() / mask.sum() > 0.95  # the projected voxels cover the silhouette
    assert (splat & ~mask).sum() / splat.sum() < 0.25  # and spill over its edge by less than a voxel


def test_empty_tree_is_an_error(tmp_path):
    (tmp_path / "ShapeNetRendering").mkdir()
    (tmp_path / "ShapeNetVox32").mkdir()
    with pytest.raises(R2N2Error, match="no readable models"):
        contact_sheet(tmp_path, tmp_path / "x.png")


def _fake_real_tree(root, models):
    """A tiny real tree: only ShapeNetRendering/<synset>/<model>/rendering/00.png (RGBA), as the real row needs."""
    import numpy as np

    for synset, model, colour in models:
        d = root / "ShapeNetRendering" / synset / model / "rendering"
        d.mkdir(parents=True)
        rgba = np.zeros((137, 137, 4), np.uint8)
        rgba[40:100, 30:110] = (*colour, 255)
        Image.fromarray(rgba).save(d / "00.png")
        (d / "renderings.txt").write_text("00.png\n")
    return root


def test_compare_sheet_has_a_row_per_version_and_a_real_row(tmp_path):
    import numpy as np

    from psvh.data.preview import LABEL_HEIGHT, compare_sheet

    real = _fake_real_tree(tmp_path / "real", [("02958343", "real_car_0", (200, 0, 0)),
                                               ("02828884", "real_bench_0", (0, 0, 200))])
    size, categories = 32, ["car", "airplane", "chair", "couch"]
    out = compare_sheet(tmp_path / "sheet.png", versions=(1, 2), real=real, models=1, seed=0,
                        categories=categories, image_size=size)
    with Image.open(out) as im:
        sheet = np.asarray(im.convert("RGB"))
    assert sheet.shape[:2] == (3 * (LABEL_HEIGHT + size), len(categories) * size)  # 3 rows × 4 columns
    rows = [sheet[r * (LABEL_HEIGHT + size) + LABEL_HEIGHT:(r + 1) * (LABEL_HEIGHT + size)] for r in range(3)]
    assert not np.array_equal(rows[0], rows[1]) and not np.array_equal(rows[1], rows[2])
    assert (rows[0] < 250).any() and (rows[1] < 250).any()  # the generated objects are drawn, not blank
    centre = rows[2][size // 2, size // 2::size].astype(int)  # the middle pixel of each real cell
    assert np.abs(centre[0] - (200, 0, 0)).max() <= 3  # real car first (its category is compared)
    assert np.abs(centre[1] - (0, 0, 200)).max() <= 3  # then the bench
    assert (rows[2][:, 2 * size:] == 255).all()  # the rest of the real row is white
    again = compare_sheet(tmp_path / "again.png", versions=(1, 2), real=real, models=1, seed=0,
                          categories=categories, image_size=size)
    assert again.read_bytes() == out.read_bytes()  # deterministic


def test_compare_cli_without_real_skips_the_real_row(tmp_path, capsys):
    from psvh.data.preview import LABEL_HEIGHT

    out = tmp_path / "sheet.png"
    assert main(["--compare", "--versions", "2", "--models", "1", "--categories", "chair,car",
                 "--image-size", "24", "--out", str(out)]) == 0
    assert "no --real tree" in capsys.readouterr().out
    with Image.open(out) as im:
        assert im.size == (2 * 24, LABEL_HEIGHT + 24)  # one row (v2), two columns
    assert main(["--compare", "--versions", "1", "--models", "1", "--categories", "car", "--image-size", "24",
                 "--real", str(tmp_path / "absent"), "--out", str(tmp_path / "x.png")]) == 1  # a bad tree: error
