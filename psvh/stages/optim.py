"""Per-sub-net learning rates and step schedules (paper §Implementation: each sub-net its own lr, ÷10 at
given iterations), as one Adam with one parameter group per sub-net."""

from __future__ import annotations

import bisect
from collections.abc import Mapping, Sequence

import torch
from torch import nn


class MultiStepFactor:
    """lr factor at a step: gamma ** (number of milestones passed). Picklable, unlike a lambda."""

    def __init__(self, milestones: Sequence[int], gamma: float = 0.1):
        self.milestones, self.gamma = sorted(int(m) for m in milestones), float(gamma)

    def __call__(self, step: int) -> float:
        return self.gamma ** bisect.bisect_right(self.milestones, step)


def adam_per_net(nets: Mapping[str, nn.Module], lr: Mapping[str, float], milestones: Mapping[str, Sequence[int]],
                 gamma: float = 0.1, weight_decay: float = 0.0):
    """Adam over ``nets`` (name → module), lr[name] and milestones[name] per group; a step-wise LambdaLR."""
    missing = [n for n in nets if n not in lr]
    if missing:
        raise ValueError(f"no learning rate for {missing}; set training.<stage>.module.lr.<net>")
    groups = [{"params": [p for p in net.parameters() if p.requires_grad], "lr": float(lr[name]), "name": name}
              for name, net in nets.items()]
    optimizer = torch.optim.Adam([g for g in groups if g["params"]], weight_decay=weight_decay)
    factors = [MultiStepFactor(milestones.get(g["name"], ()), gamma) for g in optimizer.param_groups]
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, factors)
    return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}
