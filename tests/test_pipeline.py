"""The whole chain (coarse → refine → finetune → evaluation) on the tiny dataset through
:func:`psvh.pipeline.run_pipeline`: checkpoints, metrics.json, hand-off, reuse, stage keys, Rerun recording."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
import yaml
from lightning.pytorch.callbacks import Callback
from omegaconf import OmegaConf
from rerun.chunk import RrdReader

from psvh import pipeline
from psvh.pipeline import build_module, run_pipeline, stage_dir, stage_key

NETS = ("vnet", "snet", "pnet", "rnet")
CHAIN = ("coarse", "refine", "finetune")
REPO = Path(__file__).resolve().parents[1]


def _files(folder: Path) -> dict[str, int]:
    """relative path → mtime_ns of every file under ``folder``."""
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in sorted(folder.rglob("*")) if p.is_file()}


def _chain_files(chain) -> dict[str, dict[str, int]]:
    """The trained artefacts (checkpoints, config.yaml) and their mtimes in the three stage folders the
    ``chain`` fixture trained (evaluation caches and the lock file may be added beside them)."""
    return {folder.name: {k: v for k, v in _files(folder).items() if k.endswith(".ckpt") or k == "config.yaml"}
            for folder in chain.stages.values()}


def _load(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=False)


def _net(state: dict, net: str) -> dict[str, torch.Tensor]:
    """One net's weights from a LightningModule state dict (the model is its ``model`` attribute)."""
    prefix = f"model.{net}."
    return {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}


@pytest.fixture(scope="module")
def chain(tmp_path_factory, compose_psvh, tiny_overrides):
    """``+stage=finetune`` (ablation full) trained once into a fresh output root; later tests reuse it."""
    root = tmp_path_factory.mktemp("pipeline")

    def compose(*overrides: str, run: str = "run1"):
        return compose_psvh(*tiny_overrides, *overrides, output_root=root, output_dir=root / "runs" / run)

    cfg = compose("+stage=finetune", "choose_thresholds_on_val=true")
    metrics = run_pipeline(cfg)
    run_dir = Path(cfg.paths.output_dir)
    stages = {s: stage_dir(cfg, s) for s in CHAIN}
    chain = SimpleNamespace(root=root, cfg=cfg, compose=compose, metrics=metrics, run_dir=run_dir, stages=stages)
    chain.snapshot = _chain_files(chain)
    return chain


def test_every_stage_has_a_final_checkpoint(chain):
    assert {p.name.split("-")[0] for p in (chain.root / "stages").iterdir()} == set(CHAIN)
    for stage, folder in chain.stages.items():
        assert folder.name == f"{stage}-{stage_key(chain.cfg, stage)}"
        assert (folder / "final.ckpt").is_file() and (folder / "config.yaml").is_file()
        ckpt = _load(folder / "final.ckpt")
        assert ckpt["psvh"]["stage"] == stage and ckpt["psvh"]["key"] == stage_key(chain.cfg, stage)
        assert ckpt["global_step"] == chain.cfg.training[stage].max_steps
    assert chain.metrics["checkpoints"] == {s: str(f / "final.ckpt") for s, f in chain.stages.items()}


def test_metrics_json(chain):
    metrics = json.loads((chain.run_dir / "metrics.json").read_text())
    assert metrics["evaluated_stage"] == "finetune" and metrics["ablation"] == "full"
    test = metrics["test"]
    for name in ("iou_before", "iou_after"):
        at04 = test[name]["0.4"]
        assert set(at04["per_category"]) == {"car", "chair"}
        assert all(0.0 <= v <= 1.0 for v in at04["per_category"].values())
        assert at04["mean"] == pytest.approx(sum(at04["per_category"].values()) / 2, abs=1e-3)
    assert set(test["silhouette_iou"]["per_category"]) == {"car", "chair"}
    pose = test["pose"]
    assert 0.0 <= pose["rotation_median_deg"] <= 180.0 and pose["translation_category_mean_pct"] >= 0.0
    assert set(pose["rotation_median_deg_per_category"]) == {"car", "chair"}
    assert set(metrics["before_refine"]) == {"iou", "pose", "silhouette_iou", "fscore"}
    assert "fscore_before" not in test  # F-score of the output V⁺ only; stage 1's V in before_refine
    for block in (test["fscore_after"], metrics["before_refine"]["fscore"]):  # the IoU blocks' layout
        assert set(block) == set(test["iou_after"]) and set(block["0.4"]["per_category"]) == {"car", "chair"}
    protocol = metrics["protocol"]
    split = json.loads((Path(chain.cfg.data.root) / "split.json").read_text())
    assert protocol["test_objects"] == sum(len(v) for v in split["test"].values()) == 2
    assert protocol["views_per_model"] == 2 and protocol["test_images"] == 4
    assert len(protocol["split_sha256_12"]) == 12
    assert protocol["categories"] == ["car", "chair"]
    rows = (chain.run_dir / "per_sample.csv").read_text().splitlines()
    assert rows[0].startswith("model_index,view,category,iou_before,iou_after") and len(rows) == 1 + 4


def test_thresholds_are_chosen_on_the_val_split_and_reported_on_test(chain):
    from psvh.evaluation.thresholds import choose_threshold

    chosen = chain.metrics["val_chosen"]
    dm = pipeline.prepared_datamodule(chain.cfg.data)
    val = pipeline.evaluation_datamodule(chain.cfg, dm, test_split="val")
    assert val.protocol()["test_split"] == "val" and val.protocol()["test_images"] == 2 * 2  # 1 model/category
    val_after = pipeline.cached_evaluation(chain.cfg, "finetune", chain.stages["finetune"] / "final.ckpt", val)
    val_before = pipeline.coarse_reference(chain.cfg, chain.stages["coarse"] / "final.ckpt", val)["iou"]
    for name, val_blocks, test_blocks in (("iou_after", val_after["iou_after"], chain.metrics["test"]["iou_after"]),
                                          ("iou_before", val_before, chain.metrics["before_refine"]["iou"])):
        threshold = choose_threshold(val_blocks)
        assert chosen[name]["threshold"] == float(threshold)
        assert chosen[name]["val_mean"] == val_blocks[threshold]["mean"]
        assert chosen[name]["test"] == test_blocks[threshold]


def test_resolved_config_in_run_folder_and_checkpoints(chain):
    resolved = OmegaConf.to_container(chain.cfg, resolve=True)
    assert yaml.safe_load((chain.run_dir / "config.yaml").read_text()) == resolved
    for folder in chain.stages.values():
        assert _load(folder / "final.ckpt")["psvh"]["config"] == resolved
        assert yaml.safe_load((folder / "config.yaml").read_text()) == resolved


def test_checkpoint_handoff_loads_upstream_weights(chain):
    coarse, refine, finetune = (_load(chain.stages[s] / "final.ckpt")["state_dict"] for s in CHAIN)
    for net in ("vnet", "snet", "pnet"):  # frozen in refine: carried over bit for bit
        c, r = _net(coarse, net), _net(refine, net)
        assert c and all(torch.equal(c[k], r[k]) for k in c), net
    fresh = build_module(chain.cfg, "finetune", ["car", "chair"]).state_dict()
    steps, lrs = chain.cfg.training.finetune.max_steps, chain.cfg.training.finetune.module.lr
    for net in NETS:  # finetune starts from refine: n Adam steps move no weight by more than ≈ n·lr
        r, f, init = _net(refine, net), _net(finetune, net), _net(fresh, net)
        moved = max((f[k] - r[k]).abs().max().item() for k in r)
        assert 0.0 < moved <= 1.05 * steps * lrs[net], (net, moved)
        assert max((init[k] - r[k]).abs().max().item() for k in r) > 10 * steps * lrs[net], net


def test_second_run_reuses_every_stage(chain, caplog):
    caplog.set_level(logging.INFO, logger="psvh")
    folders = sorted(p.name for p in (chain.root / "stages").iterdir())
    metrics = run_pipeline(chain.compose("+stage=finetune", run="run2"))
    assert _chain_files(chain) == chain.snapshot  # nothing retrained or rewritten
    assert sorted(p.name for p in (chain.root / "stages").iterdir()) == folders
    for stage in CHAIN:
        assert f"{stage}: reusing" in caplog.text
    assert "training into" not in caplog.text and "resuming" not in caplog.text
    assert metrics["test"]["iou_after"] == chain.metrics["test"]["iou_after"]
    assert (chain.root / "runs" / "run2" / "metrics.json").is_file()


def test_test_data_evaluates_the_trained_chain_on_other_data(chain, caplog):
    # +test_data: the chain trained on `data` is reused (its keys hash `data` only) and evaluated on the merge
    caplog.set_level(logging.INFO, logger="psvh")
    root = chain.cfg.data.root
    cfg = chain.compose("+stage=finetune", f"+test_data.root={root}", "+test_data.categories=[chair]",
                        "+test_data.test_split=all", run="test_data")
    assert {s: stage_key(cfg, s) for s in CHAIN} == {s: stage_key(chain.cfg, s) for s in CHAIN}
    metrics = run_pipeline(cfg)
    assert _chain_files(chain) == chain.snapshot and "training into" not in caplog.text
    assert metrics["protocol"]["categories"] == ["chair"]
    assert metrics["protocol"]["test_images"] == 3 * 2  # test_split=all: the 3 chair models × 2 views
    assert set(metrics["test"]["iou_after"]["0.4"]["per_category"]) == {"chair"}
    assert set(metrics["before_refine"]["iou"]["0.4"]["per_category"]) == {"chair"}


def test_ablations_share_upstream_stages(chain, caplog):
    full = chain.cfg
    no_finetune, no_hull, gt_hull, no_prob = (chain.compose("+stage=finetune", f"ablation={a}")
                                              for a in ("no_finetune", "no_hull", "gt_hull", "no_prob_maps"))
    for cfg in (no_finetune, no_hull, gt_hull, no_prob):
        assert stage_dir(cfg, "coarse") == chain.stages["coarse"]
    assert stage_dir(no_finetune, "refine") == stage_dir(gt_hull, "refine") == chain.stages["refine"]
    assert len({stage_dir(c, "refine") for c in (full, no_hull, no_prob)}) == 3
    assert len({stage_dir(c, "finetune") for c in (full, no_hull, gt_hull, no_prob)}) == 4

    caplog.set_level(logging.INFO, logger="psvh")
    folders = sorted(p.name for p in (chain.root / "stages").iterdir())
    metrics = run_pipeline(chain.compose("+stage=finetune", "ablation=no_finetune", run="no_finetune"))
    assert metrics["evaluated_stage"] == "refine" and set(metrics["checkpoints"]) == {"coarse", "refine"}
    assert "coarse: reusing" in caplog.text and "refine: reusing" in caplog.text
    assert "training into" not in caplog.text
    assert _chain_files(chain) == chain.snapshot
    assert sorted(p.name for p in (chain.root / "stages").iterdir()) == folders


@pytest.mark.parametrize(("override", "changed"), [
    ("training.coarse.module.lr.vnet=5e-4", {"coarse", "refine", "finetune"}),
    ("seed=1", {"coarse", "refine", "finetune"}),
    ("model.vnet.feature_dim=128", {"coarse", "refine", "finetune"}),
    ("training.refine.max_steps=3", {"refine", "finetune"}),
    ("hull.sampling=nearest", {"refine", "finetune"}),
    ("training.finetune.module.aux_weight=0.5", {"finetune"}),
    ("data.num_workers=1", set()),
    ("data.eval_batch_size=8", set()),
    ("trainer.limit_val_batches=2", set()),
    ("trainer.devices=2", {"coarse", "refine", "finetune"}),  # DDP: 2 × batch_size per step
    ("trainer.num_nodes=2", {"coarse", "refine", "finetune"}),
    ("trainer.devices=1", set()),
    ("data.splits=all", {"coarse", "refine", "finetune"}),
    ("data.cache_dir=null", set()),  # where decoded renderings are cached changes nothing learned
    ("data.split_file=/elsewhere/ShapeNet.json", {"coarse", "refine", "finetune"}),
])
def test_stage_keys_follow_what_determines_the_weights(chain, override, changed):
    cfg = chain.compose("+stage=finetune", override)
    assert {s for s in CHAIN if stage_key(cfg, s) != stage_key(chain.cfg, s)} == changed


def test_rerun_recording_reads_back(chain):
    recordings = {p.parent.name: p for p in chain.run_dir.rglob("recording.rrd")}
    assert set(recordings) == {*CHAIN, "eval"}
    for name, path in recordings.items():
        entities = {str(c.entity_path) for c in RrdReader(path).stream()}
        prefix = "/test/samples/" if name == "eval" else "/samples/"
        samples = {e[len(prefix):].split("/")[0] for e in entities if e.startswith(prefix)}
        assert len(samples) == 2, (name, sorted(entities)[:10])
        for sample in samples:
            base = f"{prefix}{sample}"
            for entity in ("camera_gt/image", "camera_gt/silhouette_gt", "camera_gt/silhouette_pred",
                           "voxels/gt", "voxels/coarse"):
                assert f"{base}/{entity}" in entities, (name, entity)
            refined = {f"{base}/voxels/hull", f"{base}/voxels/refined"}
            assert refined <= entities if name != "coarse" else not refined & entities, name


@pytest.mark.slow
def test_cli_eval_of_a_checkpoint_writes_metrics(chain, tiny_overrides):
    """``python -m psvh.run +stage=eval stage.ckpt=<finetune final.ckpt>``: evaluates, trains nothing."""
    ckpt = chain.stages["finetune"] / "final.ckpt"
    proc = subprocess.run([sys.executable, "-m", "psvh.run", "+stage=eval", f"stage.ckpt={ckpt}", *tiny_overrides,
                           f"paths.output_root={chain.root}"], cwd=REPO, capture_output=True, text=True,
                          timeout=300, env={**os.environ, "PSVH_OUTPUT_ROOT": str(chain.root)})
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    (run_dir,) = (chain.root / "runs" / "eval" / "full").iterdir()  # hydra.run.dir under paths.output_root
    written = json.loads((run_dir / "metrics.json").read_text())
    assert written["stage"] == "eval" and written["evaluated_stage"] == "finetune"
    assert written["checkpoints"] == {"finetune": str(ckpt)}
    assert written["test"]["iou_after"]["0.4"] == chain.metrics["test"]["iou_after"]["0.4"]  # same weights
    assert (run_dir / "config.yaml").is_file() and "metrics →" in (run_dir / "run.log").read_text()
    assert _chain_files(chain) == chain.snapshot


def test_eval_of_a_missing_checkpoint_is_a_config_error(chain, tmp_path):
    from psvh.pipeline import ConfigError

    cfg = chain.compose("+stage=eval", f"stage.ckpt={tmp_path / 'nope.ckpt'}", run="eval_missing")
    with pytest.raises(ConfigError, match="does not exist"):
        run_pipeline(cfg)


class _Crash(Callback):
    """Kills the fit after ``at_step`` optimizer steps, before that step's checkpoint is written."""

    def __init__(self, at_step: int):
        self.at_step = at_step

    def on_train_batch_end(self, trainer, *args) -> None:
        if trainer.global_step == self.at_step:
            raise RuntimeError(f"simulated kill at step {self.at_step}")


def test_killed_stage_resumes_from_last_checkpoint(chain, monkeypatch, caplog):
    cfg = chain.compose("+stage=finetune", "training.finetune.max_steps=2", "training.finetune.val_check_interval=2",
                        "evaluate=false", "logger=none", "~callbacks.rerun", "~callbacks.lr_monitor", run="resume")
    folder = stage_dir(cfg, "finetune")
    assert folder != chain.stages["finetune"] and stage_dir(cfg, "refine") == chain.stages["refine"]
    original = pipeline.build_trainer

    def crashing(cfg, stage, root, max_steps=None, val_check_interval=None, extra_callbacks=None, quiet=False):
        extra = [*(extra_callbacks or []), _Crash(2)] if stage == "finetune" else extra_callbacks
        return original(cfg, stage, root, max_steps, val_check_interval, extra, quiet)

    monkeypatch.setattr(pipeline, "build_trainer", crashing)
    with pytest.raises(RuntimeError, match="simulated kill at step 2"):
        run_pipeline(cfg)
    assert not (folder / "final.ckpt").exists()
    assert _load(folder / "last.ckpt")["global_step"] == 1
    monkeypatch.setattr(pipeline, "build_trainer", original)

    caplog.set_level(logging.INFO, logger="psvh")
    metrics = run_pipeline(cfg)
    assert f"finetune: resuming from {folder / 'last.ckpt'}" in caplog.text
    assert "coarse: reusing" in caplog.text and "refine: reusing" in caplog.text
    assert _load(folder / "final.ckpt")["global_step"] == 2
    assert metrics["checkpoints"]["finetune"] == str(folder / "final.ckpt")
    assert _chain_files(chain) == chain.snapshot


def test_precision_enters_every_stage_key(chain):
    other = "32-true" if chain.cfg.trainer.precision == "bf16-mixed" else "bf16-mixed"
    same = chain.compose("+stage=finetune", f"trainer.precision={chain.cfg.trainer.precision}")
    cfg = chain.compose("+stage=finetune", f"trainer.precision={other}")
    assert all(stage_key(cfg, s) != stage_key(chain.cfg, s) == stage_key(same, s) for s in CHAIN)


def test_training_data_version_enters_every_stage_key(chain, monkeypatch):
    """What the train loader feeds beyond cfg.data (per-epoch augmentation, held-out test photos) is versioned:
    checkpoints trained by an older loader are never reused."""
    import psvh.stage_keys

    before = {s: stage_key(chain.cfg, s) for s in CHAIN}
    monkeypatch.setattr(psvh.stage_keys, "TRAINING_DATA_VERSION", psvh.stage_keys.TRAINING_DATA_VERSION + 1)
    assert all(stage_key(chain.cfg, s) != before[s] for s in CHAIN)


class _Weights(Callback):
    """Every parameter after each optimiser step (the weights the EMA averages)."""

    def __init__(self):
        self.steps: list[dict[str, torch.Tensor]] = []

    def on_train_batch_end(self, trainer, module, *args) -> None:
        self.steps.append({k: v.detach().clone() for k, v in module.named_parameters()})


@pytest.mark.slow
def test_ema_checkpoint_holds_the_average_of_the_steps_weights(tmp_path, compose_psvh, tiny_overrides,
                                                               monkeypatch):
    """training.coarse.ema_decay=d: final.ckpt holds avg_1 = w_1, avg_k = d·avg_(k−1) + (1 − d)·w_k over
    the weights after each of the 3 steps (recorded), not the last step's; the key changes with the decay
    and stays the old one without it; a decay outside [0, 1), of any stage of the chain, is refused naming the
    setting before anything is prepared or trained."""
    decay, steps = 0.6, 3
    args = ["+stage=coarse", "evaluate=false", "logger=none", "~callbacks.rerun", "~callbacks.lr_monitor",
            f"training.coarse.max_steps={steps}", f"training.coarse.val_check_interval={steps}"]
    cfg = compose_psvh(*tiny_overrides, *args, f"training.coarse.ema_decay={decay}", output_root=tmp_path,
                       output_dir=tmp_path / "run")
    plain = compose_psvh(*tiny_overrides, *args, output_root=tmp_path, output_dir=tmp_path / "run")
    null = compose_psvh(*tiny_overrides, *args, "training.coarse.ema_decay=null", output_root=tmp_path,
                        output_dir=tmp_path / "run")
    assert stage_key(cfg, "coarse") != stage_key(plain, "coarse") == stage_key(null, "coarse")
    recorder, original = _Weights(), pipeline.build_trainer

    def recording(cfg, stage, root, max_steps=None, val_check_interval=None, extra_callbacks=None, quiet=False):
        return original(cfg, stage, root, max_steps, val_check_interval, [*(extra_callbacks or []), recorder], quiet)

    monkeypatch.setattr(pipeline, "build_trainer", recording)
    run_pipeline(cfg)
    assert len(recorder.steps) == steps
    saved = _load(stage_dir(cfg, "coarse") / "final.ckpt")["state_dict"]
    average = dict(recorder.steps[0])
    for weights in recorder.steps[1:]:
        average = {k: decay * average[k] + (1 - decay) * weights[k] for k in average}
    moved = [k for k in average if not torch.equal(recorder.steps[-1][k], recorder.steps[0][k])]
    assert moved, "the weights did not move: the check would not tell the average from the last step"
    for k, expected in average.items():
        torch.testing.assert_close(saved[k], expected, rtol=1e-6, atol=1e-7)
    assert any(not torch.allclose(saved[k], recorder.steps[-1][k]) for k in moved)

    # a later stage's bad decay stops the run before anything trains or the data is generated
    bad = compose_psvh(*tiny_overrides, "+stage=finetune", "training.finetune.ema_decay=1.0",
                       output_root=tmp_path / "bad", output_dir=tmp_path / "bad" / "run")
    monkeypatch.setattr(pipeline, "prepared_datamodule", lambda *a: pytest.fail("data prepared before the check"))
    with pytest.raises(pipeline.ConfigError, match=r"training\.finetune\.ema_decay=1\.0: expected a decay in \[0, 1\)"):
        run_pipeline(bad)
