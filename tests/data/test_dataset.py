"""The data module over generated and real trees: item layout, crop-shift pose updates, backgrounds, splits."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from psvh.data.datamodule import R2N2DataModule, protocol_split
from psvh.data.dataset import R2N2Views, build_index
from psvh.data.generate import generate_dataset
from psvh.data.r2n2 import scan_tree
from psvh.geometry import pose_to_rt, project_points
from psvh.hull import visual_hull


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    root = tmp_path_factory.mktemp("dm") / "r2n2"
    generate_dataset(root, models_per_category=5, seed=3, workers=1, categories=["chair", "airplane"],
                     progress=False, views=3)
    return root


def test_items_have_the_documented_layout(tree):
    dm = R2N2DataModule(str(tree), ["chair", "airplane"], background_prob=0.0, batch_size=4)
    dm.setup()
    batch = next(iter(dm.train_dataloader()))
    assert batch["image"].shape == (4, 3, 128, 128) and batch["image"].dtype == torch.float32
    assert batch["silhouette"].shape == (4, 1, 128, 128) and batch["voxels"].shape == (4, 1, 32, 32, 32)
    assert batch["pose"].shape == (4, 6) and batch["K"].shape == (4, 3, 3)
    assert set(batch["category"].tolist()) <= {0, 1}
    # the GT hull of each item contains most of its GT voxels: images, poses, K and voxels agree
    hull = visual_hull(batch["silhouette"], batch["pose"], batch["K"])
    recall = (hull[batch["voxels"] > 0] >= 0.5).float().mean()
    assert recall > 0.8
    protocol = dm.protocol()
    assert protocol["views_per_model"] == 3 and protocol["test_objects"] == len(dm.datasets["test"].index)


def test_crop_shift_moves_tu_tv_with_the_image(tree):
    records, _ = scan_tree(tree, ["chair"])
    index, _ = build_index(records[:1], {"03001627": 0})
    still = R2N2Views(index, crop_shift=0)[0]
    shifted_ds = R2N2Views(index, crop_shift=4, seed=0)
    for item in range(3):
        shifted = shifted_ds[item]
        base = R2N2Views(index, crop_shift=0)[item]
        d = shifted["pose"][3:5] - base["pose"][3:5]  # = (-dx, -dy)
        dx, dy = int(round(-d[0].item())), int(round(-d[1].item()))
        assert abs(dx) <= 4 and abs(dy) <= 4 and torch.allclose(d, torch.tensor([-dx, -dy], dtype=d.dtype))
        # the silhouette moved by the same amount: shifted[y, x] == base[y + dy, x + dx] inside the overlap
        s, b = shifted["silhouette"][0], base["silhouette"][0]
        ys, xs = slice(8, 120), slice(8, 120)
        assert torch.equal(s[ys, xs], b[8 + dy:120 + dy, 8 + dx:120 + dx])
        # and the object centre (grid origin) projects to the principal point + (t_u, t_v)
        R, t = pose_to_rt(shifted["pose"][None].double(), shifted["K"][None].double())
        uv, _ = project_points(torch.zeros(1, 1, 3, dtype=torch.float64), R, t, shifted["K"][None].double())
        expected = shifted["K"][:2, 2].double() + shifted["pose"][3:5].double()
        assert torch.allclose(uv[0, 0], expected, atol=1e-4)
    assert torch.equal(still["image"], R2N2Views(index)[0]["image"])


def test_backgrounds_fill_only_the_transparent_pixels(tree):
    records, _ = scan_tree(tree, ["airplane"])
    index, _ = build_index(records[:1], {"02691156": 0})
    from psvh.data.backgrounds import load_backgrounds

    photos = load_backgrounds()
    assert len(photos) >= 5
    ds = R2N2Views(index, background_prob=1.0, backgrounds=photos, seed=1, deterministic=True)
    clean = R2N2Views(index)[0]
    item = ds[0]
    outside = clean["silhouette"][0] == 0
    assert not torch.allclose(item["image"][:, outside], torch.ones(1))  # a photo, not white
    inside = index.rgba[0, 0, 4:132, 4:132, 3] == 255
    assert torch.allclose(item["image"][:, torch.from_numpy(inside)], clean["image"][:, torch.from_numpy(inside)])
    assert torch.equal(ds[0]["image"], item["image"])  # deterministic test backgrounds
    with pytest.raises(ValueError, match="background images"):
        R2N2Views(index, background_prob=0.5)


def test_protocol_split_is_80_20_on_sorted_ids(tree):
    records, _ = scan_tree(tree)
    split = protocol_split(records)
    for synset in ("03001627", "02691156"):
        ids = sorted(r.model for r in records if r.synset == synset)
        assert split["test"][synset] == ids[4:]
        assert split["train"][synset] + split["val"][synset] == ids[:4]


def test_real_tree_reads_with_test_split_all(real_r2n2_root):
    dm = R2N2DataModule(str(real_r2n2_root), ["airplane", "car", "chair"], background_prob=0.0, test_split="all")
    dm.setup()
    test = dm.datasets["test"]
    assert len(test) == 72 and set(test.index.category.tolist()) == {0, 1, 2}
    assert np.isclose(test.pose[:, :, 5].min().item(), 1.75 * 0.65 / test.index.scale.max(), rtol=0.3)


def test_reader_imports_no_cli_module():
    import subprocess
    import sys

    cli = ("psvh.data.doctor", "psvh.data.preview", "psvh.data.generate")
    code = f"import sys, psvh.data.datamodule, psvh.data.view_cache; print(sorted(set({cli}) & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
