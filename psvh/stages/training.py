"""What every training stage shares: which nets it optimises (the others frozen), one Adam group per net with
its learning rate and milestones, and the checks and logging of its losses. A stage subclass adds its loss."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from torch import Tensor

from psvh.model import NETS
from psvh.stages.module import ReconstructionModule
from psvh.stages.optim import SCHEDULES, adam_per_net


class TrainingStage(ReconstructionModule):
    """Args (besides :class:`ReconstructionModule`'s):
        lr: learning rate per optimised net (``training.<stage>.module.lr.<net>``).
        milestones: steps per net at which its lr is multiplied by ``gamma``.
        gamma: lr factor at each milestone (``schedule="step"``), or the final lr factor of ``"cosine"``.
        schedule: ``step`` (the paper's: ÷ 1/gamma at each milestone) or ``cosine`` (every net's lr decays along
            half a cosine to gamma × lr at the stage's ``max_steps``; milestones are not read).
        trains: the nets optimised, in parameter-group order (the stage file's ``trains``; None: the class's
            :attr:`default_trains`). The others are frozen: no gradients, and eval mode while training (their
            BatchNorm statistics stay those of the stage that trained them).
    """

    default_trains: tuple[str, ...] = NETS

    def __init__(self, *args, lr: Mapping[str, float], milestones: Mapping[str, Sequence[int]] | None = None,
                 gamma: float = 0.1, schedule: str = "step", trains: Sequence[str] | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        if schedule not in SCHEDULES:
            raise ValueError(f"stage '{self.stage_name}': schedule must be one of {SCHEDULES}, got {schedule!r} "
                             f"(training.<stage>.module.schedule)")
        self.lr, self.milestones, self.gamma, self.schedule = dict(lr), dict(milestones or {}), gamma, schedule
        self.trains = tuple(self.default_trains if trains is None else trains)
        unknown = [n for n in self.trains if n not in NETS]
        if unknown:
            raise ValueError(f"stage '{self.stage_name}' trains {unknown}: not nets of the model {NETS}")
        for name in self.frozen:
            getattr(self.model, name).requires_grad_(False)

    @property
    def frozen(self) -> tuple[str, ...]:
        return tuple(n for n in NETS if n not in self.trains)

    def on_train_epoch_start(self) -> None:
        for name in self.frozen:  # frozen nets stay in eval mode
            getattr(self.model, name).eval()

    def configure_optimizers(self):
        total = self.trainer.max_steps if self.schedule == "cosine" else None
        return adam_per_net({n: getattr(self.model, n) for n in self.trains}, self.lr, self.milestones, self.gamma,
                            schedule=self.schedule, total_steps=total)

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
