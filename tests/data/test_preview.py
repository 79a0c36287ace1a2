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
