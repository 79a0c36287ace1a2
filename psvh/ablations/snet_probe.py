"""``python -m psvh.ablations.snet_probe [--name NAME] [--steps N] [overrides ...]``: S-Net alone, trained on the
configured data and measured by background (issue #14: S-Net on photos is the sim-to-real bottleneck).

The stage-1 probe (:mod:`psvh.ablations.probe`) trains V-, S- and P-Net together, so its time goes to V-Net; this
one trains only ``model.snet`` with stage 1's loss (mean BCE of the silhouette), optimiser settings (Adam,
``training.coarse.module.lr.snet``, its step milestones scaled to ``--steps``, ``gamma``) and batch, on the train
loader of ``data`` (augmentation and training backgrounds included), in float32, seeded by ``seed``. Then S-Net's
silhouette IoU (probabilities > 0.5 against alpha > 127, mean over images) on:

- ``emb_white``, ``emb_train``, ``emb_heldout``: up to ``--images`` views of the embedded test split on white, on
  crops of the training photo pool, and on the held-out photos (a fixed background per view); ``emb_train`` below
  ``emb_white`` says S-Net cannot yet separate objects from the backgrounds it was *trained* on (capacity or
  training), ``emb_heldout`` below ``emb_train`` that it does not generalise to other photos;
- ``real_white``, ``real_heldout``: every view of the real R2N2 sample (``--real-root``), on white and on the held-out
  photos, as the sim-to-real evaluation's ``test_background=images``.

One row per probe in ``DIR/snet_probe.csv`` (a probe of the same name replaces its row) and ``DIR/snet_probe.md``,
with the training time, S-Net's parameters and forward GFLOPs per image, the CPU. Default ``DIR``:
``<output_root>/probe``. 1,500 steps take about 4 minutes for the cpu S-Net on 2 cores.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import torch
from hydra.utils import instantiate

from psvh.ablations.alone import probe_parser, row_basics, train_alone
from psvh.ablations.driver import REAL_R2N2, real_categories
from psvh.ablations.probe import append_row
from psvh.compose import compose_config, output_root
from psvh.data.backgrounds import load_backgrounds
from psvh.data.dataset import R2N2Views
from psvh.stages.losses import occupancy_bce

SETS = ("emb_white", "emb_train", "emb_heldout", "real_white", "real_heldout")
COLUMNS = ["name", "overrides", "steps", "train_s", "params", "gflops", *SETS, "cpu"]


def silhouette_iou(snet: torch.nn.Module, views: R2N2Views, items: np.ndarray, batch: int = 32) -> float:
    """Mean over ``items`` of the IoU between ``snet``'s silhouette (probability > 0.5) and the item's."""
    ious = []
    snet.eval()
    with torch.inference_mode():
        for start in range(0, len(items), batch):
            chunk = [views[int(i)] for i in items[start:start + batch]]
            pred = torch.sigmoid(snet(torch.stack([c["image"] for c in chunk])).float()) > 0.5
            gt = torch.stack([c["silhouette"] for c in chunk]) > 0.5
            inter, union = (pred & gt).sum((1, 2, 3)), (pred | gt).sum((1, 2, 3))
            ious += (inter / union.clamp(min=1)).tolist()
    return float(np.mean(ious))


def on_backgrounds(views: R2N2Views, photos: list[np.ndarray] | None, seed: int) -> R2N2Views:
    """``views`` (evaluation items) on white (``photos`` None) or on a fixed crop of ``photos`` per item."""
    return R2N2Views(views.index, views.image_size, background_prob=0.0 if photos is None else 1.0,
                     backgrounds=photos, seed=seed, deterministic=True)


def train_snet(cfg, steps: int) -> tuple[torch.nn.Module, object, float]:
    """S-Net of ``cfg.model.snet`` trained alone for ``steps`` steps on ``cfg.data``'s train loader
    (:func:`psvh.ablations.alone.train_alone`); returns the net, the set-up data module and the training time in
    seconds."""
    torch.manual_seed(int(cfg.seed))
    dm = instantiate(cfg.data)
    dm.setup()
    snet = instantiate(cfg.model.snet)
    started = time.perf_counter()

    def report(step: int, loss: torch.Tensor) -> None:
        if step % 250 == 0:
            print(f"step {step}/{steps}: silhouette BCE {loss.item():.4f} ({time.perf_counter() - started:.0f} s)",
                  flush=True)

    train_s = train_alone(snet, "snet", cfg, dm, lambda net, batch: occupancy_bce(net(batch["image"]),
                                                                                 batch["silhouette"]), steps, report)
    return snet, dm, train_s


def measure(snet: torch.nn.Module, dm, real_root: Path | None, images: int, seed: int) -> dict[str, float]:
    """The probe's five silhouette IoUs (module docstring); the real ones are absent without ``real_root``."""
    from psvh.data.datamodule import R2N2DataModule

    pools = {p: load_backgrounds(dm.backgrounds_dir, pool=p) for p in ("train", "heldout")}
    test = dm.datasets["test"]
    items = np.random.default_rng(seed).permutation(len(test))[:images]
    out = {"emb_white": silhouette_iou(snet, on_backgrounds(test, None, seed), items),
           "emb_train": silhouette_iou(snet, on_backgrounds(test, pools["train"], seed), items),
           "emb_heldout": silhouette_iou(snet, on_backgrounds(test, pools["heldout"], seed), items)}
    categories = real_categories(dm.category_names, real_root) if real_root is not None else []
    if categories:
        real = R2N2DataModule(root=str(real_root), categories=categories, generate=None, background_prob=0.0,
                              num_workers=0, test_split="all")
        real.setup()
        views, every = real.datasets["test"], np.arange(len(real.datasets["test"]))
        out["real_white"] = silhouette_iou(snet, on_backgrounds(views, None, seed), every)
        out["real_heldout"] = silhouette_iou(snet, on_backgrounds(views, pools["heldout"], seed), every)
    return out


def markdown(rows: list[dict]) -> str:
    """snet_probe.md: the rows as one table, in the order they were probed."""
    head = ("| probe | overrides | steps | train (s) | params | GFLOPs/img | embedded white | embedded train photos "
            "| embedded held-out photos | real white | real held-out photos | CPU |")
    lines = ["# S-Net probes (python -m psvh.ablations.snet_probe)", "",
             "S-Net trained alone (stage 1's loss and optimiser, float32); silhouette IoU at 0.5 by background. "
             "Compare rows of one CPU kind, seed and step count.", "", head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        cells = [r["name"], f"`{r['overrides']}`" if r["overrides"] else "(defaults)", str(r["steps"]),
                 str(r["train_s"]), str(r["params"]), str(r["gflops"]),
                 *[f"{float(r[s]):.3f}" if r.get(s) not in (None, "") else "–" for s in SETS], r.get("cpu", "")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = probe_parser("psvh.ablations.snet_probe", __doc__, "snet_probe", "--name deep model/snet=cpu_deep")
    parser.add_argument("--images", type=int, default=200, help="embedded test views measured (default 200)")
    parser.add_argument("--real-root", type=Path, default=REAL_R2N2, help="an R2N2 tree of real models")
    args, overrides = parser.parse_known_args(argv)
    cfg = compose_config(*overrides)
    steps = args.steps or int(cfg.training.coarse.max_steps)
    snet, dm, train_s = train_snet(cfg, steps)
    real_root = args.real_root if args.real_root.is_dir() else None
    if real_root is None:
        print(f"{args.real_root} is absent: measuring the embedded test split only", flush=True)
    figures = measure(snet, dm, real_root, args.images, int(cfg.seed))
    new = {**row_basics(args.name, overrides, steps, train_s, snet, cfg.model.snet),
           **{k: round(v, 4) for k, v in figures.items()}}
    out = (args.out or output_root() / "probe").resolve()
    rows = append_row(out, new, columns=COLUMNS, stem="snet_probe", render=markdown)
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
