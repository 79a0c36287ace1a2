"""The baselines of :mod:`psvh.evaluation.baselines` on a data module's train and test splits.

:func:`run_baselines` reads every model's voxel grid from the split's :class:`~psvh.data.dataset.ModelIndex`
(one array, no view decoded) and decodes images only where a baseline looks at them (retrieval and the
hulls). Test images are the data module's test dataset, exactly the images the model is scored on; the
retrieval database is every training view rendered on a plain white background without crop shift (the
training augmentation draws random backgrounds, which a database should not hold).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator, Sequence
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor, nn
from torch.utils.data import DataLoader

from psvh.data.dataset import R2N2Views
from psvh.evaluation.baselines import (Features, SilhouetteAndPose, category_prior, fscore_blocks, hull_predictions,
                                       iou_blocks, nearest_features, nearest_shapes, prior_predictions)
from psvh.evaluation.fscore import VoxelFScore
from psvh.evaluation.metrics import DEFAULT_VOXEL_THRESHOLDS, VoxelIoU
from psvh.hull import VisualHull

log = logging.getLogger(__name__)

BASELINES = ("category_prior", "nearest_shape_oracle", "image_retrieval", "hull_gt", "hull_predicted")


class BaselineResults(NamedTuple):
    """``iou``: baseline name → IoU blocks (:func:`psvh.evaluation.baselines.iou_blocks`); ``seconds``: baseline
    name → wall-clock seconds it took (data decoding included); ``retrieved``: (Q,) long, the training model
    retrieved for each test image (empty without retrieval); ``fscore``: baseline name → F-score@1 % blocks
    (:func:`psvh.evaluation.baselines.fscore_blocks`; empty when not measured)."""

    iou: dict[str, dict]
    seconds: dict[str, float]
    retrieved: Tensor
    fscore: dict[str, dict]


def split_shapes(dataset: R2N2Views) -> tuple[Tensor, Tensor]:
    """Every model of a split: voxels (N, 32, 32, 32) bool [x, y, z] and category (N,) long, read from the
    dataset's model index (a memory-mapped array; no view decoded)."""
    index = dataset.index
    return torch.from_numpy(np.array(index.voxels, dtype=bool)), torch.from_numpy(np.array(index.category, np.int64))


def clean_views(dataset: R2N2Views) -> R2N2Views:
    """The views of ``dataset``'s models on a plain white background, centre-cropped (no shift), deterministic:
    the retrieval database of a training split."""
    return R2N2Views(dataset.index, dataset.image_size, deterministic=True)


def _batches(dataset: R2N2Views, batch_size: int) -> Iterator[dict[str, Tensor]]:
    yield from DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=0)


def dataset_features(features: Features, dataset: R2N2Views, batch_size: int = 64) -> tuple[Tensor, Tensor]:
    """``features`` of every image of ``dataset`` in its order → (P, F) float32 and the model index (P,) long of
    each image."""
    feats, models = [], []
    for batch in _batches(dataset, batch_size):
        feats.append(features(batch["image"]).float().cpu())
        models.append(batch["model_index"])
    return torch.cat(feats), torch.cat(models)


def retrieval_database(features: Features, train: R2N2Views, batch_size: int = 64) -> tuple[Tensor, Tensor]:
    """The retrieval database of a training split: ``features`` of its views on white
    (:func:`clean_views`) → (P, F) float32 and each view's model index (P,) long."""
    return dataset_features(features, clean_views(train), batch_size)


def run_baselines(datamodule, features: Features | None = None,
                  silhouette_and_pose: SilhouetteAndPose | None = None, hull: nn.Module | None = None,
                  thresholds: Sequence[float] = DEFAULT_VOXEL_THRESHOLDS, metric: str = "cosine",
                  batch_size: int = 64, baselines: Sequence[str] = BASELINES,
                  database: tuple[Tensor, Tensor] | None = None, fscore: bool = True) -> BaselineResults:
    """Score the baselines on ``datamodule``'s test split, with its train split as the training set.

    datamodule: an :class:`~psvh.data.datamodule.R2N2DataModule` (``setup`` is called when it has no datasets).
    features: image features for retrieval (e.g. :func:`~psvh.evaluation.baselines.vnet_features` of the trained
        model); None leaves ``image_retrieval`` out. silhouette_and_pose: S and pose predictor
        (:func:`~psvh.evaluation.baselines.predicted_silhouette_and_pose`); None leaves ``hull_predicted`` out.
    hull: the PSVH layer to build hulls with (the config's ``hull`` node; None = :class:`VisualHull` defaults).
    metric: retrieval metric, ``cosine`` or ``l2``. baselines: which of :data:`BASELINES` to run.
    database: :func:`retrieval_database` of this train split with these ``features``, when the caller has it
        already (None: computed here).
    fscore: also score F-score@1 % (the same predictions, thresholds and means).
    """
    unknown = [b for b in baselines if b not in BASELINES]
    if unknown:
        raise ValueError(f"unknown baselines {unknown}; choose from {BASELINES}")
    if not datamodule.datasets:
        datamodule.setup("test")
    train, test = datamodule.datasets["train"], datamodule.datasets["test"]
    names = list(datamodule.category_names)
    C = len(names)
    train_voxels, train_category = split_shapes(train)
    test_voxels, test_category = split_shapes(test)
    wanted = [b for b in baselines if not (b == "image_retrieval" and features is None)
              and not (b == "hull_predicted" and silhouette_and_pose is None)]
    iou: dict[str, dict] = {}
    fscores: dict[str, dict] = {}
    seconds: dict[str, float] = {}
    retrieved = torch.zeros(0, dtype=torch.long)

    def timed(name: str, fn: Callable[[], tuple[dict, dict | None]]) -> None:
        start = time.perf_counter()
        iou[name], f = fn()
        if f is not None:
            fscores[name] = f
        seconds[name] = time.perf_counter() - start
        log.info("baseline %s: IoU@0.4 mean %s, F-score@0.4 mean %s in %.1f s", name,
                 iou[name].get("0.4", {}).get("mean"), (f or {}).get("0.4", {}).get("mean"), seconds[name])

    def score(probs: Tensor, target: Tensor, category: Tensor) -> tuple[dict, dict | None]:
        return (iou_blocks(probs, target, category, names, thresholds),
                fscore_blocks(probs, target, category, names, thresholds) if fscore else None)

    if "category_prior" in wanted:
        timed("category_prior", lambda: score(
            prior_predictions(category_prior(train_voxels, train_category, C), test_category), test_voxels,
            test_category))
    if "nearest_shape_oracle" in wanted:
        timed("nearest_shape_oracle", lambda: score(
            train_voxels[nearest_shapes(test_voxels, train_voxels)[0]], test_voxels, test_category))
    if "image_retrieval" in wanted:
        def retrieval() -> tuple[dict, dict | None]:
            nonlocal retrieved
            database_features, database_model = database or retrieval_database(features, train, batch_size)
            query, query_model = dataset_features(features, test, batch_size)
            retrieved = database_model[nearest_features(query, database_features, metric)]
            return score(train_voxels[retrieved], test_voxels[query_model], test_category[query_model])

        timed("image_retrieval", retrieval)
    hull = hull if hull is not None else VisualHull()
    for name, source in (("hull_gt", "gt"), ("hull_predicted", "predicted")):
        if name in wanted:
            timed(name, lambda source=source: _score_hulls(test, hull, source, silhouette_and_pose, names,
                                                         thresholds, batch_size, fscore))
    return BaselineResults(iou, seconds, retrieved, fscores)


def _score_hulls(test: R2N2Views, hull: nn.Module, source: str, silhouette_and_pose: SilhouetteAndPose | None,
                 names: list[str], thresholds: Sequence[float], batch_size: int,
                 fscore: bool) -> tuple[dict, dict | None]:
    """IoU (and F-score) blocks of H over the test images, from GT (``source="gt"``) or predicted silhouettes and
    poses."""
    metric = VoxelIoU(len(names), thresholds)
    f_metric = VoxelFScore(len(names), thresholds) if fscore else None
    for batch in _batches(test, batch_size):
        if source == "gt":
            silhouette, pose = batch["silhouette"], batch["pose"]
        else:
            silhouette, pose = silhouette_and_pose(batch["image"], batch["category"])
        hulls = hull_predictions(silhouette, pose, batch["K"], hull)
        metric.update(hulls, batch["voxels"][:, 0], batch["category"])
        if f_metric is not None:
            f_metric.update(hulls, batch["voxels"][:, 0], batch["category"])
    empty = torch.zeros(0), torch.zeros(0), torch.zeros(0, dtype=torch.long)
    return (iou_blocks(*empty, names, metric=metric),
            fscore_blocks(*empty, names, metric=f_metric) if f_metric is not None else None)


def baseline_metrics(test_datamodule, val_datamodule, coarse_model: nn.Module, model: nn.Module,
                     fscore: bool = True) -> dict:
    """metrics.json's ``baselines`` block: ``{name: {"iou": blocks, "val_chosen": {...}, "fscore": blocks,
    "fscore_val_chosen": {...}}}`` for every baseline, retrieval in the feature space of ``coarse_model``'s V-Net
    (stage 1, as Table 1's Before row), the predicted hull from ``model``'s S-Net and P-Net through its own PSVH
    layer. ``val_chosen`` (the IoU's threshold chosen on ``val_datamodule``'s val split,
    :mod:`psvh.evaluation.thresholds`) and ``fscore_val_chosen`` (the F-score's, by its own val mean) are left out
    without a val split; the F-score entries without ``fscore``."""
    from psvh.evaluation.baselines import predicted_silhouette_and_pose, vnet_features
    from psvh.evaluation.thresholds import val_chosen

    kwargs = dict(features=vnet_features(coarse_model), silhouette_and_pose=predicted_silhouette_and_pose(model),
                  hull=model.hull)
    if not test_datamodule.datasets:
        test_datamodule.setup("test")
    train = test_datamodule.datasets["train"]
    database = retrieval_database(kwargs["features"], train)  # once: val shares it where its train split is this one
    test = run_baselines(test_datamodule, database=database, fscore=fscore, **kwargs)
    val = None
    if val_datamodule is not None:
        shared = val_datamodule.datasets and val_datamodule.datasets.get("train") is train
        val = run_baselines(val_datamodule, database=database if shared else None, fscore=fscore, **kwargs)
    out = {name: {"iou": blocks} for name, blocks in test.iou.items()}
    for name, entry in out.items():
        if val is not None:
            entry["val_chosen"] = val_chosen(val.iou[name], entry["iou"])
        if name in test.fscore:
            entry["fscore"] = test.fscore[name]
            if val is not None:
                entry["fscore_val_chosen"] = val_chosen(val.fscore[name], entry["fscore"])
    return out
