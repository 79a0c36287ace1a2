"""Log a fixed set of validation/test samples to a Rerun ``.rrd`` file, once per epoch.

The file holds, per sample, on the timelines ``epoch`` and ``global_step``::

    samples/<name>                      unit-grid frame (+y up, see psvh.geometry), grid bounds, info text
    samples/<name>/camera_gt            GT pose (Transform3D camera → grid) + Pinhole (K, W×H, OpenCV RDF)
        .../image                       input image, RGB
        .../silhouette_gt               GT silhouette, green overlay, alpha = 0.6·probability
        .../silhouette_pred             S-Net silhouette, magenta overlay, alpha = 0.6·probability
    samples/<name>/camera_pred          predicted pose + Pinhole; .../image the same input image
    samples/<name>/voxels/<grid>        Points3D at voxel centres with p ≥ voxel_threshold,
                                        grid ∈ {gt, coarse (V), hull (H), refined (V⁺)}, coloured by p
    samples/<name>/iou/<grid>           per-sample IoU against GT at voxel_threshold (Scalars)

Test samples go under ``test/samples/<name>``. Each pinhole's image plane sits just behind the unit grid, so
looking through a camera in the viewer lays the voxels over the image. Frames and voxel axes follow
:mod:`psvh.geometry`: the pose maps grid → camera by ``X = R q + t``, so the camera sits in the grid frame at
``(Rᵀ, −Rᵀ t)``.

Open the result with ``rerun <run dir>/recording.rrd``; read it in Python with
``rerun.chunk.RrdReader(path).stream()``.
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import numpy as np
import torch
from lightning.fabric.utilities.apply_func import move_data_to_device

from psvh.callbacks.rerun_entities import (SILHOUETTE_RGB, camera, grid_frame, rr, silhouette_overlay, to_uint8,
                                           voxel_points)

GRIDS = ("gt", "coarse", "hull", "refined")  # entity names under voxels/
GRID_KEYS = {"gt": "voxels_gt", "coarse": "coarse", "hull": "hull", "refined": "refined"}
REQUIRED_KEYS = ("image", "silhouette_gt", "silhouette_pred", "K", "R", "t", "R_gt", "t_gt",
                 "voxels_gt", "coarse", "category", "name")


class RerunLogger(pl.Callback):
    """Rerun recording of the same ``num_samples`` validation (and test) objects at every epoch.

    The samples are the first ``num_samples`` items of the first validation (resp. test) batch, cloned to CPU
    and reused at every later epoch. At the end of each validation / test epoch the callback calls
    ``pl_module.visualize(batch) -> dict[str, np.ndarray]`` (see :meth:`log_visuals` for the keys) under
    ``torch.inference_mode()`` and logs the result. Only global rank 0 stores samples, calls ``visualize`` and
    writes, so ``visualize`` must not run collectives. The sanity check is not logged.

    The file is ``Path(trainer.log_dir or trainer.default_root_dir) / filename``; it is flushed at the end of
    fit/test and closed (with its footer) at teardown. A later stage on the same callback (``trainer.test``
    after ``trainer.fit``) reopens it and keeps what was already there.

    Args:
        num_samples: samples per phase to follow over training.
        filename: name of the ``.rrd`` file inside the run's output folder.
        application_id: Rerun application id (groups recordings in the viewer).
        voxel_threshold: voxels with probability ≥ this are drawn; also the IoU threshold.
        every_n_epochs: log validation when ``(epoch + 1) % every_n_epochs == 0``; test is always logged.
        colormap: matplotlib colormap for voxel probabilities, mapped over [0, 1].
    """

    def __init__(self, num_samples: int = 4, filename: str = "recording.rrd", application_id: str = "psvh",
                 voxel_threshold: float = 0.3, every_n_epochs: int = 1, colormap: str = "viridis") -> None:
        super().__init__()
        if num_samples < 1:
            raise ValueError(f"num_samples must be ≥ 1, got {num_samples}")
        if every_n_epochs < 1:
            raise ValueError(f"every_n_epochs must be ≥ 1, got {every_n_epochs}")
        self.num_samples = num_samples
        self.filename = filename
        self.application_id = application_id
        self.voxel_threshold = voxel_threshold
        self.every_n_epochs = every_n_epochs
        self.colormap = colormap
        self.path: Path | None = None  # the .rrd location, known after setup (on every rank)
        self._rec: rr.RecordingStream | None = None
        self._open = False  # a file sink is attached to self._rec
        self._batches: dict[str, Any] = {}  # phase ("val" / "test") → stored batch (CPU)
        self._static_logged: set[str] = set()

    # ------------------------------------------------------------------------------------------ lifecycle
    @staticmethod
    def _is_writer(trainer: pl.Trainer) -> bool:
        return bool(trainer.is_global_zero)

    def setup(self, trainer: pl.Trainer, pl_module: pl.LightningModule, stage: str) -> None:
        # trainer.log_dir broadcasts from rank 0: it must be read on every rank.
        self.path = Path(trainer.log_dir or trainer.default_root_dir) / self.filename
        if stage not in ("fit", "validate", "test") or not self._is_writer(trainer) or self._open:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        previous = None
        if self._rec is None:
            self._rec = rr.RecordingStream(self.application_id)
        elif self.path.is_file():  # reopened by a later stage: carry over what earlier stages wrote
            previous = _read_chunks(self.path)
        self._rec.save(self.path)
        if previous is not None:
            rr.send_chunks(previous, recording=self._rec)
        self._open = True

    def on_fit_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._flush()

    def on_test_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._flush()

    def teardown(self, trainer: pl.Trainer, pl_module: pl.LightningModule, stage: str) -> None:
        if self._open:
            self._flush()
            self._rec.disconnect()  # writes the footer: the file is complete
            self._open = False

    def _flush(self) -> None:
        if self._open:
            self._rec.flush()

    # ---------------------------------------------------------------------------------- sample selection
    def on_validation_batch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule, batch: Any,
                                  batch_idx: int, dataloader_idx: int = 0) -> None:
        self._store_batch("val", batch)

    def on_test_batch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule, batch: Any,
                            batch_idx: int, dataloader_idx: int = 0) -> None:
        self._store_batch("test", batch)

    def _store_batch(self, phase: str, batch: Any) -> None:
        if self._open and phase not in self._batches:
            self._batches[phase] = _take_first(batch, self.num_samples)

    # ------------------------------------------------------------------------------------------- logging
    def on_validation_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if trainer.sanity_checking or (trainer.current_epoch + 1) % self.every_n_epochs:
            return
        self._log_phase("val", trainer, pl_module)

    def on_test_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._log_phase("test", trainer, pl_module)

    def _log_phase(self, phase: str, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if not self._open or phase not in self._batches:
            return
        batch = move_data_to_device(self._batches[phase], pl_module.device)
        with torch.inference_mode():
            visuals = pl_module.visualize(batch)
        prefix = "samples" if phase == "val" else f"{phase}/samples"
        self.log_visuals(visuals, prefix, epoch=trainer.current_epoch, global_step=trainer.global_step)
        self._flush()

    def log_visuals(self, visuals: Mapping[str, Any], prefix: str, epoch: int, global_step: int) -> None:
        """Log one ``pl_module.visualize`` output under ``<prefix>/<name>/`` at ``(epoch, global_step)``.

        ``visuals`` (float32 numpy, N samples): ``image`` (N, H, W, 3) in [0, 1]; ``silhouette_gt``,
        ``silhouette_pred`` (N, H, W) probabilities; ``K`` (N, 3, 3) pixels; ``R``, ``t`` (N, 3, 3), (N, 3)
        predicted pose grid → camera, ``R_gt``, ``t_gt`` the GT pose; ``voxels_gt``, ``coarse`` and optional
        ``hull``, ``refined`` (N, D, D, D) probabilities indexed [x, y, z]; ``category`` (N,) int;
        ``name`` list of N str.
        """
        v = _check_visuals(visuals)
        rec = self._rec
        rec.set_time("epoch", sequence=int(epoch))
        rec.set_time("global_step", sequence=int(global_step))
        for n, name in enumerate(_entity_names(v["name"])):
            root = f"{prefix}/{name}"
            if root not in self._static_logged:
                grid_frame(rec, root)
                rec.log(f"{root}/info", rr.TextDocument(f"name: {v['name'][n]}\ncategory: {int(v['category'][n])}"),
                        static=True)
                self._static_logged.add(root)
            image = to_uint8(v["image"][n])
            height, width = image.shape[:2]
            for cam, pose in (("camera_gt", "_gt"), ("camera_pred", "")):
                for part in camera(v["K"][n], v[f"R{pose}"][n], v[f"t{pose}"][n], width, height):
                    rec.log(f"{root}/{cam}", part)
                rec.log(f"{root}/{cam}/image", rr.Image(image))
            for key in SILHOUETTE_RGB:
                rec.log(f"{root}/camera_gt/{key}", rr.Image(silhouette_overlay(v[key][n], SILHOUETTE_RGB[key]),
                                                            draw_order=1.0 + (key == "silhouette_pred")))
            gt = v["voxels_gt"][n] >= self.voxel_threshold
            for grid in GRIDS:
                if GRID_KEYS[grid] not in v:
                    continue
                probs = v[GRID_KEYS[grid]][n]
                rec.log(f"{root}/voxels/{grid}", voxel_points(probs, self.voxel_threshold, self.colormap))
                if grid != "gt":
                    rec.log(f"{root}/iou/{grid}", rr.Scalars(_iou(probs >= self.voxel_threshold, gt)))


# ------------------------------------------------------------------------------------------------ helpers
def _take_first(batch: Any, n: int) -> Any:
    """The first ``n`` items of a batch (tensors cloned to CPU; dicts / tuples of tensors recursed)."""
    if isinstance(batch, torch.Tensor):
        return batch[:n].detach().to("cpu", copy=True)
    if isinstance(batch, Mapping):
        return {k: _take_first(x, n) for k, x in batch.items()}
    if isinstance(batch, (list, tuple)):
        if batch and all(isinstance(x, (torch.Tensor, Mapping)) for x in batch):
            return type(batch)(_take_first(x, n) for x in batch)
        return list(batch[:n])  # per-sample items, e.g. names
    return batch


def _check_visuals(visuals: Mapping[str, Any]) -> dict[str, Any]:
    """Check the keys and shapes of a ``visualize`` output; arrays become numpy."""
    missing = [k for k in REQUIRED_KEYS if k not in visuals]
    if missing:
        raise KeyError(f"visualize() output lacks {missing}; expected keys {list(REQUIRED_KEYS)} "
                       f"(+ optional 'hull', 'refined'), got {sorted(visuals)}")
    v = {k: (list(x) if k == "name" else np.asarray(x)) for k, x in visuals.items()}
    n = len(v["name"])
    image_hw = v["image"].shape[1:3]
    grid = v["voxels_gt"].shape[1:]
    expected = {"image": (n, *image_hw, 3), "silhouette_gt": (n, *image_hw), "silhouette_pred": (n, *image_hw),
                "K": (n, 3, 3), "R": (n, 3, 3), "t": (n, 3), "R_gt": (n, 3, 3), "t_gt": (n, 3),
                "category": (n,), **{GRID_KEYS[g]: (n, *grid) for g in GRIDS}}
    for key, shape in expected.items():
        if key in v and v[key].shape != shape:
            raise ValueError(f"visualize()['{key}'] has shape {tuple(v[key].shape)}, expected {shape}")
    if len(grid) != 3 or len(set(grid)) != 1:
        raise ValueError(f"visualize()['voxels_gt'] must be (N, D, D, D), got {tuple(v['voxels_gt'].shape)}")
    return v


def _entity_names(names: list[str]) -> list[str]:
    """Entity-path-safe, unique names: anything but ``[A-Za-z0-9_.-]`` becomes ``_``; repeats get ``_<n>``."""
    out: list[str] = []
    for n, name in enumerate(names):
        safe = re.sub(r"[^A-Za-z0-9_.\-]", "_", str(name)) or f"sample{n}"
        out.append(safe if safe not in out else f"{safe}_{n}")
    return out


def _iou(pred: np.ndarray, gt: np.ndarray) -> float:
    union = np.logical_or(pred, gt).sum()
    return float(np.logical_and(pred, gt).sum() / union) if union else 1.0


def _read_chunks(path: Path) -> Any:
    """All chunks of an existing ``.rrd``, loaded into memory (the file is about to be overwritten)."""
    from rerun.chunk import RrdReader

    try:
        return RrdReader(path).stream().collect()
    except Exception as err:  # a damaged file must not stop training
        warnings.warn(f"RerunLogger: could not read {path} back ({err}); starting it afresh", stacklevel=2)
        return None
