"""Stage 2: R-Net trained on V from the frozen, converged V-Net and the **ground-truth** hull (GT silhouette +
GT pose through the PSVH layer), so it learns to refine with an error-free hull."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch

from psvh.stages.losses import occupancy_bce
from psvh.model import HullSource
from psvh.stages.module import ReconstructionModule
from psvh.stages.optim import adam_per_net


class RefineStage(ReconstructionModule):
    """Args: lr/milestones for ``rnet``, gamma, train_hull (``gt`` in the paper; ``none`` for no_hull)."""

    stage_name = "refine"

    def __init__(self, *args, lr: Mapping[str, float], milestones: Mapping[str, Sequence[int]] | None = None,
                 gamma: float = 0.1, train_hull: HullSource = "gt", **kwargs):
        super().__init__(*args, **kwargs)
        self.lr, self.milestones, self.gamma, self.train_hull = dict(lr), dict(milestones or {}), gamma, train_hull
        for net in (self.model.vnet, self.model.snet, self.model.pnet):
            net.requires_grad_(False)

    def on_train_epoch_start(self) -> None:
        for net in (self.model.vnet, self.model.snet, self.model.pnet):  # frozen nets stay in eval mode
            net.eval()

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

    def configure_optimizers(self):
        return adam_per_net({"rnet": self.model.rnet}, self.lr, self.milestones, self.gamma)
