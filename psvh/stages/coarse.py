"""Stage 1 (paper §Network training): V-Net, S-Net and P-Net trained separately on GT shapes, silhouettes
and poses — one loss each, one learning rate and schedule each."""

from __future__ import annotations

from collections.abc import Sequence

from psvh.data.loaders import rank_batch_size
from psvh.stages.losses import angle_bin_ce, occupancy_bce, pose_l1
from psvh.stages.training import TrainingStage


class CoarseStage(TrainingStage):
    """Args (besides :class:`TrainingStage`'s): pose_weights α, β, γ of eq. 2, angle_ce_weight (cross-entropy on
    P-Net's angle bins, when it has them), vnet_images: V-Net's loss on the first this-many images of each step's
    batch, counted over all ranks as ``training.batch_size`` is (each of N DDP ranks takes vnet_images / N of its
    shard; None: all). The three losses are separate (one net each), so V-Net, the costly one, may see fewer images
    per step than S- and P-Net, whose pose needs them. R-Net is untrained here: validation measures V, S and
    the pose."""

    stage_name = "coarse"
    default_trains = ("vnet", "snet", "pnet")

    def __init__(self, *args, pose_weights: Sequence[float] = (1.0, 0.01, 0.2), angle_ce_weight: float = 0.1,
                 vnet_images: int | None = None, **kwargs):
        kwargs["refine"] = False
        super().__init__(*args, **kwargs)
        if vnet_images is not None and int(vnet_images) < 1:
            raise ValueError(f"training.coarse.module.vnet_images={vnet_images}: expected a count >= 1, or null")
        self.pose_weights, self.angle_ce_weight = tuple(pose_weights), angle_ce_weight
        self.vnet_images = None if vnet_images is None else int(vnet_images)

    def training_step(self, batch: dict, batch_idx: int):
        n = self.vnet_images
        if n is not None:  # a count over all ranks, as the batch size is: this rank's share
            n = rank_batch_size(n, self._trainer.world_size if self._trainer is not None else 1,
                                "training.coarse.module.vnet_images")
        out = self.model.coarse(batch["image"], batch.get("category"), vnet_images=n)
        losses = {"voxel": occupancy_bce(out["coarse_logits"], batch["voxels"][:n]),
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
