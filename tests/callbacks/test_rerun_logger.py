"""RerunLogger: a tiny fit + test on CPU, then the .rrd read back with ``rerun.chunk.RrdReader``."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import lightning
import numpy as np
import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf
from rerun.chunk import RrdReader
from torch.utils.data import DataLoader, Dataset

from psvh.callbacks import RerunLogger
from psvh.callbacks.rerun_entities import voxel_points
from psvh.callbacks.rerun_logger import _check_visuals, _entity_names

CONFIG = Path(__file__).resolve().parents[2] / "conf" / "callbacks" / "rerun.yaml"
GRID = 32
IMAGE = 128


class DictDataset(Dataset):
    """Dict samples: ``x`` (4,), ``index`` (), ``name`` str."""

    def __len__(self) -> int:
        return 6

    def __getitem__(self, i: int) -> dict:
        return {"x": torch.full((4,), float(i)), "index": torch.tensor(i), "name": f"03001627/model/{i:02d}"}


class FakeModule(lightning.LightningModule):
    """A Linear layer and a ``visualize`` returning arrays of the documented shapes."""

    def __init__(self, stages: tuple[str, ...] = ("hull", "refined")) -> None:
        super().__init__()
        self.layer = torch.nn.Linear(4, 1)
        self.stages = stages
        self.seen: list[list[int]] = []  # sample indices passed to visualize, per call

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        return self.layer(batch["x"]).mean()

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        self.layer(batch["x"])

    def test_step(self, batch: dict, batch_idx: int) -> None:
        self.layer(batch["x"])

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.SGD(self.parameters(), lr=0.1)

    def visualize(self, batch: dict) -> dict:
        assert torch.is_inference_mode_enabled()
        index = batch["index"].cpu().numpy()
        self.seen.append(index.tolist())
        n = len(index)
        rng = np.random.default_rng(0)
        centre = (np.arange(GRID) + 0.5) / GRID - 0.5
        q = np.stack(np.meshgrid(centre, centre, centre, indexing="ij"), -1)
        sphere = (np.linalg.norm(q, axis=-1) < 0.3).astype(np.float32)
        K = np.array([[150.0, 0, 64], [0, 150.0, 64], [0, 0, 1]], np.float32)
        out = {
            "image": rng.random((n, IMAGE, IMAGE, 3), dtype=np.float32),
            "silhouette_gt": rng.random((n, IMAGE, IMAGE), dtype=np.float32),
            "silhouette_pred": rng.random((n, IMAGE, IMAGE), dtype=np.float32),
            "K": np.repeat(K[None], n, 0),
            "R": np.repeat(np.eye(3, dtype=np.float32)[None], n, 0),
            "t": np.tile(np.array([0.1, 0.0, 2.5], np.float32), (n, 1)),
            "R_gt": np.repeat(np.eye(3, dtype=np.float32)[None], n, 0),
            "t_gt": np.tile(np.array([0.0, 0.0, 2.5], np.float32), (n, 1)),
            "voxels_gt": np.repeat(sphere[None], n, 0),
            "coarse": rng.random((n, GRID, GRID, GRID), dtype=np.float32),
            "category": np.full((n,), 3, np.int64),
            "name": [f"03001627/model/{i:02d}" for i in index],
        }
        for key in self.stages:
            out[key] = rng.random((n, GRID, GRID, GRID), dtype=np.float32)
        return out


def run(tmp_path: Path, module: FakeModule, callback: RerunLogger) -> lightning.Trainer:
    loader = DataLoader(DictDataset(), batch_size=3)
    trainer = lightning.Trainer(max_epochs=2, limit_train_batches=1, limit_val_batches=1, limit_test_batches=1,
                                accelerator="cpu", logger=False, enable_checkpointing=False,
                                enable_progress_bar=False, enable_model_summary=False,
                                default_root_dir=tmp_path, callbacks=[callback])
    trainer.fit(module, loader, loader)
    trainer.test(module, loader)
    return trainer


def read_epochs(path: Path) -> dict[str, set[int]]:
    """Entity path → the ``epoch`` values logged on it (empty set for static entities)."""
    epochs: dict[str, set[int]] = defaultdict(set)
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        values = batch.column("epoch").to_pylist() if "epoch" in batch.schema.names else []
        epochs[chunk.entity_path].update(values)
    return epochs


def test_fit_and_test_write_every_entity(tmp_path: Path) -> None:
    callback = RerunLogger(num_samples=2)
    module = FakeModule()
    run(tmp_path, module, callback)

    assert callback.path == tmp_path / "recording.rrd"
    assert module.seen == [[0, 1]] * 3  # the same two samples at epochs 0, 1 and at test
    epochs = read_epochs(callback.path)
    root = "/samples/03001627_model_00"
    for leaf in ("camera_gt", "camera_pred", "camera_gt/image", "camera_pred/image", "camera_gt/silhouette_gt",
                 "camera_gt/silhouette_pred", "voxels/gt", "voxels/coarse", "voxels/hull", "voxels/refined",
                 "iou/refined"):
        assert epochs[f"{root}/{leaf}"] == {0, 1}, leaf
    assert f"{root}/info" in epochs and "/samples/03001627_model_01/voxels/refined" in epochs
    assert epochs["/test/samples/03001627_model_00/voxels/refined"] == {2}  # test after 2 epochs
    assert not any("model_02" in entity for entity in epochs)


def test_missing_hull_and_refined(tmp_path: Path) -> None:
    callback = RerunLogger(num_samples=1)
    run(tmp_path, FakeModule(stages=()), callback)
    epochs = read_epochs(callback.path)
    root = "/samples/03001627_model_00"
    assert epochs[f"{root}/voxels/coarse"] == {0, 1}
    assert f"{root}/voxels/hull" not in epochs and f"{root}/voxels/refined" not in epochs


def test_nonzero_rank_writes_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(lightning.Trainer, "is_global_zero", property(lambda self: False))
    callback = RerunLogger()
    module = FakeModule()
    run(tmp_path, module, callback)
    assert callback.path == tmp_path / "recording.rrd"
    assert not callback.path.exists() and module.seen == []


def test_voxel_points_at_centres_above_threshold() -> None:
    probs = np.zeros((4, 4, 4), np.float32)
    probs[0, 1, 3] = 0.9
    probs[2, 2, 2] = 0.2  # below threshold
    points = voxel_points(probs, threshold=0.3)
    positions = points.positions.as_arrow_array().to_pylist()
    np.testing.assert_allclose(positions, [[-0.375, -0.125, 0.375]])
    np.testing.assert_allclose(points.radii.as_arrow_array().to_pylist(), [0.125])


def test_check_visuals_reports_bad_input() -> None:
    with torch.inference_mode():
        good = FakeModule().visualize({"index": torch.arange(2)})
    with pytest.raises(KeyError, match=r"lacks \['coarse'\]"):
        _check_visuals({k: x for k, x in good.items() if k != "coarse"})
    with pytest.raises(ValueError, match=r"\['t'\] has shape \(2, 4\), expected \(2, 3\)"):
        _check_visuals({**good, "t": np.zeros((2, 4))})


def test_entity_names_are_safe_and_unique() -> None:
    assert _entity_names(["a/b c", "a/b c", ""]) == ["a_b_c", "a_b_c_1", "sample2"]


def test_hydra_config_instantiates() -> None:
    callback = instantiate(OmegaConf.load(CONFIG).rerun)
    assert isinstance(callback, RerunLogger) and callback.num_samples == 4 and callback.filename == "recording.rrd"


def test_without_rerun_sdk_the_error_says_what_to_do(monkeypatch):
    """Training with the recording but without rerun-sdk (e.g. on a GPU machine that has only torch): one
    ModuleNotFoundError naming the package and the two ways on, still with ``name == "rerun"`` for callers that
    skip the recording (psvh.predict)."""
    import importlib
    import sys

    monkeypatch.setitem(sys.modules, "rerun", None)  # import rerun → ModuleNotFoundError
    for module in ("psvh.callbacks", "psvh.callbacks.rerun_logger", "psvh.callbacks.rerun_entities"):
        monkeypatch.delitem(sys.modules, module, raising=False)
    with pytest.raises(ModuleNotFoundError, match=r"pip install rerun-sdk.*callbacks=none") as info:
        importlib.import_module("psvh.callbacks")
    assert info.value.name == "rerun"
