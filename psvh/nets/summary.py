"""Print parameters and forward FLOPs of the ``paper`` and ``cpu`` presets, per net and in total.

Usage: ``python -m psvh.nets.summary [--batch 24] [--presets paper cpu]``.

The model is built from ``conf/model/<preset>.yaml`` of this repository (composed as ``model=<preset>``) and run once on the ``meta``
device under :class:`torch.utils.flop_counter.FlopCounterMode`, so nothing is computed and the table takes
seconds. FLOPs are those of the counter (2 per multiply-add; convs, transposed convs and matmuls only),
divided by the batch.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import torch
from omegaconf import DictConfig
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from psvh.compose import compose_config
from psvh.model import NETS, build_model

CONF_DIR = Path(__file__).resolve().parents[2] / "conf" / "model"
IMAGE_SIZE = 128
GRID = 32


def load_preset(name: str) -> DictConfig:
    """The composed ``model`` node of ``model=<name>`` (``conf/model/<name>.yaml``), R-Net with the full
    model's 4 input maps (the default ablation)."""
    path = CONF_DIR / f"{name}.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"no model preset {name!r}: {path} does not exist")
    return compose_config(f"model={name}").model


def example_inputs(key: str, net: nn.Module, batch: int, device: torch.device | str) -> tuple[torch.Tensor, ...]:
    """Inputs of the right shape for one net (images for V/S/P, maps + coarse logits for R)."""
    if key == "rnet":
        return (torch.rand(batch, net.in_channels, GRID, GRID, GRID, device=device),
                torch.zeros(batch, 1, GRID, GRID, GRID, device=device))
    image = torch.rand(batch, 3, IMAGE_SIZE, IMAGE_SIZE, device=device)
    if key == "pnet" and net.num_categories > 1:
        return image, torch.zeros(batch, dtype=torch.long, device=device)
    return (image,)


def forward_flops(net: nn.Module, inputs: Sequence[torch.Tensor]) -> int:
    """Total forward FLOPs of ``net(*inputs)`` as counted by ``FlopCounterMode``."""
    with FlopCounterMode(display=False) as counter, torch.no_grad():
        net(*inputs)
    return counter.get_total_flops()


def measure_preset(cfg: DictConfig, batch: int = 24) -> dict[str, tuple[int, float]]:
    """``{net: (parameters, forward GFLOPs per image)}`` for the four nets of one preset (on ``meta``)."""
    rows = {}
    with torch.device("meta"):
        model = build_model(cfg, compose_config().hull, channels_last=False)
        for key in NETS:
            net = getattr(model, key)
            params = sum(p.numel() for p in net.parameters())
            flops = forward_flops(net, example_inputs(key, net, batch, "meta"))
            rows[key] = (params, flops / batch / 1e9)
    return rows


def format_table(name: str, rows: dict[str, tuple[int, float]]) -> str:
    lines = [f"preset {name}", f"  {'net':<6}{'params (M)':>12}{'GFLOPs/img':>12}"]
    for key, (params, gflops) in rows.items():
        lines.append(f"  {key:<6}{params / 1e6:>12.3f}{gflops:>12.3f}")
    lines.append(f"  {'total':<6}{sum(p for p, _ in rows.values()) / 1e6:>12.3f}"
                 f"{sum(g for _, g in rows.values()):>12.3f}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> dict[str, dict[str, tuple[int, float]]]:
    parser = argparse.ArgumentParser(prog="python -m psvh.nets.summary", description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=24, help="batch size of the FLOP count (default 24)")
    parser.add_argument("--presets", nargs="+", default=["paper", "cpu"], help="presets in conf/model/")
    args = parser.parse_args(argv)
    results = {}
    for name in args.presets:
        results[name] = measure_preset(load_preset(name), args.batch)
        print(format_table(name, results[name]))
    if "paper" in results and "cpu" in results:
        print("cpu / paper forward FLOPs:")
        for key in NETS:
            print(f"  {key:<6}{results['cpu'][key][1] / results['paper'][key][1]:>10.2%}")
        total = sum(g for _, g in results["cpu"].values()) / sum(g for _, g in results["paper"].values())
        print(f"  {'total':<6}{total:>10.2%}")
    return results


if __name__ == "__main__":
    main()
