"""``python -m psvh.ablations [overrides]`` (``make ablations``): the paper's Table 1–3 as one sweep.

1. a Hydra multirun of ``+stage=finetune`` over the five ablations (``coarse`` trains once, ``refine`` once
   per R-Net input — stage checkpoints are keyed by their config);
2. the full model on test images with natural-image backgrounds (Table 2);
3. the full model on the real R2N2 models in ``../shared/data/r2n2_real`` when present (sim-to-real);
4. tables (markdown + csv) with the paper's numbers beside ours, and Fig. 5 / Fig. 8-style plots, into
   ``outputs/ablations/<time>/`` with ``outputs/ablations/latest`` pointing at it.

Columns are the categories the runs' ``metrics.json`` list (``protocol.categories``, i.e. ``data.categories``
in its order; the default config's is the paper's: car, airplane, chair, couch). Every "Mean" cell is the mean
of the per-category means (the paper's); each table's footnote gives the per-sample mean (Pix2Vox's "overall")
too, and the csv has both (``mean``, ``sample_mean``).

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
PAPER_COLUMNS = ("car", "airplane", "chair", "couch")  # the order of the paper's tuples below (then the mean)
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
MEAN_NOTE = ("Mean = mean of the per-category means (the paper's); per-sample mean (Pix2Vox's \"overall\"): "
             "{}.")
# a table row, as a metrics.json block holds it: {"per_category": {name: value or None}, "mean": mean of the
# per-category means, "sample_mean": mean over samples} (a median row: "sample_stat": "sample_median", its
# "sample_mean" slot then holding the median over all samples)
Row = dict


def _row(per_category: dict, mean, sample_mean) -> Row:
    return {"per_category": per_category, "mean": mean, "sample_mean": sample_mean}


def _run(args: list[str]) -> None:
    command = [sys.executable, "-m", "psvh.run", *args]
    print("+", " ".join(command), flush=True)
    subprocess.run(command, check=True)


def _iou_row(metrics: dict, which: str, where: str = "metrics.json") -> Row:
    """IoU at 0.4 of Stage-1 V (``which="before"``: the ``before_refine`` block, which ``run_pipeline`` measures
    with the coarse checkpoint, never the finetuned V-Net) or of V⁺ (``"after"``)."""
    if which == "before":
        if "before_refine" not in metrics:
            raise SystemExit(f"{where}: no before_refine block (Stage-1 V on test); evaluate with the coarse "
                             "checkpoint known (stage.coarse_ckpt=...)")
        block = metrics["before_refine"]["iou"]
    else:
        block = metrics["test"]["iou_after"]
    return _block_row(block["0.4"], where)


def _block_row(block: dict, where: str) -> Row:
    if "sample_mean" not in block:
        raise SystemExit(f"{where}: a block without sample_mean (written before both means were labelled); "
                         "rerun `make ablations` after deleting the stale eval-*.json / test-*.json caches "
                         "beside the checkpoints")
    return _row(block["per_category"], block["mean"], block["sample_mean"])


def _pose_row(pose: dict, name: str, unit: str, where: str) -> Row:
    """Mean per-category error of ``name`` ("rotation", unit "deg" / "translation", "pct")."""
    if f"{name}_category_mean_{unit}" not in pose:
        raise SystemExit(f"{where}: the pose block has no {name}_category_mean_{unit} (written before both means "
                         "were labelled); rerun `make ablations` after deleting the stale eval-*.json caches")
    return _row(pose[f"{name}_mean_{unit}_per_category"], pose[f"{name}_category_mean_{unit}"],
                pose[f"{name}_sample_mean_{unit}"])


def _median_row(pose: dict, name: str, unit: str) -> Row:
    """Per-category medians; "Mean" = their mean over the categories with samples (as every Mean column),
    ``sample_mean`` slot = the median over all samples (the footnote says so)."""
    per_category = pose[f"{name}_median_{unit}_per_category"]
    present = [v for v in per_category.values() if v is not None]
    row = _row(per_category, sum(present) / len(present) if present else None, pose[f"{name}_median_{unit}"])
    return row | {"sample_stat": "sample_median"}


def categories_of(results: dict[str, dict]) -> list[str]:
    """The categories (in ``data.categories`` order) that every run's metrics.json lists; they must agree."""
    named = {name: list(m["protocol"]["categories"]) for name, m in results.items()}
    first = next(iter(named.values()))
    differ = {name: c for name, c in named.items() if c != first}
    if differ:
        raise SystemExit(f"the runs were evaluated on different categories: {named}; rerun with one data config")
    return first


def _fmt(value, digits: int = 3) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def _paper_cells(ref: tuple | None, columns: list[str]) -> list:
    """The paper's values for ``columns`` + its Mean; its Mean only when ours averages the same categories."""
    if ref is None:
        return [None] * (len(columns) + 1)
    by_name = dict(zip(PAPER_COLUMNS, ref))
    mean = ref[len(PAPER_COLUMNS)] if sorted(columns) == sorted(PAPER_COLUMNS) else None
    return [by_name.get(c) for c in columns] + [mean]


def write_table(folder: Path, name: str, title: str, columns: list[str], rows: dict[str, Row],
                paper: dict[str, tuple], digits: int = 3, note: str = "") -> str:
    """``name.md`` (ours, then the paper's in parentheses) and ``name.csv`` (both, machine-readable).

    columns: category names in print order; rows: label → :class:`Row`; paper: label → values in
    :data:`PAPER_COLUMNS` order + the paper's Mean. The "Mean" column is each row's ``mean`` (the mean of the
    per-category means); a footnote says so and lists each row's ``sample_mean`` (a median row's median over
    all samples, named so). The csv's ``sample_stat`` column names what its ``sample_mean`` column holds."""
    header = "| | " + " | ".join([*columns, "Mean"]) + " |\n|---|" + "---|" * (len(columns) + 1) + "\n"
    lines = [f"**{title}** — ours (paper)\n\n", header]
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(["row", *columns, "mean", "sample_mean", "sample_stat", *(f"paper_{c}" for c in columns),
                     "paper_mean"])
    overall = []
    for label, row in rows.items():
        values = [row["per_category"].get(c) for c in columns] + [row["mean"]]
        ref = _paper_cells(paper.get(label), columns)
        cells = [f"{_fmt(v, digits)} ({_fmt(p, digits)})" for v, p in zip(values, ref)]
        lines.append(f"| {label} | " + " | ".join(cells) + " |\n")
        stat = row.get("sample_stat", "sample_mean")
        writer.writerow([label, *values, row["sample_mean"], stat, *ref])
        named = ("" if stat == "sample_mean" else
                 " (its Mean: of the per-category medians; here: median over all samples)")
        overall.append(f"{label}{named} {_fmt(row['sample_mean'], digits)}")
    footnote = MEAN_NOTE.format("; ".join(overall))
    text = "".join(lines) + f"\n{footnote}\n" + (f"\n{note}\n" if note else "")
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
    columns = categories_of(results)
    out = []
    table1 = {row: _iou_row(results[a], which, results[a]["run_dir"]) for row, (a, which) in ROW_SOURCE.items()}
    protocol = results["full"]["protocol"]
    note = (f"Shape IoU at 0.4, mean of per-image IoU per category; {protocol['test_objects']} test objects × "
            f"{protocol['views_per_model']} views, split sha256 {protocol['split_sha256_12']}, "
            f"data {protocol['dataset_root']}. Before Refine. is Stage-1 V (the coarse checkpoint). "
            "Paper: ShapeNet renderings of 3D-R2N2.")
    out.append(write_table(sweep_dir, "table1", "Table 1: shape IoU", columns, table1, PAPER_TABLE1, note=note))
    full, where = results["full"]["test"], results["full"]["run_dir"]
    pose, sil = full["pose"], full["silhouette_iou"]
    table3 = {"Rotation error (°)": _pose_row(pose, "rotation", "deg", where),
              "Rotation error, median (°)": _median_row(pose, "rotation", "deg"),
              "Translation error (%)": _pose_row(pose, "translation", "pct", where),
              "Silhouette IoU": _block_row(sil, where)}
    out.append(write_table(sweep_dir, "table3", "Table 3: pose and silhouette (full model)", columns, table3,
                           PAPER_TABLE3, digits=3,
                           note="Paper reports means per category; the median row has no paper value."))
    images = sweep_dir / "table2_images" / "metrics.json"
    if images.is_file():
        crop = json.loads(images.read_text())
        categories_of({"full": results["full"], "table2_images": crop})
        table2 = {"Clean": _iou_row(results["full"], "after", where),
                  "Image crop.": _iou_row(crop, "after", images)}
        out.append(write_table(sweep_dir, "table2", "Table 2: shape IoU by test background (full model)", columns,
                               table2, PAPER_TABLE2))
    real = sweep_dir / "sim_to_real" / "metrics.json"
    if real.is_file():
        out.append(sim_to_real_table(sweep_dir, json.loads(real.read_text()), columns, real))
    figures(sweep_dir, results)
    return "\n".join(out)


def sim_to_real_table(sweep_dir: Path, m: dict, trained: list[str], where: Path) -> str:
    """sim_to_real.md/.csv: Stage-1 V (``before_refine``: the coarse checkpoint, as Table 1's Before row) and
    V⁺ of the full model on the real R2N2 models, columns in the training order of ``trained``."""
    columns = [c for c in trained if c in m["protocol"]["categories"]]
    rows = {"Before refine (V, stage 1)": _iou_row(m, "before", where),
            "After refine (V⁺)": _iou_row(m, "after", where)}
    note = ("The full model trained on the embedded data, on the real R2N2 models of "
            f"`{m['protocol']['dataset_root']}` ({m['protocol']['test_images']} views), IoU at 0.4. The paper has "
            "no sim-to-real figures.")
    return write_table(sweep_dir, "sim_to_real", "Sim-to-real: shape IoU", columns, rows, {}, note=note)


def real_categories(trained: list[str], root: Path = REAL_R2N2) -> list[str]:
    """The trained categories (in their order) whose synset folder ``root`` holds in both R2N2 folders."""
    from psvh.data.r2n2 import CATEGORY_TO_SYNSET, RENDERING_DIR, VOXEL_DIR

    return [c for c in trained if all((root / d / CATEGORY_TO_SYNSET.get(c, c)).is_dir()
                                      for d in (RENDERING_DIR, VOXEL_DIR))]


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
    real = real_categories(full["protocol"]["categories"]) if REAL_R2N2.is_dir() else []
    if real and real != full["protocol"]["categories"][:len(real)]:
        print(f"warning: sim-to-real evaluates {real}, not a prefix of the trained {full['protocol']['categories']}: "
              "their category ids differ from training's (the P-Net's category input sees other ids)")
    if real:  # stage.coarse_ckpt: its V is the sim-to-real "Before refine" row (metrics["before_refine"])
        ckpts = full["checkpoints"]
        _run(["+stage=eval", "ablation=full", f"stage.ckpt={ckpts['finetune']}", f"stage.coarse_ckpt={ckpts['coarse']}",
              f"data.root={REAL_R2N2}", "data.generate=null", f"data.categories=[{','.join(real)}]",
              "data.test_split=all", "data.background_prob=0", f"hydra.run.dir={sweep_dir}/sim_to_real",
              *[o for o in overrides if not o.startswith("data.")]])
    else:
        print(f"sim-to-real skipped: {REAL_R2N2} is absent or holds none of {full['protocol']['categories']}")
    print(tables(sweep_dir))
    latest = point_latest(sweep_dir)
    print(f"ablations: {time.perf_counter() - started:.0f} s; tables and figures in {latest} → {sweep_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
