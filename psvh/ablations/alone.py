"""One sub-net trained alone as stage 1 trains it: the loop behind the single-net probes
(:mod:`psvh.ablations.snet_probe`, :mod:`psvh.ablations.vnet_probe`).

Stage 1's three nets have separate losses and optimiser groups (:class:`psvh.stages.CoarseStage`), so one of them
can be trained without the others: Adam at ``training.coarse.module.lr.<net>`` with the stage's schedule
(:func:`psvh.stages.optim.adam_per_net`: its step milestones scaled to the probe's length, or a cosine over it),
on the train loader of the data module (its batch, augmentation and backgrounds), in
float32. What is measured, and when, is the caller's; :func:`row_basics` gives the columns every such probe's row
shares.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Iterable
from pathlib import Path

import torch
from hydra.utils import instantiate

from psvh.nets.summary import forward_flops
from psvh.precision import cpu_name
from psvh.stages.optim import adam_per_net


def train_alone(net: torch.nn.Module, net_name: str, cfg, dm, loss_of: Callable[[torch.nn.Module, dict], torch.Tensor],
                steps: int, on_step: Callable[[int, torch.Tensor], None] | None = None,
                pause_at: Iterable[int] = ()) -> float:
    """Train ``net`` (``cfg.model.<net_name>``, already built) for ``steps`` steps on ``dm``'s train loader
    (``dm`` set up) with ``loss_of(net, batch)``; ``on_step(step, loss)`` after every step. Returns the training
    time in seconds, without the time ``on_step`` spends at the steps in ``pause_at`` (where it measures)."""
    module = cfg.training.coarse.module
    scale = steps / int(cfg.training.coarse.max_steps)
    milestones = {net_name: [round(m * scale) for m in module.get("milestones", {}).get(net_name, ())]}
    optim = adam_per_net({net_name: net}, {net_name: float(module.lr[net_name])}, milestones, float(module.gamma),
                         schedule=module.get("schedule", "step"), total_steps=steps)
    optimiser, schedule = optim["optimizer"], optim["lr_scheduler"]["scheduler"]
    pauses = set(pause_at)
    loader, epoch, step, paused = dm.train_dataloader(), 0, 0, 0.0
    net.train()
    started = time.perf_counter()
    while step < steps:
        loader.sampler.set_epoch(epoch)
        for batch in loader:
            loss = loss_of(net, batch)
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            schedule.step()
            step += 1
            if on_step is not None:
                pause = time.perf_counter()
                on_step(step, loss.detach())
                if step in pauses:
                    paused += time.perf_counter() - pause
            if step == steps:
                break
        epoch += 1
    return time.perf_counter() - started - paused


def row_basics(name: str | None, overrides: list[str], steps: int, train_s: float, net: torch.nn.Module,
               net_cfg) -> dict:
    """The columns a single-net probe row shares: its name (default: the overrides, or "baseline"), overrides,
    steps, training seconds, the net's parameters and forward GFLOPs per 128² image (``net_cfg`` built on the
    meta device, so nothing is computed), and the CPU."""
    with torch.device("meta"):
        meta = instantiate(net_cfg)
    return {"name": name or (" ".join(overrides) if overrides else "baseline"), "overrides": " ".join(overrides),
            "steps": steps, "train_s": round(train_s), "params": sum(p.numel() for p in net.parameters()),
            "gflops": round(forward_flops(meta, [torch.zeros(1, 3, 128, 128, device="meta")]) / 1e9, 3),
            "cpu": cpu_name()}


def probe_parser(module: str, doc: str, stem: str, example: str) -> argparse.ArgumentParser:
    """The command line every single-net probe shares: ``--name``, ``--steps``, ``--out`` (the probe adds its own;
    config overrides are the unknown arguments)."""
    parser = argparse.ArgumentParser(prog=f"python -m {module}", description=doc.split("\n\n")[0],
                                     epilog=f"e.g. python -m {module} {example}")
    parser.add_argument("--name", help="the row's name (default: the overrides, or 'baseline')")
    parser.add_argument("--steps", type=int, help="training steps (default: training.coarse.max_steps)")
    parser.add_argument("--out", type=Path, help=f"folder of {stem}.csv / .md (default <output_root>/probe)")
    return parser
