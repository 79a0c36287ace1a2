"""What one evaluation measures, over batches of model outputs: Tables 1–3's metrics and per-image rows.

:class:`Evaluator` is a plain ``nn.Module`` (its metrics are submodules, so ``.to(device)`` moves their states
and DDP syncs them in ``compute()``); the LightningModule feeds it batches and only adds what needs Lightning
(gathering the per-image rows over ranks). Layout of :meth:`Evaluator.results` = ``metrics.json``'s ``test``.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Callable, Mapping, Sequence

import torch
from torch import Tensor, nn

from psvh.evaluation.fscore import VoxelFScore
from psvh.evaluation.metrics import (DEFAULT_VOXEL_THRESHOLDS, R2N2_VOXEL_THRESHOLD, PoseError, SilhouetteIoU,
                                     VoxelIoU, per_sample_iou, per_sample_voxel_iou, pose_errors)

# per_sample.csv's columns and their dtypes (kept on the CPU during the test epoch)
PER_SAMPLE_COLUMNS = {"model_index": torch.int64, "view": torch.int64, "category": torch.int64,
                      "iou_before": torch.float32, "iou_after": torch.float32, "rotation_error_deg": torch.float32,
                      "silhouette_iou": torch.float32, "fscore": torch.float32}


def probabilities(out: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """Model outputs (:mod:`psvh.model`) → float32 ``coarse``, ``silhouette``, ``pose`` and, when refined,
    ``refined`` (probabilities of V, S, V⁺)."""
    probs = {"coarse": torch.sigmoid(out["coarse_logits"].float()),
             "silhouette": torch.sigmoid(out["silhouette_logits"].float()), "pose": out["pose"].float()}
    if "refined_logits" in out:
        probs["refined"] = torch.sigmoid(out["refined_logits"].float())
    return probs


class Evaluator(nn.Module):
    """IoU and F-score@1 % of V and V⁺ at each threshold, silhouette IoU and pose error, per category and both
    means.

    Args:
        categories: category names, in the order of the data's category ids.
        thresholds: voxel IoU (and F-score) thresholds reported (0.4 is the paper's, :data:`R2N2_VOXEL_THRESHOLD`).
        fscore: also measure F-score@1 % (:mod:`psvh.evaluation.fscore`) at those thresholds, of the model's
            output (V⁺ when refined, else V), where :meth:`update` is asked to (the test epoch; validation skips
            it: it runs on the CPU, ≈ 6 ms per grid at 4 thresholds).

    The metric objects are built once: ``reset()`` keeps them on their device (rebuilding them would put them
    back on the CPU). Value checks are off: every check is a device sync, and the inputs are sigmoids and
    data-module targets.
    """

    def __init__(self, categories: Sequence[str], thresholds: Sequence[float] = DEFAULT_VOXEL_THRESHOLDS,
                 fscore: bool = True):
        super().__init__()
        self.categories = list(categories)
        self.thresholds = tuple(float(t) for t in thresholds)
        C = len(self.categories)
        self.iou_coarse = VoxelIoU(C, self.thresholds, validate_args=False)
        self.iou_refined = VoxelIoU(C, self.thresholds, validate_args=False)
        self.silhouette_iou = SilhouetteIoU(C, validate_args=False)
        self.pose_error = PoseError(C, validate_args=False)
        self.fscore = bool(fscore)
        self._last_fscore: Tensor | None = None  # (B,) F-score at 0.4 of the last update's batch, for per_sample
        if self.fscore:
            self.fscore_coarse = VoxelFScore(C, self.thresholds, validate_args=False)
            self.fscore_refined = VoxelFScore(C, self.thresholds, validate_args=False)

    def _metrics(self) -> list:
        fscores = [self.fscore_coarse, self.fscore_refined] if self.fscore else []
        return [self.iou_coarse, self.iou_refined, self.silhouette_iou, self.pose_error, *fscores]

    def reset(self) -> None:
        for metric in self._metrics():
            metric.reset()

    def update(self, probs: Mapping[str, Tensor], batch: Mapping[str, Tensor], fscore: bool = True) -> None:
        """Add one batch: ``probs`` from :func:`probabilities`; ``batch`` with ``voxels`` (B, 1, 32³),
        ``silhouette`` (B, 1, H, W), ``pose`` (B, 6), ``K`` (B, 3, 3) and ``category`` (B,). ``fscore``: score
        F-score too (when the Evaluator measures it)."""
        cat = batch["category"]
        self._last_fscore = None
        self.iou_coarse.update(probs["coarse"], batch["voxels"], cat)
        self.silhouette_iou.update(probs["silhouette"], batch["silhouette"], cat)
        self.pose_error.update(probs["pose"], batch["pose"], batch["K"], cat)
        if "refined" in probs:
            self.iou_refined.update(probs["refined"], batch["voxels"], cat)
        if self.fscore and fscore:  # GT surfaces are sampled once per grid (psvh.evaluation.fscore's cache)
            # the model's output only: V⁺ when refined, else V. A refined model's V is not what any table
            # reads (Table 1's "before" is stage 1's V, scored by its own coarse evaluation), and F-score is
            # the evaluation's CPU-bound part (half of it saved)
            metric = self.fscore_refined if "refined" in probs else self.fscore_coarse
            metric.update(probs["refined" if "refined" in probs else "coarse"], batch["voxels"], cat)
            if R2N2_VOXEL_THRESHOLD in self.thresholds:
                self._last_fscore = metric.last_per_sample[:, self.thresholds.index(R2N2_VOXEL_THRESHOLD)]

    def per_sample(self, probs: Mapping[str, Tensor], batch: Mapping[str, Tensor]) -> dict[str, Tensor]:
        """One row per image of the batch (:data:`PER_SAMPLE_COLUMNS`, on the CPU): IoU before/after at 0.4,
        rotation error (degrees), silhouette IoU, and F-score@1 % at 0.4 of the model's output (V⁺, or V without
        R-Net) as the last :meth:`update` of this batch scored it (NaN where it scored none). Without a refined
        shape, "after" repeats "before"."""
        before = per_sample_voxel_iou(probs["coarse"], batch["voxels"], R2N2_VOXEL_THRESHOLD)
        after = (per_sample_voxel_iou(probs["refined"], batch["voxels"], R2N2_VOXEL_THRESHOLD)
                 if "refined" in probs else before)
        rotation_error, _ = pose_errors(probs["pose"], batch["pose"], batch["K"])  # float64
        sil_iou = per_sample_iou(probs["silhouette"], batch["silhouette"], [self.silhouette_iou.threshold])[:, 0]
        rows = {"model_index": batch["model_index"], "view": batch["view"], "category": batch["category"],
                "iou_before": before, "iou_after": after, "rotation_error_deg": rotation_error,
                "silhouette_iou": sil_iou, "fscore": self._last_fscore}
        if rows["fscore"] is None or len(rows["fscore"]) != len(before):
            rows["fscore"] = torch.full_like(before, float("nan"))
        return {k: v.detach().to("cpu", PER_SAMPLE_COLUMNS[k]) for k, v in rows.items()}

    def summary(self, prefix: str = "") -> dict[str, float]:
        """The scalars logged at validation: IoU before/after at 0.4, rotation median, translation error,
        silhouette IoU (means of the per-category means)."""
        t = self.thresholds.index(R2N2_VOXEL_THRESHOLD) if R2N2_VOXEL_THRESHOLD in self.thresholds else 0
        out = {f"{prefix}iou_before": float(self.iou_coarse.compute()["mean"].reshape(-1)[t])}
        if self.iou_refined.update_count:
            out[f"{prefix}iou_after"] = float(self.iou_refined.compute()["mean"].reshape(-1)[t])
        pose = self.pose_error.compute()
        out[f"{prefix}rotation_median_deg"] = float(pose["rotation_median_deg"])
        out[f"{prefix}translation_category_mean_pct"] = float(pose["translation_category_mean_pct"])
        out[f"{prefix}silhouette_iou"] = float(self.silhouette_iou.compute()["mean"])
        return out

    def results(self) -> dict:
        """Everything measured, as plain Python (``metrics.json``'s ``test``): ``iou_before`` / ``iou_after`` and
        ``fscore_before`` / ``fscore_after`` (V / V⁺; F-score when measured: V⁺'s, or V's without R-Net), each ``{threshold: {"per_category",
        "mean", "sample_mean"}}``, then silhouette IoU and pose. torchmetrics returns 1-element
        tensors as 0-d, so per-category entries are reshaped to (C,) / (C, T): one category is a common setup
        (one model per class)."""
        C = len(self.categories)

        def _round(value: Tensor) -> float | None:  # "mean"/"sample_mean": None (JSON null) when nothing counted
            return None if torch.isnan(value) else round(float(value), 4)

        def per_cat(values: Tensor) -> dict[str, float | None]:
            return {c: _round(v) for c, v in zip(self.categories, values.reshape(C))}

        result: dict = {"thresholds": list(self.thresholds)}
        blocks = [("iou_before", self.iou_coarse), ("iou_after", self.iou_refined)]
        if self.fscore:  # same layout as the IoU blocks
            blocks += [("fscore_before", self.fscore_coarse), ("fscore_after", self.fscore_refined)]
        for name, metric in blocks:
            if not metric.update_count:
                continue
            r = metric.compute()
            per_category, mean, sample_mean = (r["per_category"].reshape(C, -1), r["mean"].reshape(-1),
                                               r["sample_mean"].reshape(-1))
            result[name] = {f"{t:.1f}": {"per_category": per_cat(per_category[:, i]), "mean": _round(mean[i]),
                                         "sample_mean": _round(sample_mean[i])}
                            for i, t in enumerate(self.thresholds)}
        sil = self.silhouette_iou.compute()
        result["silhouette_iou"] = {"per_category": per_cat(sil["per_category"]), "mean": _round(sil["mean"]),
                                    "sample_mean": _round(sil["sample_mean"])}
        pose = self.pose_error.compute()
        result["pose"] = {k: (per_cat(v) if k.endswith("_per_category") or k == "count" else _round(v))
                          for k, v in pose.items()}
        return result


def per_sample_csv(columns: Mapping[str, Tensor], azimuth_of: Callable[[int, int], float]) -> str:
    """per_sample.csv's text: one row per test image (``columns``: name → (N,) tensor, as
    :meth:`Evaluator.per_sample` rows concatenated), plus its azimuth ``azimuth_of(model_index, view)`` in degrees."""
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(list(columns) + ["azimuth_deg"])
    for i in range(len(columns["view"])):
        row = [columns[k][i].item() for k in columns]
        writer.writerow([round(v, 5) if isinstance(v, float) else v for v in row]
                        + [round(azimuth_of(int(columns["model_index"][i]), int(columns["view"][i])), 3)])
    return buffer.getvalue()
