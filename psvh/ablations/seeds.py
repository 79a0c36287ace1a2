"""Table 1 over several seeds (``python -m psvh.ablations seeds=[0,1,2]``): every cell and every margin of the
paper's ablation as mean ± sample std over the seeds, each seed one whole sweep (its own generated data and
initialisation; ``seed=<s>`` enters every stage key, so stages are shared within a seed, never across seeds).

The margins are the differences the paper's ablation is about, computed per seed and then summarised, so their
std is the spread of the difference itself (not of its two terms):

* ``After − Before``: what refinement with the hull adds (R-Net with H over stage-1 V);
* ``GT H − After``: how far a perfect hull would go;
* ``w/o H − Before``: what R-Net adds without the hull (its extra capacity alone);
* ``After − w/o 2 prob. maps`` and ``After − w/o end-to-end``: the two design choices.

A margin is flagged when ``|mean| < 2 · std``: with this many seeds its sign is not settled. One seed has no
std (shown as "–") and flags nothing. The baseline rows (category prior, retrieval, oracle, hull alone) come
along where each seed's sweep scored them: each seed's own data, so their spread is the data's.

Sweeps run apart (``make ablations ARGS="seed=<s>"`` in other sittings or output roots) give the same table
with ``python -m psvh.ablations.join_seeds SWEEP_DIR... --out DIR`` (:mod:`~psvh.ablations.join_seeds`).
"""

from __future__ import annotations

import csv
import io
import statistics
from pathlib import Path

from psvh.ablations.tables import Sweep, categories_of, table1_rows
from psvh.io import atomic_write_text

MARGINS = {  # label → (minuend row, subtrahend row), rows of Table 1 (ROW_SOURCE)
    "After − Before": ("After Refine.", "Before Refine."),
    "GT H − After": ("Refine. w. GT H", "After Refine."),
    "w/o H − Before": ("Refine. w/o H", "Before Refine."),
    "After − w/o 2 prob. maps": ("After Refine.", "Refine. w/o 2 prob.maps"),
    "After − w/o end-to-end": ("After Refine.", "Refine. w/o end-to-end"),
}
MEAN = "Mean"  # the column of the per-category means' mean (the paper's)
FSCORE = "F@1 %"  # F-score@1 % at 0.4, mean of the per-category means (where the runs measured it)


def seed_cells(sweep: Sweep, columns: list[str]) -> dict[str, dict[str, float | None]]:
    """Table 1 of one seed's sweep (:func:`~psvh.ablations.tables.table1_rows`: the method's rows and, where the
    sweep has them, the baseline rows): row label → column (each category, then :data:`MEAN`) → IoU at 0.4, and
    :data:`FSCORE` → F-score@1 % at 0.4 where the run measured it."""
    cells = {}
    for label, row in table1_rows(sweep)[0].items():
        cells[label] = {**{c: row["per_category"].get(c) for c in columns}, MEAN: row["mean"]}
        fscore = row.get("extra", {}).get(FSCORE)
        if fscore is not None:
            cells[label][FSCORE] = fscore["mean"]
    return cells


def margin_cells(cells: dict[str, dict[str, float | None]]) -> dict[str, dict[str, float | None]]:
    """The :data:`MARGINS` of one seed's :func:`seed_cells` (a margin whose rows are absent is left out)."""
    out = {}
    for label, (a, b) in MARGINS.items():
        if a in cells and b in cells:
            out[label] = {c: None if cells[a][c] is None or cells[b].get(c) is None else cells[a][c] - cells[b][c]
                          for c in cells[a]}
    return out


def summarise(values: list[float | None]) -> tuple[float | None, float | None, int]:
    """(mean, sample std (n − 1; None below 2 values), n) of the values that are not None."""
    present = [v for v in values if v is not None]
    if not present:
        return None, None, 0
    return (statistics.fmean(present), statistics.stdev(present) if len(present) > 1 else None, len(present))


def unsettled(mean: float | None, std: float | None) -> bool:
    """A margin whose sign the seeds do not settle: ``|mean| < 2 · std``."""
    return mean is not None and std is not None and abs(mean) < 2 * std


def _cell(mean, std, digits: int = 3, flag: bool = False) -> str:
    if mean is None:
        return "–"
    spread = "–" if std is None else f"{std:.{digits}f}"
    return f"{mean:.{digits}f} ± {spread}" + (" ⚠" if flag else "")


def seeds_table(folder: Path, sweeps: dict[int, Sweep]) -> str:
    """``table1_seeds.md`` and ``table1_seeds.csv`` in ``folder`` from one sweep per seed; the markdown.

    The csv has one line per (row or margin, column) with the mean, std, number of seeds and every seed's value."""
    if not sweeps:
        raise ValueError("seeds_table needs at least one seed's sweep")
    columns = categories_of({f"seed {s}": sw.ablations["full"] for s, sw in sweeps.items()})
    per_seed = {s: seed_cells(sw, columns) for s, sw in sweeps.items()}
    per_seed_margins = {s: margin_cells(cells) for s, cells in per_seed.items()}
    seeds = sorted(sweeps)
    with_fscore = any(FSCORE in row for cells in per_seed.values() for row in cells.values())
    shown = [*columns, MEAN, *([FSCORE] if with_fscore else [])]
    header = "| | " + " | ".join(shown) + " |\n|---|" + "---|" * len(shown) + "\n"
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(["kind", "row", "column", "mean", "std", "seeds", *(f"seed_{s}" for s in seeds)])
    text = [f"**Table 1 over {len(seeds)} seed(s) ({', '.join(map(str, seeds))}): shape IoU at 0.4, "
            "mean ± std**\n\n", header]
    flagged = []
    for kind, tables in (("row", per_seed), ("margin", per_seed_margins)):
        if kind == "margin":
            text += ["\n**Margins** (per seed, then mean ± std; ⚠: |mean| < 2·std, the sign is not settled)\n\n",
                     header]
        labels = list(dict.fromkeys(label for t in tables.values() for label in t))
        for label in labels:
            cells = []
            for column in shown:
                values = [tables[s].get(label, {}).get(column) for s in seeds]
                mean, std, n = summarise(values)
                flag = kind == "margin" and unsettled(mean, std)
                if flag:
                    flagged.append(f"{label} ({column})")
                cells.append(_cell(mean, std, flag=flag))
                writer.writerow([kind, label, column, mean, std, n, *values])
            text.append(f"| {label} | " + " | ".join(cells) + " |\n")
    text.append("\nstd: sample standard deviation over the seeds (n − 1). Each seed generates its own data and "
                "initialises its own nets. Mean column: the mean of the per-category means (the paper's). "
                + (f"{FSCORE}: F-score@1 % at 0.4, the same mean (Table 1's). " if with_fscore else "")
                + (f"Not settled by these seeds: {', '.join(flagged)}." if flagged else
                   "Every margin exceeds twice its std." if len(seeds) > 1 else "One seed: no spread."))
    markdown = "".join(text) + "\n"
    atomic_write_text(folder / "table1_seeds.md", markdown)
    atomic_write_text(folder / "table1_seeds.csv", buffer.getvalue())
    return markdown

