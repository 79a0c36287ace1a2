"""``psvh.predict.writers``: each writer on its own, from a hand-made :class:`Prediction`, read back."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

from psvh.data.binvox import read_binvox
from psvh.predict.images import Prepared, training_intrinsics
from psvh.predict.prediction import Prediction
from psvh.predict.prediction import sample_vertex_colors
from psvh.predict.writers import (BinvoxWriter, MeshWriter, ObjWriter, PoseJsonWriter, RerunWriter,
                                  SilhouettePngWriter, VoxelNpyWriter, default_writers)

D = 32


def _prediction(probs: np.ndarray | None = None, silhouette: np.ndarray | None = None) -> Prediction:
    """A 2×2×2 block of p = 0.9 at voxels 10–11 (else 0.1 at one voxel), a 0.25-turn yaw and t = (0, 0, 2)."""
    if probs is None:
        probs = np.zeros((D, D, D), np.float32)
        probs[10:12, 10:12, 10:12] = 0.9
        probs[0, 0, 0] = 0.1
    if silhouette is None:
        silhouette = np.zeros((128, 128), np.float32)
    prep = Prepared(torch.full((3, 128, 128), 0.5), training_intrinsics().float(), [10, 0, 210, 200], (220, 200),
                    [20, 30, 200, 170])
    pose = np.array([0.25, 0.0, 0.0, 64.5, 64.5, 2.0], np.float32)
    R = np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], np.float32)
    return Prediction(Path("in/chair.png"), prep, probs, silhouette, pose, R, np.array([0, 0, 2], np.float32))


def test_obj_writer_block_surface(tmp_path):
    """The 2×2×2 block of 0.9: 4 crossings on each of its 6 sides = 24 vertices, closed, (0.9 − 0.4)/0.9 voxel
    beyond its outer centres (linear interpolation from 0.9 to the 0 around it)."""
    ObjWriter(tmp_path, 0.4).write("chair", _prediction())
    mesh = trimesh.load(tmp_path / "chair.obj", force="mesh")
    assert len(mesh.vertices) == 24 and mesh.is_watertight
    step = (0.9 - 0.4) / 0.9
    low, high = (10 + 0.5 - step) / D - 0.5, (11 + 0.5 + step) / D - 0.5
    np.testing.assert_allclose(mesh.bounds, [[low] * 3, [high] * 3], atol=1e-5)


def test_obj_writer_empty_grid_writes_a_comment_and_warns(tmp_path):
    with pytest.warns(UserWarning, match=r"in/chair.png: no voxel reaches p ≥ 0.95; chair.obj is an empty mesh"):
        ObjWriter(tmp_path, 0.95).write("chair", _prediction())
    assert (tmp_path / "chair.obj").read_text() == "# psvh: empty surface, no voxel with p >= 0.95\n"


def _facing_camera(image: torch.Tensor) -> Prediction:
    """An 8×4×4 block of p = 0.9 around the grid centre seen head-on: R = I, t = (0, 0, 2), training K, ``image``."""
    probs = np.zeros((D, D, D), np.float32)
    probs[12:20, 14:18, 14:18] = 0.9
    pred = _prediction(probs)
    pred.prep.image = image
    pred.R, pred.t = np.eye(3, dtype=np.float32), np.array([0, 0, 2], np.float32)
    return pred


def test_glb_and_ply_load_back_with_the_obj_counts(tmp_path):
    MeshWriter(tmp_path, 0.4, ("obj", "glb", "ply")).write("chair", _prediction())
    obj = trimesh.load(tmp_path / "chair.obj", force="mesh", process=False)
    for fmt in ("glb", "ply"):
        other = trimesh.load(tmp_path / f"chair.{fmt}", force="mesh", process=False)
        assert (len(other.vertices), len(other.faces)) == (len(obj.vertices), len(obj.faces)) == (24, 44), fmt
        np.testing.assert_allclose(other.bounds, obj.bounds, atol=1e-6)
    with pytest.raises(ValueError, match=r"mesh formats \['stl'\]: expected one or more of \['obj', 'glb', 'ply'\]"):
        MeshWriter(tmp_path, 0.4, ("stl",))


def test_vertex_colours_come_from_where_each_vertex_projects(tmp_path):
    """Left half of the input red, right half blue, the block across x = 0 ahead (R = I, t = (0, 0, 2)): a vertex
    at q_x < 0 projects to u = f·q_x/(2 + q_z) + 64.5 < 64, the red half; q_x > 0 to the blue half."""
    image = torch.zeros(3, 128, 128)
    image[0, :, :64], image[2, :, 64:] = 1.0, 1.0
    pred = _facing_camera(image)
    MeshWriter(tmp_path, 0.4, ("obj", "glb", "ply"), vertex_colors=True).write("chair", pred)
    for fmt in ("glb", "ply"):
        mesh = trimesh.load(tmp_path / f"chair.{fmt}", force="mesh", process=False)
        colours, x = np.asarray(mesh.visual.vertex_colors), mesh.vertices[:, 0]
        u = 149.84375 * x / (2.0 + mesh.vertices[:, 2]) + 64.5
        assert (u < 63).any() and (u > 65).any()                     # both halves are hit
        np.testing.assert_array_equal(colours[u < 63], np.tile([255, 0, 0, 255], ((u < 63).sum(), 1)))
        np.testing.assert_array_equal(colours[u > 65], np.tile([0, 0, 255, 255], ((u > 65).sum(), 1)))
    assert "vt " not in (tmp_path / "chair.obj").read_text() and pred.mesh(0.4).visual.kind is None  # OBJ plain


def test_sample_vertex_colors_bilinear_between_pixel_centres():
    """A 1-row ramp: pixel c = c/3; a point projecting to u = 1.0 (between centres 0.5 and 1.5) reads 1/6."""
    image = torch.tensor([0.0, 1 / 3, 2 / 3, 1.0]).reshape(1, 1, 4).expand(3, 1, 4)
    K = np.array([[1.0, 0, 0], [0, 1.0, 0.5], [0, 0, 1]])
    rgba = sample_vertex_colors(np.array([[1.0, 0, 1], [2.5, 0, 1], [-9.0, 0, 1]]), image, np.eye(3), np.zeros(3), K)
    np.testing.assert_array_equal(rgba[:, 0], [43, 170, 0])   # u = 1: 255/6 + ½ → 43; u = 2.5: 170; border: 0
    assert (rgba[:, 3] == 255).all()
    with pytest.raises(ValueError, match=r"image must be \(3, H, W\), got shape \(128, 128\)"):
        sample_vertex_colors(np.zeros((1, 3)), torch.zeros(128, 128), np.eye(3), np.zeros(3), K)


def test_empty_grid_writes_empty_glb_and_ply(tmp_path):
    with pytest.warns(UserWarning, match=r"chair.obj, chair.glb, chair.ply are empty meshes"):
        MeshWriter(tmp_path, 0.95, ("obj", "glb", "ply"), vertex_colors=True).write("chair", _prediction())
    for fmt in ("glb", "ply"):
        assert len(trimesh.load(tmp_path / f"chair.{fmt}", force="mesh").vertices) == 0


def test_binvox_writer_reads_back_in_the_unit_grid(tmp_path):
    pred = _prediction()
    BinvoxWriter(tmp_path, 0.05).write("chair", pred)
    voxels = read_binvox(tmp_path / "chair.binvox")
    np.testing.assert_array_equal(voxels.occupancy, pred.probs >= 0.05)
    assert voxels.occupancy.sum() == 9 and voxels.occupancy[0, 0, 0]        # [x, y, z] kept, 0.1 ≥ 0.05
    assert voxels.scale == 1.0 and voxels.origin == -0.5 and voxels.center_offset == 0.0


def test_voxel_npy_writer_round_trip_float32(tmp_path):
    probs = np.random.default_rng(0).random((D, D, D))                       # float64 in: float32 out
    VoxelNpyWriter(tmp_path).write("chair", _prediction(probs))
    back = np.load(tmp_path / "chair_voxels.npy")
    assert back.dtype == np.float32 and back.shape == (D, D, D)
    np.testing.assert_array_equal(back, probs.astype(np.float32))


def test_silhouette_png_writer_values(tmp_path):
    sil = np.zeros((128, 128), np.float32)
    sil[0, :4] = [0.5, 1.0, 0.2, 1.7]                                        # 1.7 clips to 255
    sil[1, 0] = -0.3                                                          # clips to 0
    SilhouettePngWriter(tmp_path).write("chair", _prediction(silhouette=sil))
    with Image.open(tmp_path / "chair_silhouette.png") as png:
        assert png.mode == "L" and png.size == (128, 128)
        values = np.asarray(png)
    np.testing.assert_array_equal(values[0, :5], [128, 255, 51, 255, 0])
    assert values[1, 0] == 0 and values.sum() == 128 + 255 + 51 + 255


def test_pose_json_writer_fields(tmp_path):
    pred = _prediction()
    PoseJsonWriter(tmp_path, 0.4).write("chair", pred)
    info = json.loads((tmp_path / "chair_pose.json").read_text())
    assert info["source"] == str(Path("in/chair.png"))
    np.testing.assert_allclose(info["euler_deg"], [90.0, 0.0, 0.0])
    assert info["pose"] == pytest.approx([0.25, 0.0, 0.0, 64.5, 64.5, 2.0])
    assert info["R"] == [[0, 0, 1], [0, 1, 0], [-1, 0, 0]] and info["t"] == [0, 0, 2]
    np.testing.assert_allclose(info["K"], training_intrinsics().numpy(), rtol=1e-6)
    assert info["crop_box"] == [10, 0, 210, 200] and info["bbox"] == [20, 30, 200, 170]
    assert info["image_size"] == [220, 200] and info["threshold"] == 0.4
    assert info["occupied_voxels"] == 8 and info["faces"] == len(pred.mesh(0.4).faces) > 0
    assert "Rz(θ3)·Rx(θ2)·Ry(θ1)" in info["euler_convention"]              # UTF-8, not \u escapes
    assert "Rz(θ3)" in (tmp_path / "chair_pose.json").read_text(encoding="utf-8")


def test_rerun_writer_logs_entities_and_renames_on_close(tmp_path):
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    writer = RerunWriter(tmp_path / "predictions.rrd", 0.4)
    writer.write("chair", _prediction())
    writer.write("empty", _prediction(np.zeros((D, D, D), np.float32)))
    assert not (tmp_path / "predictions.rrd").exists()                       # a temp file until close
    writer.close()
    assert not list(tmp_path.glob(".*.tmp"))
    entities = {str(c.entity_path) for c in RrdReader(tmp_path / "predictions.rrd").stream()}
    assert {"/predictions/chair/mesh", "/predictions/chair/voxels", "/predictions/chair/camera",
            "/predictions/chair/camera/image", "/predictions/chair/camera/silhouette"} <= entities
    assert "/predictions/empty/camera" in entities and "/predictions/empty/mesh" not in entities


def test_default_writers_without_rerun_warn_and_keep_six(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "rerun", None)                          # `import rerun` fails
    with pytest.warns(UserWarning, match="rerun-sdk is not installed"):
        writers = default_writers(tmp_path, 0.4)
    assert [type(w).__name__ for w in writers] == ["MeshWriter", "BinvoxWriter", "VoxelNpyWriter",
                                                   "SilhouettePngWriter", "InputPngWriter", "PoseJsonWriter"]
    assert writers[0].formats == ("obj",) and not writers[0].vertex_colors


def test_input_png_writer_is_the_network_input(tmp_path):
    """``NAME_input.png`` holds the prepared 128² input as the nets saw it, 8-bit RGB, rounded."""
    from psvh.predict.writers import InputPngWriter

    prediction = _prediction()
    image = torch.zeros(3, 128, 128)
    image[0, 0, 0], image[1, 5, 7], image[2, 127, 127] = 1.0, 0.5, 0.2
    prediction.prep.image = image
    InputPngWriter(tmp_path).write("chair", prediction)
    with Image.open(tmp_path / "chair_input.png") as png:
        assert png.mode == "RGB" and png.size == (128, 128)
        values = np.asarray(png)
    assert values[0, 0].tolist() == [255, 0, 0] and values[5, 7, 1] == 128 and values[127, 127, 2] == 51
    assert int(values.sum()) == 255 + 128 + 51
