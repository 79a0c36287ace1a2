"""The object locator's training (:mod:`psvh.predict.locator`): a thin LightningModule around an S-Net-shaped
U-Net that learns, on photos with a pasted object (:class:`psvh.data.scenes.LocatorScenes`), which pixels of a
square window are the object. Not a stage of the reconstruction chain: it trains on images alone, after the
chain, for finding objects in photos."""

from __future__ import annotations

import lightning as L
import torch
from torch import nn
from torch.nn import functional as F

from psvh.stages.optim import CosineFactor


def locator_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy against the covered share of each pixel plus a soft Dice term (so that a small
    object, a few hundred of 16,384 pixels, weighs as much as the background).

    logits, target: (B, 1, S, S); target in [0, 1]. Returns a scalar."""
    bce = F.binary_cross_entropy_with_logits(logits, target)
    p = torch.sigmoid(logits)
    overlap = (p * target).sum(dim=(1, 2, 3))
    dice = 1 - (2 * overlap + 1) / (p.sum(dim=(1, 2, 3)) + target.sum(dim=(1, 2, 3)) + 1)
    return bce + dice.mean()


class LocateModule(L.LightningModule):
    """Trains ``net`` (image B×3×S×S in [0, 1] → logits B×1×S×S) with :func:`locator_loss`, Adam at ``lr``
    decayed along a cosine to ``lr · final_lr_factor`` over ``total_steps``."""

    def __init__(self, net: nn.Module, lr: float = 2e-3, total_steps: int = 600, final_lr_factor: float = 0.05):
        super().__init__()
        self.net, self.lr, self.total_steps, self.final_lr_factor = net, float(lr), int(total_steps), final_lr_factor

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        loss = locator_loss(self.net(batch["image"]), batch["mask"])
        self.log("loss", loss, prog_bar=True, batch_size=batch["image"].shape[0])
        return loss

    def configure_optimizers(self):
        optimizer = torch.optim.Adam(self.net.parameters(), lr=self.lr)
        schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, CosineFactor(self.total_steps, self.final_lr_factor))
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": schedule, "interval": "step"}}
