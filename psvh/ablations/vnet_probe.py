"""``python -m psvh.ablations.vnet_probe [--name NAME] [--steps N] [overrides ...]``: V-Net alone, trained as stage 1
trains it and measured as Table 1's "before refine" (issue #15: V-Net is most of a coarse step's time, and its
IoU before refinement is the figure a cheaper schedule must keep).

A coarse stage trains V-, S- and P-Net together, but their losses, optimiser groups and learning rates are
separate, so V-Net's training does not depend on the other two: this probe trains only ``model.vnet`` with stage
1's loss (mean BCE of the 32³ occupancy), optimiser settings (Adam, ``training.coarse.module.lr.vnet``, its step
milestones scaled to ``--steps``, ``gamma``), batch and train loader of ``data``, in float32 with its weights
channels-last (as the stage), seeded by ``seed``. Then V's IoU at 0.4 on the test split (mean of the per-category
means, :class:`psvh.evaluation.metrics.VoxelIoU`, the paper's protocol), per category, and at ``--at`` steps on
the way. Its figures are close to a whole run's "before" but not equal (the stage also draws S- and P-Net's
initialisation from the same generator): compare probe rows with probe rows, of one CPU kind and seed.

One row per probe in ``DIR/vnet_probe.csv`` (a probe of the same name replaces its row) and ``DIR/vnet_probe.md``,
with the training time (evaluations excluded), V-Net's parameters and forward GFLOPs per image, the CPU. Default
``DIR``: ``<output_root>/probe``. 1,500 steps take about 7 minutes for the cpu V-Net and 11 for ``model/vnet=cpu_16cell``
on a 2-core CPU (float32).
"""

from __future__ import annotations

import sys

import torch
from hydra.utils import instantiate

from psvh.ablations.alone import probe_parser, row_basics, train_alone
from psvh.ablations.probe import append_row
from psvh.compose import compose_config, output_root
from psvh.evaluation.metrics import R2N2_VOXEL_THRESHOLD, VoxelIoU
from psvh.nets.blocks import channels_last_
from psvh.stages.losses import occupancy_bce

COLUMNS = ["name", "overrides", "steps", "train_s", "params", "gflops", "iou", "per_category", "curve", "cpu"]


def iou_on_test_split(vnet: torch.nn.Module, dm, batch_limit: int | None = None) -> tuple[float, list[float]]:
    """V's IoU at 0.4 on ``dm``'s test split: (mean of the per-category means, per-category means in the data's
    category order)."""
    metric = VoxelIoU(len(dm.category_names), [R2N2_VOXEL_THRESHOLD])
    vnet.eval()
    with torch.inference_mode():
        for i, batch in enumerate(dm.test_dataloader()):
            if batch_limit is not None and i >= batch_limit:
                break
            metric.update(torch.sigmoid(vnet(batch["image"]).float()), batch["voxels"], batch["category"])
    vnet.train()
    result = metric.compute()
    per_category = result["per_category"].reshape(len(dm.category_names))
    return float(result["mean"]), [float(v) for v in per_category]


def train_vnet(cfg, steps: int, at: list[int], batch_limit: int | None = None):
    """V-Net of ``cfg.model.vnet`` trained alone for ``steps`` steps (:func:`psvh.ablations.alone.train_alone`,
    weights channels-last as in the stage); returns the net, the set-up data module, the training time in seconds
    (evaluations excluded) and ``[(step, test IoU)]`` at the steps of ``at`` before the last."""
    torch.manual_seed(int(cfg.seed))
    dm = instantiate(cfg.data)
    dm.prepare_data()
    dm.setup()
    vnet = channels_last_(instantiate(cfg.model.vnet))
    curve: list[tuple[int, float]] = []
    pauses = [s for s in at if s != steps]

    def measure_at(step: int, loss: torch.Tensor) -> None:
        if step in pauses:
            curve.append((step, iou_on_test_split(vnet, dm, batch_limit)[0]))
            print(f"step {step}/{steps}: voxel BCE {loss.item():.4f}, test IoU {curve[-1][1]:.4f}", flush=True)

    train_s = train_alone(vnet, "vnet", cfg, dm, lambda net, batch: occupancy_bce(net(batch["image"]),
                                                                                 batch["voxels"]),
                          steps, measure_at, pause_at=pauses)
    return vnet, dm, train_s, curve


def markdown(rows: list[dict]) -> str:
    """vnet_probe.md: the rows as one table, in the order they were probed."""
    head = ("| probe | overrides | steps | train (s) | params | GFLOPs/img | test IoU@0.4 | per category "
            "| on the way (step: IoU) | CPU |")
    lines = ["# V-Net probes (python -m psvh.ablations.vnet_probe)", "",
             "V-Net trained alone (stage 1's loss and optimiser, float32); test IoU at 0.4, mean of the per-category "
             "means. Compare rows of one CPU kind, seed and step count.", "", head,
             "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        cells = [r["name"], f"`{r['overrides']}`" if r["overrides"] else "(defaults)", str(r["steps"]),
                 str(r["train_s"]), str(r["params"]), str(r["gflops"]), f"{float(r['iou']):.4f}",
                 r["per_category"], r["curve"] or "–", r.get("cpu", "")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = probe_parser("psvh.ablations.vnet_probe", __doc__, "vnet_probe",
                          "--name lr1e-3 training.coarse.module.lr.vnet=1e-3")
    parser.add_argument("--at", default="", help="also measure at these steps, comma-separated (e.g. 500,1000)")
    parser.add_argument("--test-batches", type=int, help="measure on the first N test batches only (default: all)")
    args, overrides = parser.parse_known_args(argv)
    cfg = compose_config(*overrides)
    steps = args.steps or int(cfg.training.coarse.max_steps)
    at = sorted({int(s) for s in args.at.split(",") if s.strip()})
    if any(s < 1 or s > steps for s in at):
        parser.error(f"--at {args.at}: every step must lie in 1..{steps}")
    vnet, dm, train_s, curve = train_vnet(cfg, steps, at, args.test_batches)
    iou, per_category = iou_on_test_split(vnet, dm, args.test_batches)
    new = {**row_basics(args.name, overrides, steps, train_s, vnet, cfg.model.vnet), "iou": round(iou, 4),
           "per_category": " ".join(f"{c} {v:.3f}" for c, v in zip(dm.category_names, per_category)),
           "curve": " ".join(f"{s}: {v:.4f}" for s, v in curve)}
    out = (args.out or output_root() / "probe").resolve()
    rows = append_row(out, new, columns=COLUMNS, stem="vnet_probe", render=markdown)
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
