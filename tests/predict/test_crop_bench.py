"""``python -m psvh.predict.crop_bench``: the plumbing on an untrained model over a tiny generated tree (the real
figure needs a trained model)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from PIL import Image

from psvh.predict.crop_bench import RESULT_NAME, main, spread

KEYS = {"checkpoint", "stage", "hull", "refined", "data_root", "test_split", "objects", "views", "images", "frame",
        "threshold", "iou_centred", "iou_pasted_centred", "iou_auto_crop", "iou_centre_crop", "ratio", "ratio_white",
        "per_category", "crop_methods", "box_iou_mean", "within_4px", "area_fraction_mean", "cpu", "device", "torch",
        "seconds", "search_seconds_per_photo", "per_image", "iou_oracle_box", "ratio_oracle_box", "centre_offset",
        "iou_pasted_centred_auto", "ratio_same_pipeline", "matte"}


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory) -> Path:
    """An untrained finetune checkpoint whose stored config reads a generated tree: car, 3 models (1 test), 2 views."""
    from omegaconf import OmegaConf

    from psvh.compose import compose_config
    from psvh.data.generate import generate_dataset
    from psvh.model import build_model

    tmp = tmp_path_factory.mktemp("crop_bench")
    root = generate_dataset(tmp / "tree", models_per_category=3, seed=0, workers=1, categories=["car"],
                            progress=False, views=2)
    cfg = compose_config("+stage=finetune", f"data.root={root}", "data.generate=null", "data.categories=[car]",
                         "data.views=2", "data.cache_dir=null", "data.background_prob=0", output_root=tmp)
    torch.manual_seed(0)
    model = build_model(cfg.model, cfg.hull)
    path = tmp / "final.ckpt"
    torch.save({"state_dict": {f"model.{k}": v for k, v in model.state_dict().items()},
                "psvh": {"stage": "finetune", "config": OmegaConf.to_container(cfg, resolve=True)}}, path)
    return path


def test_runs_and_writes_the_figures(tiny_checkpoint, tmp_path, capsys):
    out = tmp_path / "bench"
    assert main(["--ckpt", str(tiny_checkpoint), "--objects", "80", "--views", "4", "--out", str(out),
                 "--frame", "200", "150", "--device", "cpu"]) == 0
    result = json.loads((out / RESULT_NAME).read_text())
    assert KEYS <= set(result)
    assert (result["objects"], result["views"], result["images"]) == (1, 2, 2)      # all the tree has
    assert result["frame"] == [200, 150] and result["threshold"] == 0.4 and result["cpu"]
    assert result["centre_offset"] == [0.0, -0.06]
    for key in ("iou_centred", "iou_pasted_centred", "iou_auto_crop", "iou_centre_crop", "iou_oracle_box",
                "iou_pasted_centred_auto"):
        assert 0.0 <= result[key] <= 1.0
    assert set(result["per_category"]) == {"car"} and sum(result["crop_methods"].values()) == 2
    for row in result["per_image"]:
        assert (out / "photos" / f"{row['name']}.jpg").is_file() and row["area_fraction"] <= 0.25
        assert Image.open(out / "centred" / f"{row['name']}.jpg").size == (128, 128)
    printed = capsys.readouterr().out
    assert "pasted, auto crop" in printed and "the reference" in printed and "ratio" in printed
    assert str(out / RESULT_NAME) in printed


def test_the_oracle_way_is_the_automatic_crop_with_the_pasted_box(tiny_checkpoint, tmp_path, monkeypatch):
    """An automatic crop that finds exactly the pasted box must score exactly the oracle way, per photo, with
    either centre offset."""
    import psvh.predict.crop_bench as crop_bench
    import psvh.predict.reconstruct as reconstruct
    from psvh.predict.window_search import Found

    pasted = []
    real_paste = crop_bench.paste_view

    def paste_view(*args, **kwargs):
        photo, box = real_paste(*args, **kwargs)
        pasted.append(box)
        return photo, box

    monkeypatch.setattr(crop_bench, "paste_view", paste_view)
    monkeypatch.setattr(reconstruct, "search_photo",
                        lambda model, photo, device: Found(pasted[int(photo.path.name[:4])], None, 1.0, 1))
    for offset in ((0.0, 0.0), (0.05, -0.1)):
        pasted.clear()
        result = crop_bench.run_crop_bench(tiny_checkpoint, tmp_path / str(offset), objects=2, views=2,
                                           frame=(200, 150), centre_offset=offset)
        assert result["crop_methods"] == {"silhouette": 2} and result["centre_offset"] == list(offset)
        for row in result["per_image"]:
            assert row["object_box"] == row["pasted_box"] and row["iou_auto_crop"] == row["iou_oracle_box"]


def test_spread_picks_distinct_evenly_spaced_indices():
    assert spread(10, 4).tolist() == [0, 3, 6, 9] and spread(3, 80).tolist() == [0, 1, 2]


@pytest.mark.parametrize("flags", [["--objects", "0"], ["--max-area", "1.5"], ["--frame", "8", "300"]])
def test_bad_arguments_exit_2(flags, capsys):
    assert main(flags) == 2
    assert "need --objects, --views, --batch-size ≥ 1" in capsys.readouterr().err


def test_missing_checkpoint_exits_2(tmp_path, capsys):
    assert main(["--ckpt", str(tmp_path / "nope.ckpt")]) == 2
    assert "nope.ckpt does not exist" in capsys.readouterr().err


def test_test_data_fields_choose_the_views(tiny_checkpoint, tmp_path, capsys):
    """``--test-data test_split=all`` takes the views from all 3 models of the tree, not its 1 test model, and
    says so in crop_bench.json; a field without ``=`` is an error."""
    out = tmp_path / "all"
    assert main(["--ckpt", str(tiny_checkpoint), "--objects", "80", "--views", "1", "--out", str(out),
                 "--frame", "200", "150", "--device", "cpu", "--test-data", "test_split=all"]) == 0
    result = json.loads((out / RESULT_NAME).read_text())
    assert (result["objects"], result["images"], result["test_split"], result["categories"]) == (3, 3, "all", ["car"])
    assert main(["--ckpt", str(tiny_checkpoint), "--test-data", "test_split"]) == 2
    assert "--test-data takes KEY=VALUE" in capsys.readouterr().err
