"""Stage 3: everything end to end through the PSVH layer with the **predicted** hull, so R-Net adapts to the
errors of S-Net and P-Net and they receive gradients from the refined shape."""

from __future__ import annotations

from collections.abc import Sequence

from psvh.config import HullSource
from psvh.stages.losses import angle_bin_ce, occupancy_bce, pose_l1
from psvh.stages.training import TrainingStage


class FinetuneStage(TrainingStage):
    """Args (besides :class:`TrainingStage`'s): train_hull (``predicted``; ``gt`` for the gt_hull ablation),
    aux_weight (weight of the V and S losses beside V⁺'s), pose_weight (weight of eq. 2, 0 = none),
    pose_weights α, β, γ, angle_ce_weight (P-Net's angle bins, times pose_weight)."""

    stage_name = "finetune"

    def __init__(self, *args, train_hull: HullSource = "predicted", aux_weight: float = 0.1,
                 pose_weight: float = 0.1, pose_weights: Sequence[float] = (1.0, 0.01, 0.2),
                 angle_ce_weight: float = 0.1, **kwargs):
        super().__init__(*args, **kwargs)
        self.train_hull, self.angle_ce_weight = train_hull, angle_ce_weight
        self.aux_weight, self.pose_weight, self.pose_weights = aux_weight, pose_weight, tuple(pose_weights)

    def training_step(self, batch: dict, batch_idx: int):
        out = self.predict_all(batch, self.train_hull, refine=True)
        losses = {"refined": occupancy_bce(out["refined_logits"], batch["voxels"]),
                  "voxel": occupancy_bce(out["coarse_logits"], batch["voxels"]),
                  "silhouette": occupancy_bce(out["silhouette_logits"], batch["silhouette"])}
        losses.update(pose_l1(out["pose"], batch["pose"], *self.pose_weights))
        losses["loss"] = (losses["refined"] + self.aux_weight * (losses["voxel"] + losses["silhouette"])
                          + self.pose_weight * losses["pose"])
        ce = angle_bin_ce(out.get("angle_logits"), batch["pose"])
        if ce is not None:
            losses["angle_bins"] = ce
            losses["loss"] = losses["loss"] + self.pose_weight * self.angle_ce_weight * ce
        self.check_finite(losses)
        self.log_losses(losses)
        return losses["loss"]
