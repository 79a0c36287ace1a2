"""``psvh.predict.reconstruct``: output names, one batch through the model, the loop with its writers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from psvh.predict.images import load_image
from psvh.predict.reconstruct import predict_images, predict_step, safe_names
from psvh.predict.writers import Writer

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO.parent / "shared" / "data" / "psvh_demo_inputs"
PER_IMAGE = (".obj", ".binvox", "_voxels.npy", "_silhouette.png", "_input.png", "_pose.json")


class Recorder(Writer):
    """Remembers what it was given; fails on the image named ``fail_on``."""

    def __init__(self, fail_on: str | None = None):
        self.names, self.closed, self.fail_on = [], False, fail_on

    def write(self, name, prediction):
        if name == self.fail_on:
            raise RuntimeError(f"cannot write {name}")
        self.names.append((name, prediction.probs.shape, prediction.silhouette.shape, prediction.pose.shape))

    def close(self):
        self.closed = True


def test_safe_names_sanitise_and_number_repeats():
    paths = [Path("a/my chair.png"), Path("b/My Chair.jpg"), Path("c/my_chair.png"), Path("ü.png"), Path(".png")]
    assert safe_names(paths) == ["my_chair", "My_Chair_2", "my_chair_3", "_", ".png"]


def test_predict_step_shapes_and_camera(tmp_path, model, save_image):
    preps = [load_image(save_image(np.full((100, 120, 3), v, np.uint8), tmp_path / f"{v}.png")) for v in (30, 200)]
    preds = predict_step(model, preps, [tmp_path / "30.png", tmp_path / "200.png"])
    assert len(preds) == 2 and preds[1].source == tmp_path / "200.png" and preds[1].prep is preps[1]
    for p in preds:
        assert p.probs.shape == (32, 32, 32) and p.probs.dtype == np.float32
        assert p.silhouette.shape == (128, 128) and p.pose.shape == (6,)
        assert p.R.shape == (3, 3) and p.t.shape == (3,)
        np.testing.assert_allclose(p.R @ p.R.T, np.eye(3), atol=1e-5)       # a rotation
        assert 0.0 <= p.probs.min() and p.probs.max() <= 1.0
    coarse = predict_step(model, preps[:1], [tmp_path / "30.png"], refine=False)[0]
    assert not np.array_equal(coarse.probs, preds[0].probs)                 # V, not V⁺


def test_writers_get_every_image_and_are_closed_on_error(tmp_path, model, save_image):
    paths = [save_image(np.full((64, 64, 3), 128, np.uint8), tmp_path / f"{n}.png") for n in ("a", "b", "c")]
    (tmp_path / "bad.png").write_bytes(b"")
    recorder = Recorder()
    result = predict_images([paths[0], tmp_path / "bad.png", *paths[1:]], model, tmp_path / "out",
                            writers=[recorder], batch_size=2)
    assert [n[0] for n in recorder.names] == ["a", "b", "c"] and recorder.closed
    assert recorder.names[0][1:] == ((32, 32, 32), (128, 128), (6,))
    assert list(result["failed"]) == [str(tmp_path / "bad.png")] and result["rrd"] is None
    failing = Recorder(fail_on="b")
    with pytest.raises(RuntimeError, match="cannot write b"):
        predict_images(paths, model, tmp_path / "out", writers=[failing])
    assert failing.closed


def test_photo_hulls_only_and_positive_batch(tmp_path, model):
    with pytest.raises(ValueError, match="photos have no GT silhouette or pose"):
        predict_images([], model, tmp_path, hull="gt")
    with pytest.raises(ValueError, match="batch_size must be ≥ 1, got 0"):
        predict_images([], model, tmp_path, batch_size=0)


def test_all_good_inputs_exit_zero_and_empty_grid_warns(tmp_path, model, save_image):
    path = save_image(np.full((128, 128, 3), 255, np.uint8), tmp_path / "white.png")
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
