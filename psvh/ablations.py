"""``python -m psvh.ablations [overrides]`` (``make ablations``): the paper's Table 1–3 as one sweep.

1. a Hydra multirun of ``+stage=finetune`` over the five ablations (``coarse`` trains once, ``refine`` once
   per R-Net input — stage checkpoints are keyed by their config);
2. the full model on test images with natural-image backgrounds (Table 2);
3. the full model on the real R2N2 models in ``../shared/data/r2n2_real`` when present (sim-to-real);
4. tables (markdown + csv) with the paper's numbers beside ours, and Fig. 5 / Fig. 8-style plots, into
   ``outputs/ablations/<time>/`` with ``outputs/ablations/latest`` pointing at it.

Extra arguments are Hydra overrides passed to every run, e.g. ``experiment=smoke`` or ``seed=1``.
"""

from __future__ import annotations

import csv
import io
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from psvh.io import atomic_write_text

ABLATIONS = ("full", "no_hull", "gt_hull", "no_prob_maps", "no_finetune")
COLUMNS = ("car", "airplane", "chair", "couch")
PAPER_TABLE1 = {  # paper Table 1 (shape IoU at 0.4)
    "Before Refine.": (0.819, 0.537, 0.499, 0.667, 0.631),
    "After Refine.": (0.839, 0.631, 0.552, 0.698, 0.680),
    "Refine. w/o H": (0.824, 0.541, 0.505, 0.675, 0.636),
    "Refine. w. GT H": (0.869, 0.701, 0.592, 0.741, 0.726),
    "Refine. w/o 2 prob.maps": (0.840, 0.610, 0.549, 0.701, 0.675),
    "Refine. w/o end-to-end": (0.822, 0.593, 0.542, 0.677, 0.658),
}
PAPER_TABLE2 = {"Clean": (0.839, 0.631, 0.552, 0.698, 0.680), "Image crop.": (0.837, 0.617, 0.541, 0.700, 0.674)}
PAPER_TABLE3 = {"Rotation error (°)": (7.96, 4.72, 6.59, 10.41, 7.42),
                "Translation error (%)": (3.33, 2.60, 3.26, 3.41, 3.15),
                "Silhouette IoU": (0.923, 0.978, 0.954, 0.982, 0.959)}
ROW_SOURCE = {"Before Refine.": ("full", "before"), "After Refine.": ("full", "after"),
              "Refine. w/o H": ("no_hull", "after"), "Refine. w. GT H": ("gt_hull", "after"),
              "Refine. w/o 2 prob.maps": ("no_prob_maps", "after"),
              "Refine. w/o end-to-end": ("no_finetune", "after")}
REAL_R2N2 = Path(__file__).resolve().parents[2] / "shared" / "data" / "r2n2_real"


def _run(args: list[str]) -> None:
    command = [sys.executable, "-m", "psvh.run", *args]
    print("+", " ".join(command), flush=True)
    subprocess.run(command, check=True)


def _iou_row(metrics: dict, which: str) -> list[float | None]:
    block = metrics["before_refine"]["iou"] if which == "before" else metrics["test"]["iou_after"]
    at = block["0.4"]
    return [at["per_category"].get(c) for c in COLUMNS] + [at["mean"]]


def _fmt(value, digits: int = 3) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def write_table(folder: Path, name: str, title: str, rows: dict[str, list], paper: dict[str, tuple],
                digits: int = 3, note: str = "") -> str:
    """``name.md`` (ours, then the paper's in parentheses) and ``name.csv`` (both, machine-readable)."""
    header = "| | " + " | ".join(COLUMNS + ("Mean",)) + " |\n|---|" + "---|" * (len(COLUMNS) + 1) + "\n"
    lines = [f"**{title}** — ours (paper)\n\n", header]
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(["row", *COLUMNS, "mean", *(f"paper_{c}" for c in COLUMNS), "paper_mean"])
    for row, values in rows.items():
        ref = paper.get(row, (None,) * 5)
        cells = [f"{_fmt(v, digits)} ({_fmt(p, digits)})" for v, p in zip(values, ref)]
        lines.append(f"| {row} | " + " | ".join(cells) + " |\n")
        writer.writerow([row, *values, *ref])
    text = "".join(lines) + (f"\n{note}\n" if note else "")
    atomic_write_text(folder / f"{name}.md", text)
    atomic_write_text(folder / f"{name}.csv", buffer.getvalue())
    return text


def collect(sweep_dir: Path) -> dict[str, dict]:
    """metrics.json of each ablation job of a sweep folder, by ablation name."""
    found = {}
    for name in ABLATIONS:
        for path in sorted(sweep_dir.glob(f"*_{name}/metrics.json")):
            found[name] = json.loads(path.read_text()) | {"run_dir": str(path.parent)}
    missing = [a for a in ABLATIONS if a not in found]
    if missing:
        raise SystemExit(f"{sweep_dir}: no metrics.json for ablations {missing}; rerun `make ablations`")
    return found


def tables(sweep_dir: Path) -> str:
    results = collect(sweep_dir)
    out = []
    table1 = {row: _iou_row(results[a], which) for row, (a, which) in ROW_SOURCE.items()}
    protocol = results["full"]["protocol"]
    note = (f"Shape IoU at 0.4, mean of per-image IoU per category; {protocol['test_objects']} test objects × "
            f"{protocol['views_per_model']} views, split sha256 {protocol['split_sha256_12']}, "
            f"data {protocol['dataset_root']}. Paper: ShapeNet renderings of 3D-R2N2.")
    out.append(write_table(sweep_dir, "table1", "Table 1: shape IoU", table1, PAPER_TABLE1, note=note))
    full = results["full"]["test"]
    pose, sil = full["pose"], full["silhouette_iou"]
    table3 = {
        "Rotation error (°)": [pose["rotation_mean_deg_per_category"].get(c) for c in COLUMNS]
        + [pose["rotation_mean_deg"]],
        "Rotation error, median (°)": [pose["rotation_median_deg_per_category"].get(c) for c in COLUMNS]
        + [pose["rotation_median_deg"]],
        "Translation error (%)": [pose["translation_mean_pct_per_category"].get(c) for c in COLUMNS]
        + [pose["translation_mean_pct"]],
        "Silhouette IoU": [sil["per_category"].get(c) for c in COLUMNS] + [sil["mean"]],
    }
    out.append(write_table(sweep_dir, "table3", "Table 3: pose and silhouette (full model)", table3, PAPER_TABLE3,
                           digits=3, note="Paper reports means per category; the median row has no paper value."))
    images = sweep_dir / "table2_images" / "metrics.json"
    if images.is_file():
        crop = json.loads(images.read_text())
        table2 = {"Clean": _iou_row(results["full"], "after"), "Image crop.": _iou_row(crop, "after")}
        out.append(write_table(sweep_dir, "table2", "Table 2: shape IoU by test background (full model)", table2,
                               PAPER_TABLE2))
    real = sweep_dir / "sim_to_real" / "metrics.json"
    if real.is_file():
        m = json.loads(real.read_text())
        before, after = m["test"]["iou_before"]["0.4"], m["test"]["iou_after"]["0.4"]
        lines = ["**Sim-to-real**: the full model trained on the embedded data, on the real R2N2 models of "
                 f"`{m['protocol']['dataset_root']}` ({m['protocol']['test_images']} views), IoU at 0.4\n\n",
                 "| | " + " | ".join(before["per_category"]) + " | Mean |\n|---|"
                 + "---|" * (len(before["per_category"]) + 1) + "\n"]
        for label, block in (("Before refine (V)", before), ("After refine (V⁺)", after)):
            lines.append(f"| {label} | " + " | ".join(_fmt(v) for v in block["per_category"].values())
                         + f" | {_fmt(block['mean'])} |\n")
        text = "".join(lines)
        atomic_write_text(sweep_dir / "sim_to_real.md", text)
        out.append(text)
    figures(sweep_dir, results)
    return "\n".join(out)


def figures(sweep_dir: Path, results: dict[str, dict]) -> None:
    """Fig. 5 (per-image IoU before vs after refinement) and Fig. 8 (gain vs pose error, silhouette IoU,
    azimuth) from the full model's per_sample.csv."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    path = Path(results["full"]["run_dir"]) / "per_sample.csv"
    if not path.is_file():
        return
    rows = list(csv.DictReader(path.open()))
    get = lambda k: np.array([float(r[k]) for r in rows])  # noqa: E731
    before, after, cat = get("iou_before"), get("iou_after"), get("category").astype(int)
    names = results["full"]["protocol"]["categories"]
    fig, axes = plt.subplots(1, len(names), figsize=(4 * len(names), 4), squeeze=False)
    for i, name in enumerate(names):
        ax, sel = axes[0, i], cat == i
        ax.scatter(before[sel], after[sel], s=4, alpha=0.5)
        ax.plot([0, 1], [0, 1], "k--", lw=0.8)
        ax.set(title=f"{name}: {np.mean(after[sel] > before[sel]) * 100:.0f}% improved", xlabel="IoU before",
               ylabel="IoU after", xlim=(0, 1), ylim=(0, 1))
    fig.tight_layout()
    fig.savefig(sweep_dir / "iou_before_after.png", dpi=110)
    plt.close(fig)
    gain = after - before
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    for ax, key, label in zip(axes, ("rotation_error_deg", "silhouette_iou", "azimuth_deg"),
                              ("rotation error (°)", "silhouette IoU", "azimuth (°)")):
        x = get(key)
        ax.scatter(x, gain, s=4, alpha=0.4)
        edges = np.quantile(x, np.linspace(0, 1, 9))
        centers = 0.5 * (edges[1:] + edges[:-1])
        means = [gain[(x >= a) & (x <= b)].mean() if np.any((x >= a) & (x <= b)) else np.nan
                 for a, b in zip(edges[:-1], edges[1:])]
        ax.plot(centers, means, "r-o", ms=3, label="binned mean")
        ax.axhline(0, color="k", lw=0.8)
        ax.set(xlabel=label, ylabel="IoU gain from refinement")
        ax.legend()
    fig.tight_layout()
    fig.savefig(sweep_dir / "gain_vs_pose.png", dpi=110)
    plt.close(fig)


def point_latest(sweep_dir: Path) -> Path:
    latest = sweep_dir.parent / "latest"
    tmp = sweep_dir.parent / f".latest.{os.getpid()}"
    tmp.unlink(missing_ok=True)
    tmp.symlink_to(sweep_dir.name)
    os.replace(tmp, latest)
    return latest


def main(argv: list[str] | None = None) -> int:
    overrides = list(sys.argv[1:] if argv is None else argv)
    output_root = Path(os.environ.get("PSVH_OUTPUT_ROOT", "outputs"))
    sweep_dir = (output_root / "ablations" / time.strftime("%Y-%m-%d_%H-%M-%S")).resolve()
    started = time.perf_counter()
    _run(["-m", "+stage=finetune", f"ablation={','.join(ABLATIONS)}", f"hydra.sweep.dir={sweep_dir}",
          "hydra.sweep.subdir=${hydra.job.num}_${ablation.name}", *overrides])
    _run(["+stage=eval", "ablation=full", "data.test_background=images", f"hydra.run.dir={sweep_dir}/table2_images",
          *overrides])
    full = json.loads(next(p for p in sorted(sweep_dir.glob("*_full/metrics.json"))).read_text())
    if REAL_R2N2.is_dir():
        ckpts = full["checkpoints"]
        _run(["+stage=eval", "ablation=full", f"stage.ckpt={ckpts['finetune']}", f"stage.coarse_ckpt={ckpts['coarse']}",
              f"data.root={REAL_R2N2}", "data.generate=null", "data.categories=[airplane,car,chair]",
              "data.test_split=all", "data.background_prob=0", f"hydra.run.dir={sweep_dir}/sim_to_real",
              *[o for o in overrides if not o.startswith("data.")]])
    else:
        print(f"sim-to-real skipped: {REAL_R2N2} is absent")
    print(tables(sweep_dir))
    latest = point_latest(sweep_dir)
    print(f"ablations: {time.perf_counter() - started:.0f} s; tables and figures in {latest} → {sweep_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
