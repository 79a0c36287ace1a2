"""``python -m psvh.ablations.probe [--name NAME] [--out DIR] [overrides ...]``: one row of the sim-to-real lever
table (issue #14 item 6).

A lever — training augmentation, another generator version, a crop shift, anything that Hydra overrides — is
tried on the short probe schedule (``conf/experiment/probe.yaml``: stage 1 only, 400 steps; about 10 minutes on a
2-core CPU), not on a whole ``make run``. Three launches of ``psvh.run`` (each its own process, as the sweep's):

1. ``+stage=coarse experiment=probe <overrides>``: trains stage 1 (or finds it by its stage key) and evaluates it
   on the embedded test split (in-domain: a lever must not cost it);
2. the same checkpoint (``+stage=eval ablation.last_stage=coarse``, found by its key) on the real R2N2 sample of
   ``../shared/data/r2n2_real`` (every view of every model, white background, as Sim-to-real in the README);
3. the same views pasted on the held-out background photos (``test_background=images``: photos training never
   used), where S-Net's silhouette is what issue #14 asks about.

Each probe appends one row to ``DIR/probe.csv`` (rewritten atomically) and rewrites ``DIR/probe.md`` from it:
V's IoU at 0.4 (mean of the per-category means; per category on the real sample), S-Net's silhouette IoU and
P-Net's median rotation error for each of the three, with the wall time of the stage-1 launch (data, training
and its embedded evaluation), the CPU and the precision. The real sample is one model per category (72 views): a
lever's row is a measurement on three objects, read beside the embedded and photo columns, never tuned for
alone. Default ``DIR``: ``<output_root>/probe``.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys
import time
from pathlib import Path

from omegaconf import OmegaConf

from psvh.ablations.driver import REAL_R2N2, _run, real_categories
from psvh.compose import output_root
from psvh.io import atomic_write_text
from psvh.precision import cpu_name

SETS = ("embedded", "real", "photos")
# one column per figure of each evaluation, then the real sample per category
FIGURES = {"iou": ("iou_before", "0.4", "mean"), "sil": ("silhouette_iou", "mean"),
           "rot_median": ("pose", "rotation_median_deg")}
COLUMNS = (["name", "overrides", "coarse_s", *[f"{s}_{f}" for s in SETS for f in FIGURES]]
           + ["real_iou_per_category", "cpu", "precision"])


def _get(block: dict, path: tuple[str, ...]):
    for key in path:
        block = block.get(key) if isinstance(block, dict) else None
    return block


def figures(metrics: dict) -> dict:
    """The probe's figures of one ``metrics.json`` (its ``test`` block): IoU of V at 0.4, silhouette IoU,
    median rotation error in degrees; None where the evaluation has no such figure."""
    test = metrics.get("test", {})
    return {name: _get(test, path) for name, path in FIGURES.items()}


def row(name: str, overrides: list[str], runs: dict[str, dict], coarse_s: float, cpu: str, precision: str) -> dict:
    """One row of probe.csv from the three runs' ``metrics.json`` (``runs``: set name → metrics)."""
    out = {"name": name, "overrides": " ".join(overrides), "coarse_s": round(coarse_s, 1)}
    for s in SETS:
        for f, value in figures(runs.get(s, {})).items():
            out[f"{s}_{f}"] = value
    per_category = _get(runs.get("real", {}), ("test", "iou_before", "0.4", "per_category")) or {}
    out["real_iou_per_category"] = " ".join(f"{c}={v}" for c, v in per_category.items())
    out.update(cpu=cpu, precision=precision)
    return out


def _fmt(value) -> str:
    if value is None or value == "":
        return "–"
    try:
        return f"{float(value):.3f}"
    except ValueError:
        return str(value)


def markdown(rows: list[dict]) -> str:
    """probe.md: the rows as one table, in the order they were probed."""
    head = ("| probe | overrides | embedded V IoU | embedded sil. | embedded rot. med. (°) | real V IoU | real sil. "
            "| real rot. med. (°) | photos V IoU | photos sil. | real V IoU per category | stage-1 launch (s) "
            "| CPU, precision |")
    lines = ["# Sim-to-real probes (python -m psvh.ablations.probe; conf/experiment/probe.yaml)", "",
             "Stage 1 only (400 steps). V IoU at 0.4, mean of per-category means; sil. = S-Net's silhouette IoU; "
             "real = the real R2N2 sample (one model per category, every view, white background); photos = the "
             "same views on held-out background photos. Compare rows of one CPU kind and seed.", "", head,
             "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        cells = [r["name"], f"`{r['overrides']}`" if r["overrides"] else "(defaults)",
                 *[_fmt(r.get(f"{s}_{f}")) for s in ("embedded",) for f in FIGURES],
                 *[_fmt(r.get(f"real_{f}")) for f in FIGURES],
                 _fmt(r.get("photos_iou")), _fmt(r.get("photos_sil")), r.get("real_iou_per_category", ""),
                 _fmt(r.get("coarse_s")).split(".")[0], f"{r.get('cpu', '')}, {r.get('precision', '')}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def append_row(out: Path, new: dict, columns=COLUMNS, stem: str = "probe", render=None) -> list[dict]:
    """Add ``new`` to ``out/<stem>.csv`` (a probe of the same name replaces its row; both files rewritten
    atomically) and rewrite ``out/<stem>.md`` with ``render(rows)`` (default :func:`markdown`)."""
    path = out / f"{stem}.csv"
    rows = list(csv.DictReader(path.open())) if path.is_file() else []
    rows = [r for r in rows if r["name"] != new["name"]] + [{k: new.get(k, "") for k in columns}]
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(columns))
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, buffer.getvalue())
    atomic_write_text(out / f"{stem}.md", (render or markdown)(rows))
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m psvh.ablations.probe", description=__doc__.split("\n\n")[0],
                                     epilog="e.g. python -m psvh.ablations.probe --name augment "
                                            "data/augment=sim_to_real")
    parser.add_argument("--name", help="the row's name (default: the overrides, or 'baseline')")
    parser.add_argument("--out", type=Path, help="folder of probe.csv / probe.md (default <output_root>/probe)")
    parser.add_argument("--real-root", type=Path, default=REAL_R2N2, help="an R2N2 tree of real models")
    args, overrides = parser.parse_known_args(argv)
    bad = [o for o in overrides if o.startswith(("+stage", "stage=", "experiment=", "test_data", "+test_data",
                                                 "hydra.run.dir"))]
    if bad:
        raise SystemExit(f"{bad}: the probe sets these itself; give only the lever's overrides")
    if not args.real_root.is_dir():
        raise SystemExit(f"{args.real_root} is absent: the probe measures on a real R2N2 tree (--real-root)")
    name = args.name or (" ".join(overrides) if overrides else "baseline")
    out = (args.out or output_root() / "probe").resolve()
    folder = out / "runs" / "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)
    common = ["experiment=probe", *overrides]

    started = time.perf_counter()
    _run(["+stage=coarse", *common, f"hydra.run.dir={folder / 'embedded'}"])
    coarse_s = time.perf_counter() - started
    runs = {"embedded": json.loads((folder / "embedded" / "metrics.json").read_text())}
    trained = list(runs["embedded"]["protocol"]["categories"])
    real = real_categories(trained, args.real_root)
    if not real:
        raise SystemExit(f"{args.real_root} holds none of the trained categories {trained}")
    real_data = [f"+test_data.root={args.real_root}", f"+test_data.categories=[{','.join(real)}]",
                 "+test_data.test_split=all", "+test_data.background_prob=0"]
    for s, extra in (("real", []), ("photos", ["+test_data.test_background=images"])):
        _run(["+stage=eval", "ablation.last_stage=coarse", *common, *real_data, *extra,
              f"hydra.run.dir={folder / s}"])
        runs[s] = json.loads((folder / s / "metrics.json").read_text())
    precision = str(OmegaConf.load(folder / "embedded" / "config.yaml").trainer.precision)
    rows = append_row(out, row(name, overrides, runs, coarse_s, cpu_name(), precision))
    print(markdown(rows))
    print(f"probe {name!r}: {time.perf_counter() - started:.0f} s → {out / 'probe.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
