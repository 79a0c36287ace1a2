"""The sweep's tables: its jobs found by their run folders' config (:func:`collect`), one row per metrics block
(both means labelled), markdown + csv with the paper's numbers beside ours (:func:`write_table`); the layout of
each table in :func:`table_specs`. Column and "Mean" conventions: :mod:`psvh.ablations`."""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass
from pathlib import Path

import yaml

from psvh.ablations.figures import figures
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
# Table 1's baseline rows (psvh.evaluation.baselines; metrics.json "baselines" of the sweep's baselines job)
BASELINE_ROWS = {"Baseline: category prior": "category_prior",
                 "Baseline: image retrieval": "image_retrieval",
                 "Oracle: nearest training shape": "nearest_shape_oracle",
                 "Hull alone (pred. S, pose)": "hull_predicted",
                 "Hull alone (GT S, pose)": "hull_gt"}
MEAN_NOTE = ("Mean = mean of the per-category means (the paper's); per-sample mean (Pix2Vox's \"overall\"): "
             "{}.")
# Table 1's F-score@1 % columns (label → csv prefix): at the paper's 0.4, and at the F-score's own val-chosen threshold
FSCORE_COLUMNS = {"F@1 %": "fscore", "F@1 % (val t)": "fscore_val"}
FSCORE_NOTE = ("F@1 %: F-score at 1 % of the grid's side (Tatarchenko et al. 2019, as Pix2Vox++): 8,192 points "
               "sampled on the marching-cubes surface of the prediction at the threshold and on the GT's; a point "
               "counts where the other set has one within that distance; F = 2PR/(P + R). Mean of the per-category "
               "means, at 0.4 and at the threshold (t) that maximises the row's own val F-score; per category and "
               "per sample in table1.csv.")
# a table row, as a metrics.json block holds it: {"per_category": {name: value or None}, "mean": mean of the
# per-category means, "sample_mean": mean over samples} (a median row: "sample_stat": "sample_median", its
# "sample_mean" slot then holding the median over all samples); optionally "extra": {column label: such a block,
# with "threshold" where it was chosen} for columns after Mean (Table 1's F-score)
Row = dict


def _row(per_category: dict, mean, sample_mean) -> Row:
    return {"per_category": per_category, "mean": mean, "sample_mean": sample_mean}


def iou_row(metrics: dict, which: str, where: str = "metrics.json") -> Row:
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


def fscore_cells(metrics: dict, which: str, where: str = "metrics.json") -> dict[str, Row]:
    """Table 1's :data:`FSCORE_COLUMNS` of Stage-1 V (``which="before"``) or V⁺ (``"after"``): F-score@1 % at 0.4
    and at its own val-chosen threshold; what the metrics do not hold (written without F-score) is left out."""
    chosen = metrics.get("val_chosen", {})
    if which == "before":
        return _fscore_extra(metrics.get("before_refine", {}).get("fscore"), chosen.get("fscore_before"), where)
    return _fscore_extra(metrics["test"].get("fscore_after"), chosen.get("fscore_after"), where)


def _fscore_extra(blocks: dict | None, chosen: dict | None, where: str) -> dict[str, Row]:
    out = {}
    if blocks and "0.4" in blocks:
        out["F@1 %"] = _block_row(blocks["0.4"], where)
    if chosen:
        out["F@1 % (val t)"] = _block_row(chosen["test"], where) | {"threshold": chosen["threshold"]}
    return out


def _with_extra(row: Row, extra: dict[str, Row]) -> Row:
    return row | {"extra": extra} if extra else row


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


def _extra_cell(block: Row | None, digits: int) -> str:
    if block is None:
        return "–"
    return _fmt(block["mean"], digits) + (f" (t={block['threshold']:.1f})" if "threshold" in block else "")


def write_table(folder: Path, name: str, title: str, columns: list[str], rows: dict[str, Row],
                paper: dict[str, tuple], digits: int = 3, note: str = "", extra: dict[str, str] | None = None) -> str:
    """``name.md`` (ours, then the paper's in parentheses) and ``name.csv`` (both, machine-readable).

    columns: category names in print order; rows: label → :class:`Row`; paper: label → values in
    :data:`PAPER_COLUMNS` order + the paper's Mean. The "Mean" column is each row's ``mean`` (the mean of the
    per-category means); a footnote says so and lists each row's ``sample_mean`` (a median row's median over
    all samples, named so). The csv's ``sample_stat`` column names what its ``sample_mean`` column holds.
    extra: column label → csv prefix of columns after Mean (each row's ``extra[label]``, e.g. Table 1's F-score):
    the markdown prints their ``mean`` (and threshold), the csv ``<prefix>_<category>``, ``_mean``,
    ``_sample_mean`` and ``_threshold``; a column no row has is left out."""
    extra = {label: prefix for label, prefix in (extra or {}).items()
             if any(label in row.get("extra", {}) for row in rows.values())}
    header = ("| | " + " | ".join([*columns, "Mean", *extra]) + " |\n|---|" + "---|" * (len(columns) + 1 + len(extra))
              + "\n")
    lines = [f"**{title}** — ours (paper)\n\n", header]
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(["row", *columns, "mean", "sample_mean", "sample_stat", *(f"paper_{c}" for c in columns),
                     "paper_mean", *(f"{prefix}_{c}" for prefix in extra.values()
                                     for c in [*columns, "mean", "sample_mean", "threshold"])])
    overall = []
    for label, row in rows.items():
        values = [row["per_category"].get(c) for c in columns] + [row["mean"]]
        ref = _paper_cells(paper.get(label), columns)
        cells = [f"{_fmt(v, digits)} ({_fmt(p, digits)})" for v, p in zip(values, ref)]
        blocks = [row.get("extra", {}).get(e) for e in extra]
        cells += [_extra_cell(b, digits) for b in blocks]
        lines.append(f"| {label} | " + " | ".join(cells) + " |\n")
        stat = row.get("sample_stat", "sample_mean")
        extra_values = [v for b in blocks for v in ([None] * (len(columns) + 3) if b is None else
                        [*(b["per_category"].get(c) for c in columns), b["mean"], b["sample_mean"],
                         b.get("threshold")])]
        writer.writerow([label, *values, row["sample_mean"], stat, *ref, *extra_values])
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


def val_chosen_rows(results: dict[str, dict], baselines: dict | None) -> dict[str, Row]:
    """Table 1's rows at their val-chosen thresholds (``val_chosen`` in metrics.json), labelled with the threshold."""
    rows = {}
    for label, (a, which) in ROW_SOURCE.items():
        block = results.get(a, {}).get("val_chosen", {}).get("iou_before" if which == "before" else "iou_after")
        if block is not None:
            rows[f"{label} (t={block['threshold']:.1f})"] = _block_row(block["test"], results[a]["run_dir"])
    for label, name in BASELINE_ROWS.items():
        block = (baselines or {}).get("baselines", {}).get(name, {}).get("val_chosen")
        if block is not None:
            rows[f"{label} (t={block['threshold']:.1f})"] = _block_row(block["test"], baselines["run_dir"])
    return rows


def table1_rows(sweep: Sweep) -> tuple[dict[str, Row], str]:
    """Table 1 of a sweep: (row label → :data:`Row` with its F-score columns in ``extra``, the footnote). The
    method's rows (:data:`ROW_SOURCE`, then any other ablation by name) and, where the sweep has its baselines
    job, the :data:`BASELINE_ROWS` on the same test images."""
    results = sweep.ablations
    full = results["full"]
    protocol = full["protocol"]
    table1 = {row: _with_extra(iou_row(results[a], which, results[a]["run_dir"]),
                               fscore_cells(results[a], which, results[a]["run_dir"]))
              for row, (a, which) in ROW_SOURCE.items() if a in results}
    named = {a for a, _ in ROW_SOURCE.values()}
    table1 |= {a: _with_extra(iou_row(m, "after", m["run_dir"]), fscore_cells(m, "after", m["run_dir"]))
               for a, m in sorted(results.items()) if a not in named}
    note = (f"Shape IoU at 0.4, mean of per-image IoU per category; {protocol['test_objects']} test objects × "
            f"{protocol['views_per_model']} views, split sha256 {protocol['split_sha256_12']}, "
            f"data {protocol['dataset_root']}. Before Refine. is Stage-1 V (the coarse checkpoint). "
            "Paper: ShapeNet renderings of 3D-R2N2.")
    absent = sorted(named - set(results))
    if absent:  # a narrowed sweep, e.g. hydra.sweeper.params.ablation='full,no_hull'
        note += f" Not in this sweep (rows left out): {', '.join(absent)}."
    baselines = sweep.evaluations.get("baselines")
    if baselines is not None:  # the same test images: the rows below the method's tell recognition from reconstruction
        categories_of({"full": full, "baselines": baselines})
        where = baselines["run_dir"]
        table1 |= {label: _with_extra(_block_row(entry["iou"]["0.4"], where),
                                      _fscore_extra(entry.get("fscore"), entry.get("fscore_val_chosen"), where))
                   for label, name in BASELINE_ROWS.items() if (entry := baselines["baselines"].get(name))}
        note += (" Baselines: the category's voxel-wise mean training shape; the GT shape of the nearest training "
                 "view in stage 1's V-Net features (no GT at test time); the oracle picks the training shape of best "
                 "IoU with the GT (an upper bound of any retrieval); the PSVH layer's hull H alone.")
    return table1, note


def table_specs(sweep: Sweep) -> list[dict]:
    """The tables of a sweep, each as :func:`write_table`'s arguments (less the folder)."""
    results = sweep.ablations
    columns = categories_of(results)
    full, where = results["full"], results["full"]["run_dir"]
    table1, note = table1_rows(sweep)
    baselines = sweep.evaluations.get("baselines")
    title = "Table 1: shape IoU"
    if any("extra" in row for row in table1.values()):
        title, note = title + " and F-score@1 %", note + " " + FSCORE_NOTE
    specs = [dict(name="table1", title=title, columns=columns, rows=table1, paper=PAPER_TABLE1, note=note,
                  extra=FSCORE_COLUMNS)]
    chosen = val_chosen_rows(results, baselines)
    if chosen:
        specs.append(dict(name="table1_val_chosen", title="Table 1 at thresholds chosen on val", columns=columns,
                          rows=chosen, paper={}, note="Shape IoU on test, each row at the occupancy threshold (t) "
                          "that maximises its mean IoU on the val split (ties: 0.4); the test split never enters "
                          "the choice. Pix2Vox reports the best of 0.2–0.5; the paper and Table 1 use 0.4."))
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
        table2 = {"Clean": iou_row(full, "after", where), "Image crop.": iou_row(crop, "after", crop["run_dir"])}
        specs.append(dict(name="table2", title="Table 2: shape IoU by test background (full model)",
                          columns=columns, rows=table2, paper=PAPER_TABLE2))
    real = sweep.evaluations.get("sim_to_real")
    if real is not None:  # Before = before_refine: Stage-1 V of the coarse checkpoint, as Table 1's Before row
        rows = {"Before refine (V, stage 1)": iou_row(real, "before", real["run_dir"]),
                "After refine (V⁺)": iou_row(real, "after", real["run_dir"])}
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
