"""psvh.ablations: the table writer on hand-made run folders (both means labelled, the sim-to-real Before row
from the coarse checkpoint's figures, categories from the config / the metrics files), jobs found by their
config whatever their folders are named, the declared sweep (conf/sweep/) composed, one smoke sweep, and Table 1
over seeds (mean ± std of cells and margins, by hand)."""

from __future__ import annotations

import csv
import json
import logging
import math
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from psvh import ablations
from psvh.ablations import CONF_DIR, PAPER_COLUMNS, ROW_SOURCE, driver, join_seeds

ABLATIONS = tuple(dict.fromkeys(a for a, _ in ROW_SOURCE.values()))   # the paper's rows' ablations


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


def write_job(folder: Path, m: dict, sweep_job: str = "ablation") -> Path:
    """A run folder as run_pipeline leaves it: metrics.json and the resolved config.yaml (its role)."""
    folder.mkdir(parents=True)
    (folder / "metrics.json").write_text(json.dumps(m))
    (folder / "config.yaml").write_text(yaml.safe_dump({"sweep_job": sweep_job, "ablation": {"name": m["ablation"]}}))
    return folder


def write_sweep(folder: Path, runs: dict[str, dict]) -> Path:
    """One run folder per job, named ``job<i>`` (no name the table builder could read a role from)."""
    for i, m in enumerate(runs.values()):
        write_job(folder / f"job{i}", m)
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
    write_job(sweep / "x", real, sweep_job="sim_to_real")
    ablations.tables(sweep)
    text = (sweep / "sim_to_real.md").read_text()
    assert "| | car | airplane | chair | Mean |" in text
    assert table_row(text, "Before refine (V, stage 1)") == ["0.600 (–)", "0.300 (–)", "0.200 (–)", "0.367 (–)"]
    assert table_row(text, "After refine (V⁺)") == ["0.700 (–)", "0.400 (–)", "0.300 (–)", "0.467 (–)"]
    assert "0.110" not in text
    assert "After refine (V⁺) 0.500" in text
    assert (sweep / "sim_to_real.csv").is_file()


def test_sim_to_real_without_the_coarse_figures_is_refused(tmp_path):
    after = block({"car": 0.7}, 0.7, 0.7)
    sweep = sweep_of(tmp_path, ["car"], after, after)
    write_job(sweep / "real", metrics(["car"], after=after, iou_before_test=block({"car": 0.1}, 0.1, 0.1)),
              sweep_job="sim_to_real")
    with pytest.raises(SystemExit, match="before_refine"):
        ablations.tables(sweep)


def test_jobs_are_found_by_their_config_whatever_their_folders_are_named(tmp_path):
    # folder names that lie (full's metrics in "0_no_hull"), nest, or say nothing: only config.yaml counts
    cats = ["car"]
    names = {"full": "0_no_hull", "no_hull": "a/b/c", "gt_hull": "table2_images", "no_prob_maps": "sim_to_real",
             "no_finetune": "zz"}
    for i, (a, folder) in enumerate(names.items()):
        after = block({"car": i / 10}, i / 10, i / 10)
        write_job(tmp_path / folder, metrics(cats, after, block({"car": 0.5}, 0.5, 0.5), name=a))
    crop = metrics(cats, block({"car": 0.05}, 0.05, 0.05), name="full")
    write_job(tmp_path / "1_full", crop, sweep_job="table2_images")
    write_job(tmp_path / "no_role", metrics(cats, block({"car": 0.99}, 0.99, 0.99), name="full"), sweep_job=None)
    sweep = ablations.collect(tmp_path)
    assert sorted(sweep.ablations) == sorted(names) and list(sweep.evaluations) == ["table2_images"]
    assert sweep.ablations["full"]["run_dir"] == str(tmp_path / "0_no_hull")
    ablations.tables(tmp_path)
    table1 = (tmp_path / "table1.md").read_text()
    assert table_row(table1, "After Refine.")[0] == "0.000 (0.839)"            # full: job 0
    assert table_row(table1, "Refine. w/o H")[0] == "0.100 (0.824)"            # no_hull, under a/b/c
    assert table_row((tmp_path / "table2.md").read_text(), "Image crop.")[0] == "0.050 (0.837)"
    assert not (tmp_path / "sim_to_real.md").exists() and "0.990" not in table1


def test_baseline_rows_and_the_val_chosen_table(tmp_path):
    cats = ["car", "chair"]
    b = lambda car, chair: block({"car": car, "chair": chair}, (car + chair) / 2, (car + chair) / 2)  # noqa: E731
    sweep = sweep_of(tmp_path, cats, b(0.8, 0.6), b(0.7, 0.5))
    chosen = {"iou_after": {"threshold": 0.3, "val_mean": 0.9, "test": b(0.85, 0.65)},
              "iou_before": {"threshold": 0.5, "val_mean": 0.8, "test": b(0.75, 0.55)}}
    full = json.loads((sweep / "job0" / "metrics.json").read_text()) | {"val_chosen": chosen}
    (sweep / "job0" / "metrics.json").write_text(json.dumps(full))
    base = metrics(cats, b(0.8, 0.6)) | {"baselines": {
        "category_prior": {"iou": {"0.4": b(0.6, 0.3)}, "val_chosen": {"threshold": 0.2, "val_mean": 0.5,
                                                                       "test": b(0.62, 0.32)}},
        "nearest_shape_oracle": {"iou": {"0.4": b(0.9, 0.7)}}}}
    write_job(sweep / "baselines", base, sweep_job="baselines")
    ablations.tables(sweep)
    table1 = (sweep / "table1.md").read_text()
    assert table_row(table1, "Baseline: category prior")[:3] == ["0.600 (–)", "0.300 (–)", "0.450 (–)"]
    assert table_row(table1, "Oracle: nearest training shape")[2] == "0.800 (–)"
    assert "| Baseline: image retrieval |" not in table1  # not in this job's metrics: no row
    chosen_md = (sweep / "table1_val_chosen.md").read_text()
    assert table_row(chosen_md, "After Refine. (t=0.3)")[:3] == ["0.850 (–)", "0.650 (–)", "0.750 (–)"]
    assert table_row(chosen_md, "Before Refine. (t=0.5)")[2] == "0.650 (–)"
    assert table_row(chosen_md, "Baseline: category prior (t=0.2)")[2] == "0.470 (–)"


def test_fscore_columns_beside_iou_for_method_and_baseline_rows(tmp_path):
    """F@1 % at 0.4 and at the F-score's own val-chosen threshold, for the rows whose metrics hold them ("–" for the
    others); the IoU cells are those of the same sweep without F-score; the csv holds every F-score value."""
    cats = ["car", "chair"]
    b = lambda car, chair: block({"car": car, "chair": chair}, (car + chair) / 2, (car + chair) / 2 + 0.01)  # noqa
    plain = sweep_of(tmp_path / "plain", cats, b(0.8, 0.6), b(0.7, 0.5))
    sweep = sweep_of(tmp_path / "f", cats, b(0.8, 0.6), b(0.7, 0.5))
    full = json.loads((sweep / "job0" / "metrics.json").read_text())
    full["test"]["fscore_after"] = {"0.4": b(0.5, 0.3)}
    full["before_refine"]["fscore"] = {"0.4": b(0.4, 0.2)}
    full["val_chosen"] = {"fscore_after": {"threshold": 0.3, "val_mean": 0.6, "test": b(0.55, 0.35)}}
    (sweep / "job0" / "metrics.json").write_text(json.dumps(full))
    base = metrics(cats, b(0.8, 0.6)) | {"baselines": {
        "category_prior": {"iou": {"0.4": b(0.6, 0.3)}, "fscore": {"0.4": b(0.2, 0.1)},
                           "fscore_val_chosen": {"threshold": 0.2, "val_mean": 0.3, "test": b(0.25, 0.15)}},
        "nearest_shape_oracle": {"iou": {"0.4": b(0.9, 0.7)}}}}
    for folder in (plain, sweep):
        write_job(folder / "baselines", base if folder == sweep else metrics(cats, b(0.8, 0.6)) | {
            "baselines": {k: {"iou": v["iou"]} for k, v in base["baselines"].items()}}, sweep_job="baselines")
        ablations.tables(folder)
    table1, without = (sweep / "table1.md").read_text(), (plain / "table1.md").read_text()
    assert "**Table 1: shape IoU and F-score@1 %**" in table1 and "| Mean | F@1 % | F@1 % (val t) |" in table1
    assert "F@1 %" not in without
    assert table_row(table1, "After Refine.")[3:] == ["0.400", "0.450 (t=0.3)"]
    assert table_row(table1, "Before Refine.")[3:] == ["0.300", "–"]
    assert table_row(table1, "Refine. w/o H")[3:] == ["–", "–"]            # its metrics hold no F-score
    assert table_row(table1, "Baseline: category prior")[3:] == ["0.150", "0.200 (t=0.2)"]
    assert table_row(table1, "Oracle: nearest training shape")[3:] == ["–", "–"]
    for label in ("After Refine.", "Before Refine.", "Refine. w/o H", "Baseline: category prior"):
        assert table_row(table1, label)[:3] == table_row(without, label)
    assert "1 % of the grid's side" in table1 and "marching-cubes surface" in table1
    rows = {r["row"]: r for r in csv.DictReader((sweep / "table1.csv").open())}
    after = rows["After Refine."]
    assert (float(after["fscore_car"]), float(after["fscore_chair"]), float(after["fscore_mean"])) == (0.5, 0.3, 0.4)
    assert float(after["fscore_sample_mean"]) == pytest.approx(0.41) and after["fscore_threshold"] == ""
    assert float(after["fscore_val_threshold"]) == 0.3 and float(after["fscore_val_chair"]) == 0.35
    assert rows["Refine. w/o H"]["fscore_mean"] == "" and float(rows["After Refine."]["mean"]) == 0.7


def test_two_jobs_of_one_role_are_refused(tmp_path):
    after = block({"car": 0.5}, 0.5, 0.5)
    sweep = sweep_of(tmp_path, ["car"], after, after)
    write_job(sweep / "again", metrics(["car"], after, after, name="no_hull"))
    with pytest.raises(SystemExit, match="two ablation jobs named no_hull"):
        ablations.collect(sweep)


def test_an_ablation_without_a_paper_row_gets_its_own_row(tmp_path):
    after = block({"car": 0.5}, 0.5, 0.5)
    sweep = sweep_of(tmp_path, ["car"], after, after)
    write_job(sweep / "mine", metrics(["car"], block({"car": 0.25}, 0.25, 0.25), after, name="wide_rnet"))
    ablations.tables(sweep)
    assert table_row((sweep / "table1.md").read_text(), "wide_rnet") == ["0.250 (–)", "0.250 (–)"]


def test_a_sweep_without_full_is_refused(tmp_path):
    after = block({"car": 0.5}, 0.5, 0.5)
    write_job(tmp_path / "job", metrics(["car"], after, after, name="no_hull"))
    with pytest.raises(SystemExit, match="ablation=full"):
        ablations.collect(tmp_path)


def test_real_categories_are_the_trained_ones_the_tree_holds_in_training_order(tmp_path):
    for synset in ("02691156", "02958343", "03001627", "04530566"):   # airplane, car, chair, watercraft
        (tmp_path / "ShapeNetRendering" / synset).mkdir(parents=True)
        (tmp_path / "ShapeNetVox32" / synset).mkdir(parents=True)
    (tmp_path / "ShapeNetRendering" / "04256520").mkdir()             # couch renderings without voxels
    assert ablations.real_categories(list(PAPER_COLUMNS), tmp_path) == ["car", "airplane", "chair"]
    assert ablations.real_categories(["couch"], tmp_path) == []


def test_sim_to_real_gets_the_real_root_and_the_derived_categories(tmp_path, monkeypatch):
    for synset in ("02691156", "02958343", "03001627"):
        for d in ("ShapeNetRendering", "ShapeNetVox32"):
            (tmp_path / d / synset).mkdir(parents=True)
    monkeypatch.setattr(driver, "REAL_R2N2", tmp_path)
    assert ablations.evaluation_overrides("sim_to_real", list(PAPER_COLUMNS)) == [
        f"test_data.root={tmp_path}", "test_data.categories=[car,airplane,chair]"]
    assert ablations.evaluation_overrides("sim_to_real", ["couch"]) is None      # nothing to evaluate: skipped
    assert ablations.evaluation_overrides("table2_images", ["couch"]) == []


@pytest.mark.parametrize("override", ["ablation=full", "+stage=eval", "hydra.sweep.dir=/x"])
def test_overrides_that_the_sweep_declares_are_refused(override):
    with pytest.raises(SystemExit, match="the sweep declares its jobs"):
        ablations.main([override])


def test_python_m_psvh_ablations_runs_the_driver():
    """``python -m psvh.ablations`` (``make ablations``) is the package's ``__main__``: it reaches ``main``, which
    refuses a declared override before launching anything (about 1 s: no torch import)."""
    done = subprocess.run([sys.executable, "-m", "psvh.ablations", "ablation=full"], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 1 and "the sweep declares its jobs" in done.stderr


# ------------------------------------------------------------------ the declared sweep (conf/sweep/)
def sweep_jobs(conf_dir: Path, *overrides: str) -> list[list[str]]:
    """The job overrides Hydra's basic sweeper makes of ``-m +sweep=ablations`` in ``conf_dir``."""
    from hydra import compose, initialize_config_dir
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser

    with initialize_config_dir(config_dir=str(conf_dir), version_base="1.3"):
        cfg = compose(config_name="config", overrides=["+sweep=ablations", *overrides], return_hydra_config=True)
        params = [f"{k}={v}" for k, v in cfg.hydra.sweeper.params.items()]
        parser = OverridesParser.create(config_loader=GlobalHydra.instance().config_loader())
        [jobs] = BasicSweeper.split_arguments(parser.parse_overrides([*params, *overrides]), None)
    return jobs


def test_the_sweep_runs_every_ablation_file_and_a_new_one_is_one_file(tmp_path):
    conf = shutil.copytree(CONF_DIR, tmp_path / "conf")
    shutil.copy(conf / "ablation" / "no_hull.yaml", conf / "ablation" / "throwaway.yaml")
    (conf / "ablation" / "throwaway.yaml").write_text(
        (conf / "ablation" / "no_hull.yaml").read_text().replace("name: no_hull", "name: throwaway"))
    jobs = sweep_jobs(conf)
    files = sorted(p.stem for p in (conf / "ablation").glob("*.yaml"))
    assert sorted(job[0] for job in jobs) == [f"ablation={f}" for f in files]
    assert "ablation=throwaway" in [job[0] for job in jobs] and len(files) == len(ABLATIONS) + 1
    assert sorted(job[0] for job in sweep_jobs(CONF_DIR)) == sorted(f"ablation={a}" for a in ABLATIONS)


def test_every_sweep_job_composes_with_its_role(compose_psvh):
    for name in ABLATIONS:
        cfg = compose_psvh("+sweep=ablations", f"ablation={name}")
        assert (cfg.stage.name, cfg.ablation.name, cfg.sweep_job) == ("finetune", name, "ablation")
    assert ablations.evaluation_names() == ["baselines", "sim_to_real", "table2_images"]
    base = compose_psvh("+sweep/eval=baselines")
    assert (base.stage.name, base.ablation.name, base.sweep_job, base.baselines) == ("eval", "full", "baselines", True)
    images = compose_psvh("+sweep/eval=table2_images")
    assert (images.stage.name, images.ablation.name, images.sweep_job) == ("eval", "full", "table2_images")
    assert images.data.test_background == "images" and not images.test_data
    # Table 2 reads IoU only; Table 1's F-score and val-chosen thresholds stay on for every ablation job
    assert not images.fscore and not images.choose_thresholds_on_val
    assert cfg.fscore and cfg.choose_thresholds_on_val and base.fscore and base.choose_thresholds_on_val
    assert not compose_psvh("+stage=finetune").choose_thresholds_on_val  # a single run (make run) leaves it out
    real = compose_psvh("+sweep/eval=sim_to_real", "test_data.root=/r", "test_data.categories=[car]")
    assert (real.stage.name, real.ablation.name, real.sweep_job) == ("eval", "full", "sim_to_real")
    assert dict(real.test_data) == {"root": "/r", "categories": ["car"], "test_split": "all", "background_prob": 0}


# ------------------------------------------------------------------ one smoke sweep, end to end
@pytest.fixture
def in_process(monkeypatch):
    """``ablations.driver._run`` through Hydra in this process: the same ``python -m psvh.run`` arguments, without a
    Python start (torch and Lightning imports) per launch, which the 2-core CI machine cannot afford."""
    from hydra.core.hydra_config import HydraConfig

    from psvh import run

    launched = []

    def run_here(args: list[str]) -> None:
        launched.append(args)
        monkeypatch.setattr(sys, "argv", [run.__file__, f"--config-path={CONF_DIR}", *args])
        run.main()

    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    monkeypatch.setattr(driver, "_run", run_here)
    yield launched
    HydraConfig.instance().cfg = None  # neither Hydra's job context nor its job logging leaks into later tests
    for handler in root.handlers:
        if handler not in handlers:
            handler.close()
    root.handlers[:], root.level = handlers, level


@pytest.mark.slow
def test_smoke_sweep_end_to_end(tmp_path, monkeypatch, in_process, tiny_overrides, real_r2n2_root):
    """``make ablations`` on the tiny dataset (1 step per stage), narrowed to the two ablations that share one
    chain (full, no_finetune: 3 stages to train, not 8; every ablation file is swept in
    test_the_sweep_runs_every_ablation_file...): the declared jobs run, the tables are built from their run
    folders, ``latest`` points at the sweep; sim-to-real evaluates the full chain on the real tree through
    ``test_data``."""
    monkeypatch.setenv("PSVH_OUTPUT_ROOT", str(tmp_path))
    monkeypatch.setattr(driver, "REAL_R2N2", real_r2n2_root)
    quiet = [o for o in tiny_overrides if "callbacks" not in o and not o.startswith("trainer.limit_val")]
    assert ablations.main([*quiet, "callbacks=none", "logger=none", "trainer.limit_val_batches=0",
                           "training.checkpoint_every_n_steps=1000",
                           "hydra.sweeper.params.ablation='full,no_finetune'"]) == 0
    assert [args[0] for args in in_process] == ["-m", "+sweep/eval=baselines", "+sweep/eval=sim_to_real",
                                                "+sweep/eval=table2_images"]
    latest = tmp_path / "ablations" / "latest"
    sweep = ablations.collect(latest)
    assert sorted(sweep.ablations) == ["full", "no_finetune"]
    assert sorted(sweep.evaluations) == ["baselines", "sim_to_real", "table2_images"]
    for name in ("table1", "table1_val_chosen", "table2", "table3", "sim_to_real"):
        assert (latest / f"{name}.md").is_file() and (latest / f"{name}.csv").is_file()
    assert (latest / "iou_before_after.png").is_file() and (latest / "gain_vs_pose.png").is_file()
    table1 = (latest / "table1.md").read_text()
    assert "| Refine. w/o end-to-end |" in table1 and "| Refine. w/o H |" not in table1
    for label in ablations.BASELINE_ROWS:  # scored on the same test images as the model
        assert f"| {label} |" in table1
    assert "Not in this sweep (rows left out): gt_hull, no_hull, no_prob_maps." in table1
    full, real = sweep.ablations["full"], sweep.evaluations["sim_to_real"]
    assert sweep.evaluations["baselines"]["protocol"] == full["protocol"]
    assert real["protocol"]["categories"] == ["car", "chair"]           # the tiny set's, both in the real tree
    assert real["protocol"]["dataset_root"] != full["protocol"]["dataset_root"]
    assert real["checkpoints"] == full["checkpoints"]                    # full's chain, found by its stage keys
    assert sweep.evaluations["table2_images"]["checkpoints"] == full["checkpoints"]


# ------------------------------------------------------------------ seeds=[...]: Table 1 over seeds (psvh.ablations.seeds)
CATS = ["car", "chair"]


def seed_sweep(folder: Path, after: dict[str, dict[str, float]], before: dict[str, float]) -> Path:
    """A sweep whose ablation ``a`` has after-refine IoUs ``after.get(a, after['full'])`` per category."""
    def blk(values: dict[str, float]) -> dict:
        mean = sum(values.values()) / len(values)
        return block(values, mean, mean)

    runs = {a: metrics(CATS, blk(after.get(a, after["full"])), blk(before), name=a) for a in ABLATIONS}
    return write_sweep(folder, runs)


def two_seeds(tmp_path: Path) -> dict:
    seed_sweep(tmp_path / "seed0", {"full": {"car": 0.8, "chair": 0.6}, "no_prob_maps": {"car": 0.8, "chair": 0.6}},
               {"car": 0.7, "chair": 0.5})
    seed_sweep(tmp_path / "seed1", {"full": {"car": 0.9, "chair": 0.7}, "no_prob_maps": {"car": 0.95, "chair": 0.7}},
               {"car": 0.7, "chair": 0.6})
    return {s: ablations.collect(tmp_path / f"seed{s}") for s in (0, 1)}


def test_cells_and_margins_are_mean_and_sample_std_over_seeds(tmp_path):
    text = ablations.seeds_table(tmp_path, two_seeds(tmp_path))
    # After: car 0.8, 0.9 → 0.85 ± 0.0707; Mean column (0.7, 0.8) → 0.75 ± 0.0707
    assert table_row(text, "After Refine.") == ["0.850 ± 0.071", "0.650 ± 0.071", "0.750 ± 0.071"]
    # After − Before per seed: car 0.1, 0.2; chair 0.1, 0.1; Mean 0.1, 0.15
    assert table_row(text, "After − Before") == ["0.150 ± 0.071", "0.100 ± 0.000", "0.125 ± 0.035"]
    # After − w/o maps: car 0.0, −0.05 → −0.025 ± 0.035 (|mean| < 2 std: flagged); chair 0, 0 → not flagged (std 0)
    row = table_row(text, "After − w/o 2 prob. maps")
    assert row[0] == "-0.025 ± 0.035 ⚠" and row[1] == "0.000 ± 0.000"
    assert "Not settled by these seeds: After − w/o 2 prob. maps (car), After − w/o 2 prob. maps (Mean)" in text
    rows = list(csv.DictReader((tmp_path / "table1_seeds.csv").open()))
    car = next(r for r in rows if r["row"] == "After − Before" and r["column"] == "car")
    assert math.isclose(float(car["mean"]), 0.15) and math.isclose(float(car["std"]), math.sqrt(0.005))
    assert car["seeds"] == "2" and math.isclose(float(car["seed_0"]), 0.1) and math.isclose(float(car["seed_1"]), 0.2)


def test_seeds_table_has_an_fscore_column_where_the_runs_measured_it(tmp_path):
    sweeps = two_seeds(tmp_path)
    for s, (after, before) in {0: (0.5, 0.3), 1: (0.7, 0.4)}.items():
        full = sweeps[s].ablations["full"]
        full["test"]["fscore_after"] = {"0.4": block({"car": after, "chair": after}, after, after)}
        full["before_refine"]["fscore"] = {"0.4": block({"car": before, "chair": before}, before, before)}
    text = ablations.seeds_table(tmp_path, sweeps)
    assert "| | car | chair | Mean | F@1 % |" in text
    assert table_row(text, "After Refine.")[3] == "0.600 ± 0.141"
    assert table_row(text, "After − Before")[3] == "0.250 ± 0.071"         # per seed 0.2, 0.3
    assert table_row(text, "Refine. w/o H")[3] == "–"                      # no F-score in that run
    assert table_row(text, "After − w/o 2 prob. maps")[3] == "–"
    assert "F-score@1 % at 0.4" in text


def test_one_seed_has_no_spread_and_flags_nothing(tmp_path):
    sweeps = two_seeds(tmp_path)
    text = ablations.seeds_table(tmp_path, {0: sweeps[0]})
    assert table_row(text, "After Refine.")[0] == "0.800 ± –" and "One seed" in text
    assert not [line for line in text.splitlines() if line.startswith("| ") and "⚠" in line]


def test_runs_of_different_categories_across_seeds_are_refused(tmp_path):
    sweeps = two_seeds(tmp_path)
    sweeps[1].ablations["full"]["protocol"]["categories"] = ["car"]
    with pytest.raises(SystemExit, match="different categories"):
        ablations.seeds_table(tmp_path, sweeps)


def with_baselines(folder: Path, prior: dict[str, float]) -> None:
    """A baselines job in sweep ``folder`` whose category prior scores ``prior`` per category at 0.4."""
    mean = sum(prior.values()) / len(prior)
    write_job(folder / "baselines", metrics(CATS, block(prior, mean, mean)) | {
        "baselines": {"category_prior": {"iou": {"0.4": block(prior, mean, mean)}}}}, sweep_job="baselines")


def test_seeds_table_has_the_baseline_rows_over_the_seeds(tmp_path):
    two_seeds(tmp_path)
    with_baselines(tmp_path / "seed0", {"car": 0.6, "chair": 0.3})
    with_baselines(tmp_path / "seed1", {"car": 0.8, "chair": 0.5})
    text = ablations.seeds_table(tmp_path, {s: ablations.collect(tmp_path / f"seed{s}") for s in (0, 1)})
    # car 0.6, 0.8 → 0.700 ± 0.141; chair 0.3, 0.5 → 0.400 ± 0.141; Mean 0.45, 0.65 → 0.550 ± 0.141
    assert table_row(text, "Baseline: category prior") == ["0.700 ± 0.141", "0.400 ± 0.141", "0.550 ± 0.141"]
    assert "| Oracle: nearest training shape |" not in text       # not in these jobs' metrics: no row


def set_seed(sweep_dir: Path, seed: int | None) -> None:
    """Write ``seed`` into the full job's metrics.json (job0: :func:`write_sweep` writes full first)."""
    path = sweep_dir / "job0" / "metrics.json"
    m = json.loads(path.read_text())
    assert m["ablation"] == "full"
    path.write_text(json.dumps(m | {"seed": seed}))


def test_seeds_command_combines_sweeps_run_apart_by_the_seed_each_ran_with(tmp_path, capsys):
    two_seeds(tmp_path)
    set_seed(tmp_path / "seed0", 5)   # folder names are not read: the seed comes from the full job
    set_seed(tmp_path / "seed1", 3)
    assert join_seeds.main([str(tmp_path / "seed0"), str(tmp_path / "seed1"), "--out", str(tmp_path / "out")]) == 0
    text = (tmp_path / "out" / "table1_seeds.md").read_text()
    assert "over 2 seed(s) (3, 5)" in text and text in capsys.readouterr().out
    assert table_row(text, "After Refine.")[0] == "0.850 ± 0.071"
    rows = list(csv.DictReader((tmp_path / "out" / "table1_seeds.csv").open()))
    car = next(r for r in rows if r["row"] == "After Refine." and r["column"] == "car")
    assert math.isclose(float(car["seed_5"]), 0.8) and math.isclose(float(car["seed_3"]), 0.9)


def test_seeds_command_refuses_a_seed_twice_and_a_sweep_without_its_seed(tmp_path):
    two_seeds(tmp_path)
    set_seed(tmp_path / "seed0", 1)
    set_seed(tmp_path / "seed1", 1)
    with pytest.raises(SystemExit, match="seed 1 again"):
        join_seeds.main([str(tmp_path / "seed0"), str(tmp_path / "seed1"), "--out", str(tmp_path / "out")])
    set_seed(tmp_path / "seed1", None)
    with pytest.raises(SystemExit, match="no integer seed"):
        join_seeds.main([str(tmp_path / "seed1"), "--out", str(tmp_path / "out")])


@pytest.mark.parametrize("arg,expected", [("seeds=[0,1,2]", [0, 1, 2]), ("seeds=3,5", [3, 5]), ("seeds=[7]", [7])])
def test_parse_seeds(arg, expected):
    assert driver.parse_seeds(["experiment=smoke", arg]) == (expected, ["experiment=smoke"])
    assert driver.parse_seeds(["experiment=smoke"]) == (None, ["experiment=smoke"])


@pytest.mark.parametrize("args", [["seeds=[0,0]"], ["seeds=[a]"], ["seeds=[]"], ["seeds=[0,1]", "seed=2"],
                                  ["seeds=[0]", "seeds=[1]"]])
def test_bad_seeds_are_refused_with_the_form_to_use(args):
    with pytest.raises(SystemExit, match=r"seeds=\[0,1,2\]"):
        driver.parse_seeds(args)


def test_the_driver_runs_one_sweep_per_seed_and_the_table_over_them(tmp_path, monkeypatch):
    launched = []

    def fake_sweep(sweep_dir: Path, overrides: list[str]) -> str:
        launched.append((sweep_dir.name, overrides))
        seed = int(sweep_dir.name.removeprefix("seed"))
        seed_sweep(sweep_dir, {"full": {"car": 0.8 + 0.01 * seed, "chair": 0.6}}, {"car": 0.7, "chair": 0.5})
        return ""

    monkeypatch.setattr(driver, "run_sweep", fake_sweep)
    monkeypatch.setattr(driver, "output_root", lambda: tmp_path)
    assert driver.main(["experiment=smoke", "seeds=[0,1]"]) == 0
    assert launched == [("seed0", ["experiment=smoke", "seed=0"]), ("seed1", ["experiment=smoke", "seed=1"])]
    text = (tmp_path / "ablations" / "latest" / "table1_seeds.md").read_text()
    assert table_row(text, "After Refine.")[0] == "0.805 ± 0.007"
