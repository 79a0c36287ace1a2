"""The shared LightningModule: the four sub-nets, the PSVH layer, the forward pipeline and evaluation.

Stages (:mod:`psvh.stages.coarse`, ``refine``, ``finetune``) subclass it and only define what trains, the
loss and the optimiser; evaluation (``test_step``) is the same for every stage, so any stage's checkpoint
can be evaluated (``+stage=eval``).
"""

from __future__ import annotations

from typing import Literal

import lightning as L
import torch
from torch import Tensor, nn

from psvh.evaluation.metrics import (R2N2_VOXEL_THRESHOLD, PoseError, SilhouetteIoU, VoxelIoU, per_sample_iou,
                                     per_sample_voxel_iou, pose_errors)
from psvh.geometry import pose_to_rt
from psvh.hull import VisualHull
from psvh.nets.blocks import channels_last_

HullSource = Literal["gt", "predicted", "none"]
NETS = ("vnet", "snet", "pnet", "rnet")
# per_sample.csv's columns and their dtypes (kept on the CPU during the test epoch)
PER_SAMPLE_COLUMNS = {"model_index": torch.int64, "view": torch.int64, "category": torch.int64,
                      "iou_before": torch.float32, "iou_after": torch.float32, "rotation_error_deg": torch.float32,
                      "silhouette_iou": torch.float32}


def rnet_input_maps(coarse: Tensor, hull: Tensor | None, channels: int) -> Tensor:
    """R-Net input (B, C, D, D, D) from V and H (probabilities): C=1 → [V]; 2 → [V, H];
    4 → [V, H, V⊙(1−H), H⊙(1−V)] (paper §Refinement network)."""
    if channels == 1:
        return coarse
    if hull is None:
        raise ValueError(f"an R-Net with {channels} input maps needs a hull; use ablation=no_hull for V only")
    if channels == 2:
        return torch.cat([coarse, hull], dim=1)
    if channels == 4:
        return torch.cat([coarse, hull, coarse * (1 - hull), hull * (1 - coarse)], dim=1)
    raise ValueError(f"R-Net takes 1, 2 or 4 input maps, got {channels}")


class ReconstructionModule(L.LightningModule):
    """V-Net, S-Net, P-Net, PSVH layer and R-Net.

    Args:
        vnet, snet, pnet, rnet: the sub-networks (:mod:`psvh.nets`), built from ``model`` config.
        hull: the PSVH layer (:class:`psvh.hull.VisualHull`).
        categories: category names, in the order of the data's category ids.
        test_hull: hull used at validation/test: ``predicted`` (S-Net + P-Net), ``gt`` or ``none``.
        thresholds: IoU thresholds reported (0.4 is the paper's).
        channels_last: keep conv weights channels-last (:func:`psvh.nets.blocks.channels_last_`), the fast
            layout for oneDNN/cuDNN; it changes no value beyond float rounding.
    """

    stage_name = "eval"

    def __init__(self, vnet: nn.Module, snet: nn.Module, pnet: nn.Module, rnet: nn.Module, hull: VisualHull,
                 categories: list[str], test_hull: HullSource = "predicted",
                 thresholds: tuple[float, ...] = (0.2, 0.3, 0.4, 0.5), channels_last: bool = True):
        super().__init__()
        self.vnet, self.snet, self.pnet, self.rnet, self.hull = vnet, snet, pnet, rnet, hull
        if channels_last:
            for net in (vnet, snet, pnet, rnet):
                channels_last_(net)
        self.categories = list(categories)
        self.test_hull = test_hull
        self.thresholds = tuple(float(t) for t in thresholds)
        self.rnet_channels = int(rnet.in_channels)
        if self.rnet_channels > 1 and test_hull == "none":
            raise ValueError("test_hull='none' needs an R-Net with 1 input map (ablation=no_hull)")
        self.uses_refiner = True
        self._build_metrics()
        self._per_sample_rows: list[dict[str, Tensor]] = []
        self.per_sample: dict[str, Tensor] | None = None  # set at the end of each test epoch
        self.results: dict | None = None  # set at the end of each test epoch (see on_test_epoch_end)

    # ----------------------------------------------------------------------------- pipeline
    def make_hull(self, batch: dict, source: HullSource, silhouette: Tensor | None = None,
                  pose: Tensor | None = None) -> Tensor | None:
        """H (B, 1, 32³) from GT or predicted silhouette/pose, in float32 (the layer itself runs outside
        autocast: pose precision decides the hull, and bf16 has 8 bits of mantissa)."""
        if source == "none" or self.rnet_channels == 1:
            return None
        if source == "gt":
            silhouette, pose = batch["silhouette"], batch["pose"]
        return self.hull(silhouette.float(), pose.float(), batch["K"].float())

    def predict_all(self, batch: dict, hull_source: HullSource, refine: bool = True) -> dict[str, Tensor]:
        """Run the sub-nets on ``batch["image"]``: logits of V, S, V⁺ (if ``refine``), the pose, and H."""
        image = batch["image"]
        pose, angle_logits = self.pnet.forward_with_logits(image, batch.get("category"))
        out = {"coarse_logits": self.vnet(image), "silhouette_logits": self.snet(image), "pose": pose}
        if angle_logits is not None:
            out["angle_logits"] = angle_logits
        if refine:
            out.update(self.refine(batch, out, hull_source))
        return out

    def refine(self, batch: dict, out: dict[str, Tensor], hull_source: HullSource) -> dict[str, Tensor]:
        coarse_logits = out["coarse_logits"]
        silhouette = torch.sigmoid(out["silhouette_logits"].float()) if "silhouette_logits" in out else None
        hull = self.make_hull(batch, hull_source, silhouette, out.get("pose"))
        coarse = torch.sigmoid(coarse_logits.float())
        maps = rnet_input_maps(coarse, hull, self.rnet_channels)
        result = {"refined_logits": self.rnet(maps.to(coarse_logits.dtype), coarse_logits)}
        if hull is not None:
            result["hull"] = hull
        return result

    # ----------------------------------------------------------------------------- evaluation
    def _build_metrics(self) -> None:
        """The metric objects, built once: they are submodules, so ``.to(device)`` moves their states, and
        ``reset()`` keeps them on that device (rebuilding them would put them back on the CPU). Value checks
        are off: every check is a device sync, and the inputs are sigmoids and data-module targets."""
        C = len(self.categories)
        self.iou_coarse = VoxelIoU(C, self.thresholds, validate_args=False)
        self.iou_refined = VoxelIoU(C, self.thresholds, validate_args=False)
        self.silhouette_iou = SilhouetteIoU(C, validate_args=False)
        self.pose_error = PoseError(C, validate_args=False)

    def _reset_metrics(self) -> None:
        for metric in (self.iou_coarse, self.iou_refined, self.silhouette_iou, self.pose_error):
            metric.reset()

    def _evaluate_batch(self, batch: dict) -> dict[str, Tensor]:
        """Update the metrics with one batch → the probabilities ``coarse``, ``silhouette`` and (with a
        refiner) ``refined``, float32, and ``pose``."""
        out = self.predict_all(batch, self.test_hull, refine=self.uses_refiner)
        probs = {"coarse": torch.sigmoid(out["coarse_logits"].float()),
                 "silhouette": torch.sigmoid(out["silhouette_logits"].float()), "pose": out["pose"].float()}
        cat = batch["category"]
        self.iou_coarse.update(probs["coarse"], batch["voxels"], cat)
        self.silhouette_iou.update(probs["silhouette"], batch["silhouette"], cat)
        self.pose_error.update(probs["pose"], batch["pose"], batch["K"], cat)
        if "refined_logits" in out:
            probs["refined"] = torch.sigmoid(out["refined_logits"].float())
            self.iou_refined.update(probs["refined"], batch["voxels"], cat)
        return probs

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        self._evaluate_batch(batch)

    def on_validation_epoch_end(self) -> None:
        self.log_dict(self._summary(prefix="val/"), sync_dist=False)
        self._reset_metrics()

    def on_test_epoch_start(self) -> None:
        self._reset_metrics()
        self._per_sample_rows, self.per_sample, self.results = [], None, None

    def test_step(self, batch: dict, batch_idx: int) -> None:
        probs = self._evaluate_batch(batch)
        before = per_sample_voxel_iou(probs["coarse"], batch["voxels"], R2N2_VOXEL_THRESHOLD)
        after = (per_sample_voxel_iou(probs["refined"], batch["voxels"], R2N2_VOXEL_THRESHOLD)
                 if "refined" in probs else before)
        rotation_error, _ = pose_errors(probs["pose"], batch["pose"], batch["K"])  # float64
        sil_iou = per_sample_iou(probs["silhouette"], batch["silhouette"], [self.silhouette_iou.threshold])[:, 0]
        rows = {"model_index": batch["model_index"], "view": batch["view"], "category": batch["category"],
                "iou_before": before, "iou_after": after, "rotation_error_deg": rotation_error,
                "silhouette_iou": sil_iou}
        self._per_sample_rows.append({k: v.detach().to("cpu", PER_SAMPLE_COLUMNS[k]) for k, v in rows.items()})

    def on_test_epoch_end(self) -> None:
        """Results are computed here, inside the test epoch: under DDP the metric states are still on this
        rank's device and the process group still lives (after ``trainer.test`` returns, Lightning's teardown
        has moved the states to the CPU, which NCCL cannot sync)."""
        self.per_sample = self._gather_per_sample()
        self.results = self._compute_results()

    def _gather_per_sample(self) -> dict[str, Tensor]:
        """Every test image's row once, rank-major. Evaluation shards are unpadded (the data module's
        sampler), so they may differ in length by one: each rank pads to the longest and the padding is cut."""
        local = {k: (torch.cat([r[k] for r in self._per_sample_rows]) if self._per_sample_rows
                     else torch.zeros(0, dtype=dtype)) for k, dtype in PER_SAMPLE_COLUMNS.items()}
        if self.trainer.world_size == 1:
            return local
        count = torch.tensor(len(local["view"]), device=self.device)
        counts = self.all_gather(count).reshape(-1)  # (world,)
        longest = int(counts.max())
        padded = {k: torch.cat([v, v.new_zeros(longest - len(v))]).to(self.device) for k, v in local.items()}
        gathered = self.all_gather(padded)  # (world, longest) each
        keep = (torch.arange(longest, device=self.device)[None] < counts[:, None]).reshape(-1)
        return {k: v.reshape(-1)[keep].cpu() for k, v in gathered.items()}

    def _summary(self, prefix: str = "") -> dict[str, float]:
        t = self.thresholds.index(R2N2_VOXEL_THRESHOLD) if R2N2_VOXEL_THRESHOLD in self.thresholds else 0
        out = {f"{prefix}iou_before": float(self.iou_coarse.compute()["mean"].reshape(-1)[t])}
        if self.iou_refined.update_count:
            out[f"{prefix}iou_after"] = float(self.iou_refined.compute()["mean"].reshape(-1)[t])
        pose = self.pose_error.compute()
        out[f"{prefix}rotation_median_deg"] = float(pose["rotation_median_deg"])
        out[f"{prefix}translation_category_mean_pct"] = float(pose["translation_category_mean_pct"])
        out[f"{prefix}silhouette_iou"] = float(self.silhouette_iou.compute()["mean"])
        return out

    def _compute_results(self) -> dict:
        """Everything the test epoch measured, as plain Python (for metrics.json). torchmetrics returns
        1-element tensors as 0-d, so per-category entries are reshaped to (C,) / (C, T): one category is a
        common setup (one model per class)."""
        C = len(self.categories)

        def _round(value: Tensor) -> float | None:  # "mean"/"sample_mean": None (JSON null) when nothing counted
            return None if torch.isnan(value) else round(float(value), 4)

        def per_cat(values: Tensor) -> dict[str, float | None]:
            return {c: (None if torch.isnan(v) else round(float(v), 4))
                    for c, v in zip(self.categories, values.reshape(C))}

        result: dict = {"thresholds": list(self.thresholds)}
        for name, metric in (("iou_before", self.iou_coarse), ("iou_after", self.iou_refined)):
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

    # ----------------------------------------------------------------------------- visualisation
    @torch.no_grad()
    def visualize(self, batch: dict) -> dict:
        """Numpy views of a few samples for the Rerun callback (see :class:`psvh.callbacks.RerunLogger`)."""
        out = self.predict_all(batch, self.test_hull, refine=self.uses_refiner)
        R, t = pose_to_rt(out["pose"].float(), batch["K"])
        R_gt, t_gt = pose_to_rt(batch["pose"], batch["K"])
        vis = {"image": batch["image"].permute(0, 2, 3, 1), "silhouette_gt": batch["silhouette"][:, 0],
               "silhouette_pred": torch.sigmoid(out["silhouette_logits"].float())[:, 0], "K": batch["K"],
               "R": R, "t": t, "R_gt": R_gt, "t_gt": t_gt, "voxels_gt": batch["voxels"][:, 0],
               "coarse": torch.sigmoid(out["coarse_logits"].float())[:, 0], "category": batch["category"]}
        if "hull" in out:
            vis["hull"] = out["hull"][:, 0]
        if "refined_logits" in out:
            vis["refined"] = torch.sigmoid(out["refined_logits"].float())[:, 0]
        vis = {k: v.detach().float().cpu().numpy() for k, v in vis.items()}
        vis["category"] = vis["category"].astype(int)
        vis["name"] = [f"{self.categories[int(c)]}_{int(m)}_{int(v)}" for c, m, v in
                       zip(batch["category"], batch["model_index"], batch["view"])]
        return vis

    # ----------------------------------------------------------------------------- helpers
    def check_finite(self, losses: dict[str, Tensor]) -> None:
        """Stop with the stage, step and loss term named when a loss is not finite (never checkpoint NaN).

        One device sync per step for all terms. Under DDP the count of non-finite terms is summed over the
        ranks, so every rank stops together (a rank that raised alone would leave the others waiting in the
        next collective until the NCCL timeout)."""
        values = torch.stack([v.detach().float().reshape(()) for v in losses.values()])
        bad = (~torch.isfinite(values)).sum()
        trainer = self._trainer
        if trainer is not None and trainer.world_size > 1:
            local_bad = bad.clone()
            bad = trainer.strategy.reduce(bad, reduce_op="sum")
            if not bool(local_bad) and bool(bad):
                raise FloatingPointError(f"stage '{self.stage_name}': a loss was not finite on another rank at "
                                         f"step {self.global_step}; see that rank's message")
        if bool(bad):
            name, value = next((n, v) for n, v in zip(losses, values) if not torch.isfinite(v))
            where = f" on rank {trainer.global_rank}" if trainer is not None and trainer.world_size > 1 else ""
            raise FloatingPointError(
                f"stage '{self.stage_name}': loss term '{name}' is {float(value)} at step {self.global_step}{where}; "
                "lower the learning rate (training.<stage>.module.lr) or check the data")

    def log_losses(self, losses: dict[str, Tensor]) -> None:
        self.log_dict({f"train/{k}": v.detach() for k, v in losses.items()}, prog_bar=False)
        self.log("loss", losses["loss"].detach(), prog_bar=True)

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        """Every checkpoint carries the resolved config that produced it and its stage."""
        checkpoint["psvh"] = {"stage": self.stage_name, "key": getattr(self, "stage_key", None),
                              "config": getattr(self, "run_config", None)}

    def configure_optimizers(self):  # the eval stage never trains
        return None
