"""``python -m psvh.predict``: preprocessing and K, marching cubes, the full command, errors, demo inputs."""

from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

from psvh import predict
from psvh.data.binvox import read_binvox
from psvh.predict import ImageError, load_image, main, predict_images, probabilities_to_mesh

REPO = Path(__file__).resolve().parents[1]
DEMO = REPO.parent / "shared" / "data" / "psvh_demo_inputs"
TRAIN_F = 35.0 / 32.0 * 137.0  # 149.84375 px on the 128² input
PER_IMAGE = (".obj", ".binvox", "_voxels.npy", "_silhouette.png", "_pose.json")


# ------------------------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    """An untrained cpu-preset finetune checkpoint whose R-Net's last bias is +4: V⁺ is non-empty."""
    from omegaconf import OmegaConf

    from psvh.compose import compose_config
    from psvh.model import build_model, load_model

    tmp = tmp_path_factory.mktemp("ckpt")
    cfg = compose_config("+stage=finetune", output_root=tmp)
    torch.manual_seed(0)
    model = build_model(cfg.model, cfg.hull)
    with torch.no_grad():
        model.rnet.out.bias.fill_(4.0)
    path = tmp / "final.ckpt"
    state = {f"model.{k}": v for k, v in model.state_dict().items()}  # as a stage's LightningModule holds it
    torch.save({"state_dict": state,
                "psvh": {"stage": "finetune", "config": OmegaConf.to_container(cfg, resolve=True)}}, path)
    assert load_model(path).model.rnet.out.bias.eq(4.0).all()
    return path


@pytest.fixture(scope="module")
def model(checkpoint):
    from psvh.model import load_model

    return load_model(checkpoint).model


def _save(array: np.ndarray, path: Path, mode: str | None = None, **kw) -> Path:
    Image.fromarray(array, mode).save(path, **kw) if mode else Image.fromarray(array).save(path, **kw)
    return path


# ------------------------------------------------------------------------------------------- preprocessing
def test_rgba_composited_on_white(tmp_path):
    rgba = np.zeros((128, 128, 4), np.uint8)
    rgba[..., 0] = 255                      # red everywhere, alpha 0: must become white
    rgba[:64, :, :] = (0, 0, 255, 255)      # opaque blue top half
    rgba[64:, :8, :] = (0, 0, 0, 128)       # half-transparent black: 50 % grey on white
    prep = load_image(_save(rgba, tmp_path / "a.png"))
    img = prep.image.numpy()
    assert img.shape == (3, 128, 128)
    np.testing.assert_allclose(img[:, 100, 100], [1, 1, 1])
    np.testing.assert_allclose(img[:, 10, 10], [0, 0, 1])
    np.testing.assert_allclose(img[:, 100, 2], 127 / 255, atol=1 / 255)


def test_grayscale_and_palette_become_rgb(tmp_path):
    grey = np.tile(np.arange(128, dtype=np.uint8)[None], (128, 1))
    img = load_image(_save(grey, tmp_path / "g.png")).image.numpy()
    assert img.shape == (3, 128, 128)
    np.testing.assert_array_equal(img[0], img[1])
    np.testing.assert_array_equal(img[0], img[2])
    np.testing.assert_allclose(img[0, 5, 77], 77 / 255)
    wide = (grey.astype(np.uint16) * 257)
    img16 = load_image(_save(wide, tmp_path / "g16.png")).image.numpy()
    np.testing.assert_allclose(img16[1, 5, 77], 77 / 255, atol=1 / 255)
    pal = Image.fromarray(np.full((128, 128, 3), (10, 200, 30), np.uint8)).convert("P", palette=Image.ADAPTIVE)
    pal.save(tmp_path / "p.png")
    np.testing.assert_allclose(load_image(tmp_path / "p.png").image[:, 3, 3].numpy(), [10 / 255, 200 / 255, 30 / 255],
                               atol=2 / 255)


def test_default_intrinsics_are_the_training_camera():
    K = predict.training_intrinsics()
    np.testing.assert_allclose(K.numpy(), [[TRAIN_F, 0, 64.5], [0, TRAIN_F, 64.5], [0, 0, 1]])


def test_centre_crop_resize_and_focal(tmp_path):
    """256×200: crop the centred 200² (x0 = 28), resize ×0.64; with --focal 300: f = 192, c = (64, 64)."""
    rgb = np.full((200, 256, 3), 255, np.uint8)
    rgb[:, :28] = 0                          # cropped away on both sides
    rgb[:, 228:] = 0
    path = _save(rgb, tmp_path / "wide.png")
    prep = load_image(path)
    assert prep.image.shape == (3, 128, 128) and prep.crop_box == [28, 0, 228, 200] and prep.size == (256, 200)
    assert prep.image.min() > 0.99
    np.testing.assert_allclose(prep.K.numpy(), predict.training_intrinsics().numpy())  # same field of view
    K = load_image(path, focal=300.0).K.numpy()
    # by hand: cx = 256/2 − 28 = 100, cy = 100; ×128/200 = 0.64
    np.testing.assert_allclose(K, [[192.0, 0, 64.0], [0, 192.0, 64.0], [0, 0, 1]], rtol=1e-6)


def test_bbox_crop_padded_white(tmp_path):
    rgb = np.full((200, 300, 3), 90, np.uint8)        # grey outside the box
    rgb[40:90, 50:150] = (255, 0, 0)                  # box 100 wide × 50 high
    path = _save(rgb, tmp_path / "box.png")
    prep = load_image(path, bbox=(50, 40, 150, 90), focal=500.0)
    assert prep.crop_box == [50, 15, 150, 115] and prep.bbox == [50, 40, 150, 90]
    img = prep.image.numpy()
    np.testing.assert_allclose(img[:, 2, 64], [1, 1, 1])        # padding: white, not the grey around the box
    np.testing.assert_allclose(img[:, 125, 64], [1, 1, 1])
    np.testing.assert_allclose(img[:, 64, 64], [1, 0, 0], atol=1e-6)
    # cx = 150 − 50 = 100, cy = 100 − 15 = 85; ×1.28
    np.testing.assert_allclose(prep.K.numpy(), [[640, 0, 128], [0, 640, 108.8], [0, 0, 1]], rtol=1e-6)
    with pytest.raises(ImageError, match=r"box.png: --bbox 10 10 5 20 is empty"):
        load_image(path, bbox=(10, 10, 5, 20))
    with pytest.raises(ImageError, match="outside the 300×200 image"):
        load_image(path, bbox=(400, 0, 500, 50))


@pytest.mark.parametrize("content", [b"not a png", b""])
def test_unreadable_file_names_it(tmp_path, content):
    bad = tmp_path / "bad.png"
    bad.write_bytes(content)
    with pytest.raises(ImageError, match=r"bad\.png: cannot read image"):
        load_image(bad)
    with pytest.raises(ImageError, match=r"missing\.png: cannot read image \(no such file\)"):
        load_image(tmp_path / "missing.png")


# ------------------------------------------------------------------------------------------------- meshing
def test_marching_cubes_sphere_closed_in_unit_grid():
    radius = 0.3
    axis = (np.arange(32) + 0.5) / 32 - 0.5
    q = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1)
    centre = np.array([0.05, 0.0, -0.1])      # off-centre: checks the [x, y, z] axis mapping
    probs = 1.0 / (1.0 + np.exp(-(radius - np.linalg.norm(q - centre, axis=-1)) * 64.0))
    mesh = probabilities_to_mesh(probs.astype(np.float32), 0.4)
    assert mesh.is_watertight and mesh.volume > 0
    np.testing.assert_allclose(mesh.bounds, [centre - radius, centre + radius], atol=1.5 / 32)
    assert mesh.volume == pytest.approx(4 / 3 * math.pi * radius ** 3, rel=0.1)
    # a grid that touches the boundary still closes (padding)
    assert probabilities_to_mesh(np.ones((32, 32, 32), np.float32), 0.4).is_watertight
    assert probabilities_to_mesh(np.zeros((32, 32, 32), np.float32), 0.4) is None


# ---------------------------------------------------------------------------------------------- command
def _inputs(folder: Path) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    rgba = np.zeros((160, 120, 4), np.uint8)
    rgba[40:120, 30:90] = (200, 50, 50, 255)
    paths = [_save(rng.integers(0, 255, (128, 128, 3), dtype=np.uint8), folder / "noise.png"),
             _save(rgba, folder / "cutout.png"),
             _save(np.full((90, 140), 120, np.uint8), folder / "grey.jpg", quality=90)]
    (folder / "sub").mkdir(exist_ok=True)
    paths.append(_save(np.full((128, 128, 3), 240, np.uint8), folder / "sub" / "noise.png"))  # duplicate stem
    bad = folder / "bad.png"
    bad.write_bytes(b"not a png")
    return paths + [bad]


def test_command_writes_all_files_and_reports_the_bad_one(tmp_path, checkpoint, capsys):
    paths = _inputs(tmp_path / "in")
    out = tmp_path / "out"
    rc = main([str(p) for p in paths] + ["--ckpt", str(checkpoint), "--out", str(out), "--batch-size", "2"])
    captured = capsys.readouterr()
    assert rc == 1
    assert "bad.png" in captured.err and "cannot read image" in captured.err
    assert "wrote 4 of 5" in captured.out
    for name in ("noise", "cutout", "grey", "noise_2"):
        for suffix in PER_IMAGE:
            assert (out / f"{name}{suffix}").is_file(), f"{name}{suffix} missing"
        probs = np.load(out / f"{name}_voxels.npy")
        assert probs.shape == (32, 32, 32) and probs.dtype == np.float32
        assert (probs >= 0.4).any()
        mesh = trimesh.load(out / f"{name}.obj", force="mesh")
        assert len(mesh.faces) > 0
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
    assert json.loads((out / "cutout_pose.json").read_text())["crop_box"] == [0, 20, 120, 140]
    assert (out / "predictions.rrd").is_file()
    assert not list(out.glob(".*.tmp"))


def test_all_good_inputs_exit_zero_and_empty_grid_warns(tmp_path, model):
    path = _save(np.full((128, 128, 3), 255, np.uint8), tmp_path / "white.png")
    with torch.no_grad():
        saved = model.rnet.out.bias.clone()
        model.rnet.out.bias.fill_(-30.0)  # V⁺ ≈ 0 everywhere
    try:
        with pytest.warns(UserWarning, match="empty mesh"):
            result = predict_images([path], model, tmp_path / "out")
    finally:
        with torch.no_grad():
            model.rnet.out.bias.copy_(saved)
    assert result["failed"] == {} and result["written"]["white"]["faces"] == 0
    assert (tmp_path / "out" / "white.obj").read_text().startswith("#")


def test_no_checkpoint_exits_2_with_sentence(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("PSVH_OUTPUT_ROOT", str(tmp_path / "empty"))
    path = _save(np.zeros((8, 8, 3), np.uint8), tmp_path / "x.png")
    assert main([str(path)]) == 2
    err = capsys.readouterr().err
    assert "No trained model yet" in err and "make run" in err and "--ckpt" in err
    assert main([str(path), "--ckpt", str(tmp_path / "nope.ckpt")]) == 2
    assert "nope.ckpt does not exist" in capsys.readouterr().err


def test_default_checkpoint_prefers_newest_finetune(tmp_path, checkpoint):
    stages = tmp_path / "stages"
    for i, name in enumerate(("refine-a", "finetune-old", "finetune-new")):
        (stages / name).mkdir(parents=True)
        shutil.copy(checkpoint, stages / name / "final.ckpt")
        os.utime(stages / name / "final.ckpt", (1e9 + i, 1e9 + i))
    assert predict.default_checkpoint(tmp_path) == stages / "finetune-new" / "final.ckpt"
    shutil.rmtree(stages / "finetune-old")
    shutil.rmtree(stages / "finetune-new")
    assert predict.default_checkpoint(tmp_path) == stages / "refine-a" / "final.ckpt"


def test_demo_inputs_and_rrd_reads_back(tmp_path, model):
    if not DEMO.is_dir():
        pytest.skip(f"{DEMO} is absent: the demo inputs live beside the checkout in ../shared/data")
    from rerun.chunk import RrdReader

    paths = sorted(DEMO.glob("*.png"))
    assert paths
    result = predict_images(paths, model, tmp_path, batch_size=16)
    assert result["failed"] == {} and len(result["written"]) == len(paths)
    for name, info in result["written"].items():
        assert info["faces"] > 0
        assert all((tmp_path / f"{name}{s}").is_file() for s in PER_IMAGE)
    entities = {str(c.entity_path) for c in RrdReader(tmp_path / "predictions.rrd").stream()}
    for name in result["written"]:
        assert {f"/predictions/{name}/mesh", f"/predictions/{name}/voxels", f"/predictions/{name}/camera/image",
                f"/predictions/{name}/camera"} <= entities
