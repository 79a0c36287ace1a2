"""Per-sub-net learning rates and schedules (paper §Implementation: each sub-net its own lr, ÷10 at given
iterations; or a cosine decay), as one Adam with one parameter group per sub-net."""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping, Sequence

import torch
from torch import nn


class MultiStepFactor:
    """lr factor at a step: gamma ** (number of milestones passed). Picklable, unlike a lambda."""

    def __init__(self, milestones: Sequence[int], gamma: float = 0.1):
        self.milestones, self.gamma = sorted(int(m) for m in milestones), float(gamma)

    def __call__(self, step: int) -> float:
        return self.gamma ** bisect.bisect_right(self.milestones, step)


class CosineFactor:
    """lr factor at a step: from 1 at step 0 down to ``final`` at ``total_steps`` along half a cosine,
    ``final + (1 − final)·½(1 + cos(π·step/total_steps))``, then ``final``. Picklable."""

    def __init__(self, total_steps: int, final: float = 0.1):
        if total_steps < 1:
            raise ValueError(f"a cosine schedule needs total_steps ≥ 1, got {total_steps}")
        self.total_steps, self.final = int(total_steps), float(final)

    def __call__(self, step: int) -> float:
        progress = min(step, self.total_steps) / self.total_steps
        return self.final + (1 - self.final) * 0.5 * (1 + math.cos(math.pi * progress))


SCHEDULES = ("step", "cosine")


def adam_per_net(nets: Mapping[str, nn.Module], lr: Mapping[str, float], milestones: Mapping[str, Sequence[int]],
                 gamma: float = 0.1, weight_decay: float = 0.0, schedule: str = "step", total_steps: int | None = None):
    """Adam over ``nets`` (name → module), lr[name] per group, and a step-wise LambdaLR: ``schedule="step"``
    multiplies lr[name] by ``gamma`` at each of milestones[name]; ``"cosine"`` decays every group from its lr
    to ``gamma`` × lr over ``total_steps`` (:class:`CosineFactor`; milestones are not read).

    The Adam is torch's fused one where every parameter allows it (floating point, on a CPU or CUDA device):
    the same update as torch's per-tensor loops, in one kernel (a few % of a cpu-preset training step)."""
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule must be one of {SCHEDULES}, got {schedule!r}")
    missing = [n for n in nets if n not in lr]
    if missing:
        raise ValueError(f"no learning rate for {missing}; set training.<stage>.module.lr.<net>")
    groups = [{"params": [p for p in net.parameters() if p.requires_grad], "lr": float(lr[name]), "name": name}
              for name, net in nets.items()]
    groups = [g for g in groups if g["params"]]
    fused = all(p.is_floating_point() and p.device.type in ("cpu", "cuda") for g in groups for p in g["params"])
    optimizer = torch.optim.Adam(groups, weight_decay=weight_decay, fused=fused)
    if schedule == "cosine":
        if total_steps is None:
            raise ValueError("schedule='cosine' needs total_steps (the stage's max_steps)")
        factors = [CosineFactor(total_steps, gamma) for _ in optimizer.param_groups]
    else:
        factors = [MultiStepFactor(milestones.get(g["name"], ()), gamma) for g in optimizer.param_groups]
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, factors)
    return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}
