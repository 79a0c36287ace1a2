"""psvh.ablations' table writer on hand-made metrics.json dicts: both means labelled, the sim-to-real Before
row from the coarse checkpoint's figures, categories from the config / the metrics files."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from psvh import ablations
from psvh.ablations import ABLATIONS, PAPER_COLUMNS


def block(per_category: dict, mean: float, sample_mean: float) -> dict:
    return {"per_category": per_category, "mean": mean, "sample_mean": sample_mean}


def metrics(categories: list[str], after: dict, before: dict | None = None, iou_before_test: dict | None = None,
            name: str = "full") -> dict:
    """A metrics.json as run_pipeline writes it; ``after``/``before`` are IoU@0.4 blocks (``before`` = the
    coarse checkpoint's, ``iou_before_test`` = the evaluated checkpoint's own V)."""
    cats = {c: 1.0 for c in categories}
    pose = {"count": {c: 1 for c in categories}}
    for err, unit in (("rotation", "deg"), ("translation", "pct")):
        pose |= {f"{err}_mean_{unit}_per_category": cats, f"{err}_median_{unit}_per_category": cats,
                 f"{err}_category_mean_{unit}": 1.0, f"{err}_sample_mean_{unit}": 1.0, f"{err}_median_{unit}": 1.0}
    out = {"ablation": name, "checkpoints": {"coarse": "/c/final.ckpt", "finetune": "/f/final.ckpt"},
           "test": {"iou_after": {"0.4": after}, "pose": pose, "silhouette_iou": block(cats, 1.0, 1.0)},
           "protocol": {"categories": categories, "test_objects": 4, "views_per_model": 1, "test_images": 4,
                        "split_sha256_12": "abc", "dataset_root": "/data"}}
    if iou_before_test is not None:
        out["test"]["iou_before"] = {"0.4": iou_before_test}
    if before is not None:
        out["before_refine"] = {"iou": {"0.4": before}}
    return out


def write_sweep(folder: Path, runs: dict[str, dict]) -> Path:
    for i, (name, m) in enumerate(runs.items()):
        (folder / f"{i}_{name}").mkdir(parents=True)
        (folder / f"{i}_{name}" / "metrics.json").write_text(json.dumps(m))
    return folder


def sweep_of(folder: Path, categories: list[str], after: dict, before: dict) -> Path:
    return write_sweep(folder, {a: metrics(categories, after, before, name=a) for a in ABLATIONS})


def table_row(text: str, label: str) -> list[str]:
    line = next(line for line in text.splitlines() if line.startswith(f"| {label} |"))
    return [cell.strip() for cell in line.strip("|").split("|")][1:]


def test_unbalanced_split_mean_column_is_category_mean_and_footnote_gives_sample_mean(tmp_path):
    # car: 3 images of IoU 0.9, chair: 1 image of IoU 0.5 → mean of the category means (0.9 + 0.5) / 2 = 0.7,
    # per-sample mean (3·0.9 + 0.5) / 4 = 0.8: they differ by 0.1
    after = block({"car": 0.9, "chair": 0.5}, 0.7, 0.8)
    before = block({"car": 0.6, "chair": 0.2}, 0.4, 0.5)   # (0.6 + 0.2) / 2; (3·0.6 + 0.2) / 4
    sweep = sweep_of(tmp_path, ["car", "chair"], after, before)
    ablations.tables(sweep)
    text = (sweep / "table1.md").read_text()
    assert "| | car | chair | Mean |" in text
    # ours (paper); the paper's Mean is over four categories, not ours: left out
    assert table_row(text, "After Refine.") == ["0.900 (0.839)", "0.500 (0.552)", "0.700 (–)"]
    assert table_row(text, "Before Refine.") == ["0.600 (0.819)", "0.200 (0.499)", "0.400 (–)"]
    assert "Mean = mean of the per-category means" in text
    assert "After Refine. 0.800" in text and "Before Refine. 0.500" in text
    rows = {r["row"]: r for r in csv.DictReader((sweep / "table1.csv").open())}
    assert float(rows["After Refine."]["mean"]) == 0.7 and float(rows["After Refine."]["sample_mean"]) == 0.8
    assert float(rows["After Refine."]["mean"]) - float(rows["After Refine."]["sample_mean"]) == pytest.approx(-0.1)


def test_one_category(tmp_path):
    sweep = sweep_of(tmp_path, ["chair"], block({"chair": 0.5}, 0.5, 0.5), block({"chair": 0.25}, 0.25, 0.25))
    ablations.tables(sweep)
    text = (sweep / "table1.md").read_text()
    assert "| | chair | Mean |" in text
    assert table_row(text, "After Refine.") == ["0.500 (0.552)", "0.500 (–)"]
    table3 = (sweep / "table3.md").read_text()
    assert table_row(table3, "Rotation error (°)") == ["1.000 (6.590)", "1.000 (–)"]


def test_default_categories_print_in_the_papers_order_and_paper_mean_shown(tmp_path, compose_psvh):
    categories = list(compose_psvh().data.categories)     # the default config's data.categories
    assert categories == list(PAPER_COLUMNS)
    values = dict(zip(categories, (0.8, 0.6, 0.5, 0.7)))
    sweep = sweep_of(tmp_path, categories, block(values, 0.65, 0.66), block(values, 0.65, 0.66))
    text = ablations.tables(sweep)
    assert "| | car | airplane | chair | couch | Mean |" in text
    assert table_row((sweep / "table1.md").read_text(), "After Refine.")[-1] == "0.650 (0.680)"
    table3 = (sweep / "table3.md").read_text()
    assert table_row(table3, "Translation error (%)")[-1] == "1.000 (3.150)"
    assert "median over all samples" in table3


def test_columns_follow_the_configs_order(tmp_path):
    sweep = sweep_of(tmp_path, ["chair", "car"], block({"car": 0.9, "chair": 0.5}, 0.7, 0.8),
                     block({"car": 0.9, "chair": 0.5}, 0.7, 0.8))
    ablations.tables(sweep)
    text = (sweep / "table1.md").read_text()
    assert "| | chair | car | Mean |" in text
    assert table_row(text, "After Refine.")[:2] == ["0.500 (0.552)", "0.900 (0.839)"]


def test_runs_on_different_categories_are_refused(tmp_path):
    after = block({"car": 0.9}, 0.9, 0.9)
    runs = {a: metrics(["car"] if a != "gt_hull" else ["car", "chair"], after, after, name=a) for a in ABLATIONS}
    with pytest.raises(SystemExit, match="different categories"):
        ablations.tables(write_sweep(tmp_path, runs))


def test_a_block_without_sample_mean_is_refused(tmp_path):
    old = {"per_category": {"car": 0.9}, "mean": 0.9}           # metrics.json written before this layout
    sweep = sweep_of(tmp_path, ["car"], old, old)
    with pytest.raises(SystemExit, match="sample_mean"):
        ablations.tables(sweep)


def test_sim_to_real_before_row_reads_the_coarse_checkpoints_figures(tmp_path):
    trained = list(PAPER_COLUMNS)
    values = dict(zip(trained, (0.8, 0.6, 0.5, 0.7)))
    sweep = sweep_of(tmp_path, trained, block(values, 0.65, 0.65), block(values, 0.65, 0.65))
    real = metrics(["car", "airplane", "chair"], after=block({"car": 0.7, "airplane": 0.4, "chair": 0.3}, 0.4667, 0.5),
                   before=block({"car": 0.6, "airplane": 0.3, "chair": 0.2}, 0.3667, 0.4),       # stage-1 V
                   iou_before_test=block({"car": 0.11, "airplane": 0.11, "chair": 0.11}, 0.11, 0.11))  # finetuned V
    (sweep / "sim_to_real").mkdir()
    (sweep / "sim_to_real" / "metrics.json").write_text(json.dumps(real))
    ablations.tables(sweep)
    text = (sweep / "sim_to_real.md").read_text()
    assert "| | car | airplane | chair | Mean |" in text
    assert table_row(text, "Before refine (V, stage 1)") == ["0.600 (–)", "0.300 (–)", "0.200 (–)", "0.367 (–)"]
    assert table_row(text, "After refine (V⁺)") == ["0.700 (–)", "0.400 (–)", "0.300 (–)", "0.467 (–)"]
    assert "0.110" not in text
    assert "After refine (V⁺) 0.500" in text


def test_sim_to_real_without_the_coarse_figures_is_refused(tmp_path):
    m = metrics(["car"], after=block({"car": 0.7}, 0.7, 0.7), iou_before_test=block({"car": 0.1}, 0.1, 0.1))
    with pytest.raises(SystemExit, match="before_refine"):
        ablations.sim_to_real_table(tmp_path, m, ["car"], tmp_path / "metrics.json")


def test_real_categories_are_the_trained_ones_the_tree_holds_in_training_order(tmp_path):
    for synset in ("02691156", "02958343", "03001627", "04530566"):   # airplane, car, chair, watercraft
        (tmp_path / "ShapeNetRendering" / synset).mkdir(parents=True)
        (tmp_path / "ShapeNetVox32" / synset).mkdir(parents=True)
    (tmp_path / "ShapeNetRendering" / "04256520").mkdir()             # couch renderings without voxels
    assert ablations.real_categories(list(PAPER_COLUMNS), tmp_path) == ["car", "airplane", "chair"]
    assert ablations.real_categories(["couch"], tmp_path) == []


def test_main_passes_the_derived_sim_to_real_categories(tmp_path, monkeypatch):
    real = tmp_path / "real"
    for synset in ("02691156", "02958343", "03001627"):
        for d in ("ShapeNetRendering", "ShapeNetVox32"):
            (real / d / synset).mkdir(parents=True)
    commands = []

    def fake_run(args):
        commands.append(args)
        sweep = next((Path(a.split("=", 1)[1]) for a in args if a.startswith("hydra.sweep.dir=")), None)
        if sweep is not None:
            after = block(dict.fromkeys(PAPER_COLUMNS, 0.5), 0.5, 0.5)
            sweep_of(sweep, list(PAPER_COLUMNS), after, after)

    monkeypatch.setattr(ablations, "_run", fake_run)
    monkeypatch.setattr(ablations, "REAL_R2N2", real)
    monkeypatch.setattr(ablations, "tables", lambda sweep_dir: "")
    monkeypatch.setenv("PSVH_OUTPUT_ROOT", str(tmp_path / "out"))
    assert ablations.main([]) == 0
    sim = commands[-1]
    assert "data.categories=[car,airplane,chair]" in sim
    assert "stage.coarse_ckpt=/c/final.ckpt" in sim
