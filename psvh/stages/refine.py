"""Stage 2: R-Net trained on V from the frozen, converged V-Net and the **ground-truth** hull (GT silhouette +
GT pose through the PSVH layer), so it learns to refine with an error-free hull."""

from __future__ import annotations

import torch

from psvh.config import HullSource
from psvh.stages.losses import occupancy_bce
from psvh.stages.training import TrainingStage


class RefineStage(TrainingStage):
    """Args (besides :class:`TrainingStage`'s): train_hull (``gt`` in the paper; ``none`` for no_hull)."""

    stage_name = "refine"
    default_trains = ("rnet",)

    def __init__(self, *args, train_hull: HullSource = "gt", **kwargs):
        super().__init__(*args, **kwargs)
        self.train_hull = train_hull

    def training_step(self, batch: dict, batch_idx: int):
        model = self.model
        with torch.no_grad():
            coarse = {"coarse_logits": model.vnet(batch["image"])}
            if self.train_hull == "predicted":
                coarse["silhouette_logits"] = model.snet(batch["image"])
                coarse["pose"] = model.pnet(batch["image"], batch.get("category"))
        out = model.refine(coarse, self.train_hull, batch["K"], batch["silhouette"], batch["pose"])
        losses = {"refined": occupancy_bce(out["refined_logits"], batch["voxels"])}
        losses["loss"] = losses["refined"]
        self.check_finite(losses)
        self.log_losses(losses)
        return losses["loss"]
