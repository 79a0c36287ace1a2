"""``python -m psvh.predict``: the full command, its exit codes and messages."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh
from omegaconf import OmegaConf
from PIL import Image

from psvh.data.binvox import read_binvox
from psvh.predict import main
from psvh.predict.cli import photo_hull, resolve_category

PER_IMAGE = (".obj", ".binvox", "_voxels.npy", "_silhouette.png", "_input.png", "_pose.json")


def _inputs(folder: Path, save_image) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    rgba = np.zeros((160, 120, 4), np.uint8)
    rgba[40:120, 30:90] = (200, 50, 50, 255)
    paths = [save_image(rng.integers(0, 255, (128, 128, 3), dtype=np.uint8), folder / "noise.png"),
             save_image(rgba, folder / "cutout.png"),
             save_image(np.full((90, 140), 120, np.uint8), folder / "grey.jpg", quality=90)]
    (folder / "sub").mkdir(exist_ok=True)
    paths.append(save_image(np.full((128, 128, 3), 240, np.uint8), folder / "sub" / "noise.png"))  # duplicate stem
    bad = folder / "bad.png"
    bad.write_bytes(b"not a png")
    return paths + [bad]


def test_command_writes_all_files_and_reports_the_bad_one(tmp_path, checkpoint, capsys, save_image):
    paths = _inputs(tmp_path / "in", save_image)
    out = tmp_path / "out"
    rc = main([str(p) for p in paths] + ["--ckpt", str(checkpoint), "--out", str(out), "--batch-size", "2",
                                         "--mesh-format", "obj,glb,PLY", "--vertex-colors"])
    captured = capsys.readouterr()
    assert rc == 1
    assert "bad.png" in captured.err and "cannot read image" in captured.err
    assert "wrote 4 of 5" in captured.out and "per image: .obj .glb .ply .binvox" in captured.out
    assert "cutout: " in captured.out and "crop alpha [1, 16, 118, 133]" in captured.out
    # --crop auto is the default; without a locator beside the checkpoint, images without alpha: centred square
    assert "automatic crop: no object locator beside" in captured.out
    assert "python -m psvh.predict.locator" in captured.out
    assert "grey: " in captured.out and "crop centre" in captured.out
    for name in ("noise", "cutout", "grey", "noise_2"):
        for suffix in PER_IMAGE:
            assert (out / f"{name}{suffix}").is_file(), f"{name}{suffix} missing"
        probs = np.load(out / f"{name}_voxels.npy")
        assert probs.shape == (32, 32, 32) and probs.dtype == np.float32
        assert (probs >= 0.4).any()
        mesh = trimesh.load(out / f"{name}.obj", force="mesh")
        assert len(mesh.faces) > 0
        for fmt in ("glb", "ply"):
            other = trimesh.load(out / f"{name}.{fmt}", force="mesh", process=False)
            assert len(other.faces) == len(mesh.faces) and other.visual.kind == "vertex"
        # the surface crosses at most half a voxel into the zero padding
        assert np.abs(mesh.bounds).max() <= 0.5 + 0.5 / 32
        voxels = read_binvox(out / f"{name}.binvox")
        np.testing.assert_array_equal(voxels.occupancy, probs >= 0.4)
        assert voxels.scale == 1.0 and voxels.center_offset == 0.0
        info = json.loads((out / f"{name}_pose.json").read_text())
        assert {"euler_deg", "pose", "R", "t", "K", "crop_box"} <= set(info)
        assert len(info["pose"]) == 6 and np.asarray(info["R"]).shape == (3, 3) and len(info["t"]) == 3
        np.testing.assert_allclose(info["euler_deg"], np.asarray(info["pose"][:3]) * 360.0, rtol=1e-6)
        with Image.open(out / f"{name}_silhouette.png") as sil:
            assert sil.mode == "L" and sil.size == (128, 128)
    cutout = json.loads((out / "cutout_pose.json").read_text())
    # alpha box [30, 40, 90, 120]: longer side 80 → a square of ceil(80 / 0.6875) = 117 around its centre,
    # 0.06 · 80 = 4.8 px above it (R2N2_CENTRE_OFFSET)
    assert cutout["crop_method"] == "alpha" and cutout["object_box"] == [30, 40, 90, 120]
    assert cutout["crop_box"] == [1, 16, 118, 133]
    assert (out / "predictions.rrd").is_file()
    assert not list(out.glob(".*.tmp"))


def test_default_crop_uses_the_locator_beside_the_checkpoint(tmp_path, checkpoint, capsys, monkeypatch):
    """With a locator (here an oracle for a black object on white), the default crop is the square around the box
    it finds; --crop alpha ignores it (the centred square for a photo without alpha)."""
    import psvh.predict.locator as locator
    from tests.predict.test_locator import DarkIsObject, photo_with

    box = [250, 30, 330, 110]
    photo_with(box).save(tmp_path / "small.png")
    monkeypatch.setattr(locator, "resolve_locator", lambda given, ckpt: tmp_path / "locator" / "final.ckpt")
    monkeypatch.setattr(locator, "load_locator", lambda path, device="cpu": DarkIsObject())
    assert main([str(tmp_path / "small.png"), "--ckpt", str(checkpoint), "--out", str(tmp_path / "auto")]) == 0
    assert "automatic crop: object locator" in capsys.readouterr().out
    info = json.loads((tmp_path / "auto" / "small_pose.json").read_text())
    assert info["crop_method"] == "locator" and max(abs(a - b) for a, b in zip(info["object_box"], box)) <= 4
    assert info["matte"] == 0.5                                         # the default fade
    assert main([str(tmp_path / "small.png"), "--ckpt", str(checkpoint), "--out", str(tmp_path / "plain"),
                 "--no-matte"]) == 0
    assert json.loads((tmp_path / "plain" / "small_pose.json").read_text())["matte"] == 0.0
    assert main([str(tmp_path / "small.png"), "--ckpt", str(checkpoint), "--out", str(tmp_path / "alpha"),
                 "--crop", "alpha"]) == 0
    assert json.loads((tmp_path / "alpha" / "small_pose.json").read_text())["crop_method"] == "centre"


def test_no_checkpoint_exits_2_with_sentence(tmp_path, monkeypatch, capsys, save_image):
    monkeypatch.setenv("PSVH_OUTPUT_ROOT", str(tmp_path / "empty"))
    path = save_image(np.zeros((8, 8, 3), np.uint8), tmp_path / "x.png")
    assert main([str(path)]) == 2
    err = capsys.readouterr().err
    assert "No trained model yet" in err and "make run" in err and "--ckpt" in err
    assert main([str(path), "--ckpt", str(tmp_path / "nope.ckpt")]) == 2
    assert "nope.ckpt does not exist" in capsys.readouterr().err


@pytest.mark.parametrize("flags", [["--batch-size", "0"], ["--threshold", "1"], ["--focal", "-3"]])
def test_bad_numbers_exit_2(tmp_path, capsys, flags):
    assert main([str(tmp_path / "x.png"), *flags]) == 2
    assert "need --batch-size ≥ 1, 0 < --threshold < 1 and --focal > 0" in capsys.readouterr().err


def test_matte_fade_options(capsys):
    """--matte FADE in [0, 1] (default 0.5), --no-matte is --matte 0; a fade outside [0, 1] or both flags at
    once are usage errors."""
    from psvh.predict.cli import _parser

    parse = _parser().parse_args
    assert parse(["x.png"]).matte == 0.5 and parse(["x.png", "--matte", "1"]).matte == 1.0
    assert parse(["x.png", "--no-matte"]).matte == 0.0
    for bad in (["--matte", "1.5"], ["--matte", "0.3", "--no-matte"]):
        with pytest.raises(SystemExit):
            parse(["x.png", *bad])
    assert "a fade in [0, 1]" in capsys.readouterr().err


def test_unknown_mesh_format_exits_2(tmp_path, capsys):
    assert main([str(tmp_path / "x.png"), "--mesh-format", "obj,stl"]) == 2
    assert "--mesh-format obj,stl: expected a comma-separated list of obj,glb,ply" in capsys.readouterr().err


def test_unreadable_checkpoint_exits_2(tmp_path, capsys):
    (tmp_path / "final.ckpt").write_bytes(b"junk")
    assert main([str(tmp_path / "x.png"), "--ckpt", str(tmp_path / "final.ckpt")]) == 2
    assert "cannot read checkpoint" in capsys.readouterr().err


def test_gt_hull_model_uses_the_predicted_hull_and_says_so(capsys):
    cfg = OmegaConf.create({"ablation": {"name": "gt_hull", "test_hull": "gt"}})
    assert photo_hull(cfg, Path("m.ckpt")) == "predicted"
    assert "m.ckpt was tested with the GT hull (ablation=gt_hull)" in capsys.readouterr().err
    assert photo_hull(OmegaConf.create({"ablation": {"name": "no_hull", "test_hull": "none"}}), Path("m")) == "none"
    assert capsys.readouterr().err == ""


def test_category_resolves_by_name_or_index():
    one, three = SimpleNamespace(pnet=SimpleNamespace(num_categories=1)), SimpleNamespace(pnet=SimpleNamespace(
        num_categories=3))
    names = ["chair", "plane", "car", "sofa"]
    assert resolve_category(one, names, None) is None
    assert resolve_category(three, names, "2") == 2 and resolve_category(three, names, "plane") == 1
    with pytest.raises(SystemExit, match=r"3 per-category pose heads: pass --category"):
        resolve_category(three, names, None)
    with pytest.raises(SystemExit, match=r"--category sofa: expected an index < 3 or one of \['chair', 'plane', 'car'"):
        resolve_category(three, names, "sofa")
    with pytest.raises(SystemExit, match="--category 1: expected an index < 1"):
        resolve_category(one, names, "1")
