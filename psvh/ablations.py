"""``python -m psvh.ablations [overrides]`` (``make ablations``): the paper's Table 1–3 from one declared sweep.

The jobs are config (``conf/sweep/``):

1. ``+sweep=ablations``: one Hydra multirun of ``+stage=finetune`` over every ``conf/ablation/*.yaml``
   (``hydra.sweeper.params: {ablation: glob(*)}``; ``coarse`` trains once, ``refine`` once per R-Net input —
   stage checkpoints are keyed by their config);
2. one run per ``conf/sweep/eval/*.yaml``, each an evaluation of the full model that reuses its stages:
   ``table2_images`` (Table 2, natural-image backgrounds) and ``sim_to_real`` (the real R2N2 models of
   ``../shared/data/r2n2_real`` through ``test_data``; skipped when that tree is absent);
3. tables (markdown + csv) with the paper's numbers beside ours, and Fig. 5 / Fig. 8-style plots, into
   ``outputs/ablations/<time>/`` with ``outputs/ablations/latest`` pointing at it.

Each run folder's ``config.yaml`` (the resolved config ``run_pipeline`` writes) names its role in
``sweep_job`` (``ablation``, or the evaluation's name); :func:`collect` finds the jobs by it, never by folder
names. The ablations and the evaluations are two Hydra launches, not one: the basic sweeper runs the product of
its parameters, and five ablations plus two evaluations of one of them is not a product.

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
from dataclasses import dataclass
from pathlib import Path

import yaml

from psvh.compose import CONF_DIR, output_root
from psvh.io import atomic_write_text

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
    """One ``python -m psvh.run`` launch (its own process: Lightning's DDP ranks re-run ``psvh.run``)."""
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


@dataclass
class Sweep:
    """A sweep folder's jobs, found by the role (``sweep_job``) their run folder's ``config.yaml`` names; each
    metrics dict is the job's ``metrics.json`` plus ``run_dir``."""

    ablations: dict[str, dict]    # ablation name → metrics (the +sweep=ablations jobs)
    evaluations: dict[str, dict]  # evaluation name (conf/sweep/eval/<name>.yaml) → metrics


def collect(sweep_dir: Path) -> Sweep:
    """Every job under ``sweep_dir`` (any depth, any folder name) whose resolved ``config.yaml`` names a
    ``sweep_job``: ``ablation`` jobs by their ``ablation.name``, the others by the evaluation's name."""
    sweep = Sweep({}, {})
    for path in sorted(sweep_dir.rglob("metrics.json")):
        config = path.parent / "config.yaml"
        role = (yaml.safe_load(config.read_text()) or {}).get("sweep_job") if config.is_file() else None
        if role is None:
            continue
        metrics = json.loads(path.read_text()) | {"run_dir": str(path.parent)}
        jobs, name = (sweep.ablations, metrics["ablation"]) if role == "ablation" else (sweep.evaluations, role)
        if name in jobs:
            raise SystemExit(f"{sweep_dir}: two {role} jobs named {name} ({jobs[name]['run_dir']}, {path.parent}); "
                             "one sweep folder holds one sweep")
        jobs[name] = metrics
    if "full" not in sweep.ablations:
        raise SystemExit(f"{sweep_dir}: no metrics.json of a sweep_job=ablation run of ablation=full (every table "
                         "reads it); rerun `make ablations`")
    return sweep


def table_specs(sweep: Sweep) -> list[dict]:
    """The tables of a sweep, each as :func:`write_table`'s arguments (less the folder)."""
    results = sweep.ablations
    columns = categories_of(results)
    full, where = results["full"], results["full"]["run_dir"]
    protocol = full["protocol"]
    table1 = {row: _iou_row(results[a], which, results[a]["run_dir"]) for row, (a, which) in ROW_SOURCE.items()
              if a in results}
    named = {a for a, _ in ROW_SOURCE.values()}
    table1 |= {a: _iou_row(m, "after", m["run_dir"]) for a, m in sorted(results.items()) if a not in named}
    note = (f"Shape IoU at 0.4, mean of per-image IoU per category; {protocol['test_objects']} test objects × "
            f"{protocol['views_per_model']} views, split sha256 {protocol['split_sha256_12']}, "
            f"data {protocol['dataset_root']}. Before Refine. is Stage-1 V (the coarse checkpoint). "
            "Paper: ShapeNet renderings of 3D-R2N2.")
    absent = sorted(named - set(results))
    if absent:  # a narrowed sweep, e.g. hydra.sweeper.params.ablation='full,no_hull'
        note += f" Not in this sweep (rows left out): {', '.join(absent)}."
    specs = [dict(name="table1", title="Table 1: shape IoU", columns=columns, rows=table1, paper=PAPER_TABLE1,
                  note=note)]
    pose, sil = full["test"]["pose"], full["test"]["silhouette_iou"]
    table3 = {"Rotation error (°)": _pose_row(pose, "rotation", "deg", where),
              "Rotation error, median (°)": _median_row(pose, "rotation", "deg"),
              "Translation error (%)": _pose_row(pose, "translation", "pct", where),
              "Silhouette IoU": _block_row(sil, where)}
    specs.append(dict(name="table3", title="Table 3: pose and silhouette (full model)", columns=columns,
                      rows=table3, paper=PAPER_TABLE3,
                      note="Paper reports means per category; the median row has no paper value."))
    crop = sweep.evaluations.get("table2_images")
    if crop is not None:
        categories_of({"full": full, "table2_images": crop})
        table2 = {"Clean": _iou_row(full, "after", where), "Image crop.": _iou_row(crop, "after", crop["run_dir"])}
        specs.append(dict(name="table2", title="Table 2: shape IoU by test background (full model)",
                          columns=columns, rows=table2, paper=PAPER_TABLE2))
    real = sweep.evaluations.get("sim_to_real")
    if real is not None:  # Before = before_refine: Stage-1 V of the coarse checkpoint, as Table 1's Before row
        rows = {"Before refine (V, stage 1)": _iou_row(real, "before", real["run_dir"]),
                "After refine (V⁺)": _iou_row(real, "after", real["run_dir"])}
        note = ("The full model trained on the embedded data, on the real R2N2 models of "
                f"`{real['protocol']['dataset_root']}` ({real['protocol']['test_images']} views), IoU at 0.4. "
                "The paper has no sim-to-real figures.")
        specs.append(dict(name="sim_to_real", title="Sim-to-real: shape IoU", rows=rows, paper={}, note=note,
                          columns=[c for c in columns if c in real["protocol"]["categories"]]))
    return specs


def tables(sweep_dir: Path) -> str:
    """Every table of :func:`table_specs` (markdown + csv) and the figures into ``sweep_dir``; the markdown."""
    sweep = collect(sweep_dir)
    out = [write_table(sweep_dir, **spec) for spec in table_specs(sweep)]
    figures(sweep_dir, sweep.ablations)
    return "\n".join(out)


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


def evaluation_names(conf_dir: Path = CONF_DIR) -> list[str]:
    """The extra evaluations: one per ``conf/sweep/eval/*.yaml``."""
    return sorted(p.stem for p in (conf_dir / "sweep" / "eval").glob("*.yaml"))


def evaluation_overrides(name: str, trained: list[str]) -> list[str] | None:
    """What an evaluation needs beyond its file (values derived at run time); None: skip it."""
    if name != "sim_to_real":
        return []
    real = real_categories(trained, REAL_R2N2) if REAL_R2N2.is_dir() else []
    if not real:
        print(f"sim-to-real skipped: {REAL_R2N2} is absent or holds none of {trained}")
        return None
    if real != trained[:len(real)]:
        print(f"warning: sim-to-real evaluates {real}, not a prefix of the trained {trained}: their category ids "
              "differ from training's (the P-Net's category input sees other ids)")
    return [f"test_data.root={REAL_R2N2}", f"test_data.categories=[{','.join(real)}]"]


DECLARED = ("ablation=", "stage=", "+stage=", "stage.", "+sweep", "sweep_job=", "test_data", "hydra.sweep.dir=",
            "hydra.run.dir=")


def main(argv: list[str] | None = None) -> int:
    overrides = list(sys.argv[1:] if argv is None else argv)
    declared = [o for o in overrides if o.startswith(DECLARED)]
    if declared:
        raise SystemExit(f"{declared}: the sweep declares its jobs (conf/sweep/); pass only overrides shared by "
                         "every job, e.g. experiment=smoke or seed=1")
    sweep_dir = (output_root() / "ablations" / time.strftime("%Y-%m-%d_%H-%M-%S")).resolve()
    started = time.perf_counter()
    # hydra.sweeper.* (e.g. hydra.sweeper.params.ablation='full,no_hull') narrows the ablation sweep only
    shared = [o for o in overrides if not o.startswith("hydra.sweeper.")]
    _run(["-m", "+sweep=ablations", f"hydra.sweep.dir={sweep_dir}", *overrides])
    trained = collect(sweep_dir).ablations["full"]["protocol"]["categories"]
    for name in evaluation_names():
        extra = evaluation_overrides(name, trained)
        if extra is not None:
            _run([f"+sweep/eval={name}", f"hydra.run.dir={sweep_dir / name}", *extra, *shared])
    print(tables(sweep_dir))
    latest = point_latest(sweep_dir)
    print(f"ablations: {time.perf_counter() - started:.0f} s; tables and figures in {latest} → {sweep_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
