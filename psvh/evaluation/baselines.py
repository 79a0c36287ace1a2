"""Baselines that tell reconstruction from recognition (issue #13 item 4; Tatarchenko et al., CVPR 2019).

Every baseline predicts occupancy probabilities for the test images the model is scored on, and is scored by
the same metrics, :class:`psvh.evaluation.VoxelIoU` and :class:`psvh.evaluation.VoxelFScore` (``p ≥ t`` at each
threshold, per category, the mean of the per-category means and the per-sample mean):

* **category prior**: the voxel-wise mean training shape of the GT category (:func:`category_prior`), a
  probability grid thresholded like a prediction. Reads the GT category.
* **nearest-shape oracle**: the training shape with the best IoU to the test GT (:func:`nearest_shapes`),
  an upper bound of any retrieval from the training set. It reads the test GT: an **oracle**, not a method.
* **image retrieval**: the GT shape of the nearest training image (:func:`nearest_features`, cosine or L2)
  in a feature space such as the trained V-Net encoder's (:func:`vnet_features`). No GT at test time.
* **visual hull alone**: H from a silhouette and pose (:func:`psvh.hull.visual_hull`), the GT ones or
  S-Net's and P-Net's (:func:`predicted_silhouette_and_pose`), thresholded like V.

Grids are ``(N, D, D, D)`` indexed [x, y, z] of the unit grid (frames in :mod:`psvh.geometry`). The prior and
the oracle predict one grid per test *object*; all views of an object share GT and prediction, and every model
of a :class:`~psvh.data.dataset.ModelIndex` has the same number of views, so scoring objects gives exactly the
per-image per-category and per-sample means. :func:`run_baselines` (in :mod:`psvh.evaluation.baseline_runner`)
runs all of them on a data module's train and test splits.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch import Tensor, nn

from psvh.evaluation.fscore import VoxelFScore
from psvh.evaluation.metrics import DEFAULT_VOXEL_THRESHOLDS, VoxelIoU

Features = Callable[[Tensor], Tensor]  # images (B, 3, 128, 128) in [0, 1] → features (B, F)
SilhouetteAndPose = Callable[[Tensor, Tensor], tuple[Tensor, Tensor]]  # images, category → S (B,1,H,W), pose (B,6)


def _check_grids(name: str, grids: Tensor) -> None:
    if grids.ndim != 4 or not grids.shape[1] == grids.shape[2] == grids.shape[3]:
        raise ValueError(f"{name} must have shape (N, D, D, D), got {tuple(grids.shape)}")


# ------------------------------------------------------------------------------------------- category prior
def category_prior(train_voxels: Tensor, train_category: Tensor, num_categories: int) -> Tensor:
    """Voxel-wise mean training shape of each category.

    train_voxels: (N, D, D, D) bool or {0, 1}; train_category: (N,) integer in [0, num_categories).
    Returns (C, D, D, D) float32 occupancy probabilities in [0, 1]; NaN for a category without training shapes.
    """
    _check_grids("train_voxels", train_voxels)
    if train_category.shape != train_voxels.shape[:1]:
        raise ValueError(f"train_category must have shape ({train_voxels.shape[0]},), got "
                         f"{tuple(train_category.shape)}")
    category = train_category.long()
    if category.numel() and (category.min() < 0 or category.max() >= num_categories):
        raise ValueError(f"train_category values must lie in [0, {num_categories}), got min "
                         f"{int(category.min())} and max {int(category.max())}")
    flat = train_voxels.reshape(train_voxels.shape[0], -1).to(torch.float64)
    sums = flat.new_zeros(num_categories, flat.shape[1]).index_add_(0, category, flat)
    count = torch.bincount(category, minlength=num_categories).to(torch.float64)
    return (sums / count[:, None]).to(torch.float32).reshape(num_categories, *train_voxels.shape[1:])


def prior_predictions(prior: Tensor, category: Tensor) -> Tensor:
    """The prior (C, D, D, D) of each sample's category (M,) → (M, D, D, D); a category without training
    shapes raises."""
    rows = prior[category.long()]
    if rows.numel() and bool(torch.isnan(rows).any()):
        missing = sorted({int(c) for c in category[torch.isnan(rows.flatten(1)).any(1)]})
        raise ValueError(f"no training shapes for category id(s) {missing}: the category prior is undefined")
    return rows


# ------------------------------------------------------------------------------------- nearest-shape oracle
def nearest_shapes(query: Tensor, database: Tensor, chunk: int = 512) -> tuple[Tensor, Tensor]:
    """For each query grid, the database grid of highest IoU (an oracle when the queries are test GT).

    query: (M, D, D, D), database: (N, D, D, D), both bool or {0, 1}. Returns ``index`` (M,) long into the
    database (the lowest index among ties) and ``iou`` (M,) float64, 1 where both grids are empty. Intersections
    are float32 matmuls over chunks of ``chunk`` grids (exact: counts stay below 2²⁴).
    """
    _check_grids("query", query)
    _check_grids("database", database)
    if query.shape[1:] != database.shape[1:]:
        raise ValueError(f"query and database grids differ: {tuple(query.shape[1:])} vs {tuple(database.shape[1:])}")
    if database.shape[0] == 0:
        raise ValueError("the database holds no shapes")
    M = query.shape[0]
    best_iou = torch.full((M,), -1.0, dtype=torch.float64)
    best_index = torch.zeros(M, dtype=torch.long)
    for q0 in range(0, M, chunk):
        q = query[q0:q0 + chunk].reshape(-1, query[0].numel()).to(torch.float32)
        q_size = q.sum(1, dtype=torch.float64)
        for d0 in range(0, database.shape[0], chunk):
            d = database[d0:d0 + chunk].reshape(-1, q.shape[1]).to(torch.float32)
            inter = (q @ d.T).to(torch.float64)  # (m, n)
            union = q_size[:, None] + d.sum(1, dtype=torch.float64)[None] - inter
            iou = torch.where(union > 0, inter / union.clamp(min=1), torch.ones_like(inter))
            value, index = iou.max(1)  # the first maximum
            better = value > best_iou[q0:q0 + chunk]  # strictly: earlier chunks win ties
            best_iou[q0:q0 + chunk] = torch.where(better, value, best_iou[q0:q0 + chunk])
            best_index[q0:q0 + chunk] = torch.where(better, index + d0, best_index[q0:q0 + chunk])
    return best_index, best_iou


# ------------------------------------------------------------------------------------------ image retrieval
def nearest_features(query: Tensor, database: Tensor, metric: str = "cosine", chunk: int = 1024) -> Tensor:
    """Index of the nearest database feature for each query feature.

    query: (Q, F), database: (P, F) floating; ``metric`` ``cosine`` (highest cosine similarity) or ``l2``
    (smallest Euclidean distance). Returns (Q,) long into the database, the lowest index among ties.
    """
    if query.ndim != 2 or database.ndim != 2 or query.shape[1] != database.shape[1]:
        raise ValueError(f"query and database must have shapes (Q, F) and (P, F), got {tuple(query.shape)} and "
                         f"{tuple(database.shape)}")
    if metric not in ("cosine", "l2"):
        raise ValueError(f"metric must be 'cosine' or 'l2', got {metric!r}")
    if database.shape[0] == 0:
        raise ValueError("the database holds no features")
    query, database = query.to(torch.float64), database.to(torch.float64)
    if metric == "cosine":
        query = nn.functional.normalize(query, dim=1)
        database = nn.functional.normalize(database, dim=1)
    out = []
    for q0 in range(0, query.shape[0], chunk):
        q = query[q0:q0 + chunk]
        if metric == "cosine":
            out.append((q @ database.T).argmax(1))
        else:  # ‖q − d‖² up to the query's own norm
            out.append(((database * database).sum(1)[None] - 2 * q @ database.T).argmin(1))
    return torch.cat(out) if out else torch.zeros(0, dtype=torch.long)


def _eval_call(module: nn.Module, fn: Callable[[], Tensor]):
    """Run ``fn`` with ``module`` in eval mode and without autograd; restore its mode after."""
    was_training = module.training
    module.eval()
    try:
        with torch.no_grad():
            return fn()
    finally:
        module.train(was_training)


def vnet_features(model: nn.Module) -> Features:
    """V-Net's image feature as a :data:`Features` callable: ``encoder(image).feature`` (B, feature_dim), the
    global vector the voxel decoder reads (:class:`psvh.nets.VNet`). ``model``: a :class:`psvh.model.PSVHModel`
    (its ``vnet`` is used) or a V-Net. Images go to the encoder's device; features come back float32 on the CPU."""
    encoder = getattr(model, "vnet", model).encoder
    if getattr(encoder, "fc", None) is None:
        raise ValueError("this V-Net encoder has no feature vector (feature_dim=None); pass another features callable")
    device = next(encoder.parameters()).device

    def features(images: Tensor) -> Tensor:
        return _eval_call(encoder, lambda: encoder(images.to(device)).feature.float().cpu())

    return features


def predicted_silhouette_and_pose(model: nn.Module) -> SilhouetteAndPose:
    """S-Net's silhouette probabilities (B, 1, 128, 128) and P-Net's pose (B, 6) of a
    :class:`psvh.model.PSVHModel`, as a callable ``(images (B, 3, 128, 128), category (B,)) → (S, pose)``, float32
    on the CPU (category picks P-Net's head when it has one per category)."""
    device = next(model.parameters()).device

    def predict(images: Tensor, category: Tensor) -> tuple[Tensor, Tensor]:
        images, category = images.to(device), category.to(device)
        return _eval_call(model, lambda: (torch.sigmoid(model.snet(images).float()).cpu(),
                                          model.pnet(images, category).float().cpu()))

    return predict


# --------------------------------------------------------------------------------------------- visual hull
def hull_predictions(silhouette: Tensor, pose: Tensor, K: Tensor, hull: nn.Module | None = None) -> Tensor:
    """The visual hull alone as a prediction: H (B, D, D, D) float32 in [0, 1] from silhouette probabilities
    (B, 1, H, W), pose (B, 6) and intrinsics K (B, 3, 3) (frames in :mod:`psvh.geometry`), by ``hull`` (the
    config's PSVH layer; None = :class:`psvh.hull.VisualHull` defaults: bilinear, one sample per voxel)."""
    from psvh.hull import VisualHull

    hull = hull if hull is not None else VisualHull()
    with torch.no_grad():
        return hull(silhouette.float(), pose.float(), K.float())[:, 0].clamp(0, 1)


# ------------------------------------------------------------------------------------------------- scoring
def iou_blocks(probs: Tensor, target: Tensor, category: Tensor, categories: Sequence[str],
               thresholds: Sequence[float] = DEFAULT_VOXEL_THRESHOLDS, metric: VoxelIoU | None = None,
               chunk: int = 256) -> dict:
    """Score predictions with :class:`VoxelIoU` in the layout of ``metrics.json``'s IoU blocks.

    probs: (M, D, D, D) probabilities in [0, 1]; target: (M, D, D, D) bool or {0, 1}; category: (M,) long.
    ``metric``: a VoxelIoU already holding updates (probs may then be empty) to add to and read; its thresholds
    are used, not ``thresholds``.
    Returns ``{"0.4": {"per_category": {name: IoU or None}, "mean": .., "sample_mean": ..}, ...}``, rounded to
    4 decimals as :meth:`psvh.evaluation.evaluator.Evaluator.results` writes them (None where nothing counted).
    """
    metric = metric if metric is not None else VoxelIoU(len(categories), thresholds)
    return _blocks(metric, probs, target, category, categories, chunk)


def fscore_blocks(probs: Tensor, target: Tensor, category: Tensor, categories: Sequence[str],
                  thresholds: Sequence[float] = DEFAULT_VOXEL_THRESHOLDS, metric: VoxelFScore | None = None,
                  chunk: int = 256) -> dict:
    """:func:`iou_blocks` with :class:`~psvh.evaluation.fscore.VoxelFScore` (F-score@1 %): the layout of
    ``metrics.json``'s F-score blocks."""
    metric = metric if metric is not None else VoxelFScore(len(categories), thresholds)
    return _blocks(metric, probs, target, category, categories, chunk)


def _blocks(metric: VoxelIoU | VoxelFScore, probs: Tensor, target: Tensor, category: Tensor,
            categories: Sequence[str], chunk: int) -> dict:
    for i in range(0, probs.shape[0], chunk):
        metric.update(probs[i:i + chunk].float(), target[i:i + chunk].float(), category[i:i + chunk].long())
    r = metric.compute()
    C = len(categories)
    per_category = r["per_category"].reshape(C, -1)
    mean, sample_mean = r["mean"].reshape(-1), r["sample_mean"].reshape(-1)

    def _round(value: Tensor) -> float | None:
        return None if torch.isnan(value) else round(float(value), 4)

    return {f"{t:.1f}": {"per_category": {c: _round(v) for c, v in zip(categories, per_category[:, i])},
                         "mean": _round(mean[i]), "sample_mean": _round(sample_mean[i])}
            for i, t in enumerate(metric.thresholds)}
