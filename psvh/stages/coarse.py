"""Stage 1 (paper §Network training): V-Net, S-Net and P-Net trained separately on GT shapes, silhouettes
and poses — one loss each, one learning rate and schedule each."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from psvh.stages.losses import angle_bin_ce, occupancy_bce, pose_l1
from psvh.stages.module import ReconstructionModule
from psvh.stages.optim import adam_per_net


class CoarseStage(ReconstructionModule):
    """Args (besides :class:`ReconstructionModule`'s): lr, milestones per net (``vnet``, ``snet``, ``pnet``),
    gamma (lr factor at each milestone), pose_weights α, β, γ of eq. 2, angle_ce_weight (cross-entropy on
    P-Net's angle bins, when it has them)."""

    stage_name = "coarse"

    def __init__(self, *args, lr: Mapping[str, float], milestones: Mapping[str, Sequence[int]] | None = None,
                 gamma: float = 0.1, pose_weights: Sequence[float] = (1.0, 0.01, 0.2), angle_ce_weight: float = 0.1,
                 **kwargs):
        kwargs["refine"] = False  # R-Net is untrained here: validation measures V, S and the pose
        super().__init__(*args, **kwargs)
        self.lr, self.milestones, self.gamma = dict(lr), dict(milestones or {}), gamma
        self.pose_weights, self.angle_ce_weight = tuple(pose_weights), angle_ce_weight
        self.model.rnet.requires_grad_(False)

    def training_step(self, batch: dict, batch_idx: int):
        out = self.predict_all(batch, "none", refine=False)
        losses = {"voxel": occupancy_bce(out["coarse_logits"], batch["voxels"]),
                  "silhouette": occupancy_bce(out["silhouette_logits"], batch["silhouette"])}
        losses.update(pose_l1(out["pose"], batch["pose"], *self.pose_weights))
        losses["loss"] = losses["voxel"] + losses["silhouette"] + losses["pose"]
        ce = angle_bin_ce(out.get("angle_logits"), batch["pose"])
        if ce is not None:
            losses["angle_bins"] = ce
            losses["loss"] = losses["loss"] + self.angle_ce_weight * ce
        self.check_finite(losses)
        self.log_losses(losses)
        return losses["loss"]

    def configure_optimizers(self):
        m = self.model
        return adam_per_net({"vnet": m.vnet, "snet": m.snet, "pnet": m.pnet}, self.lr, self.milestones, self.gamma)
