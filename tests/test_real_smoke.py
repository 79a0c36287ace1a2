"""The README's real-data command, run by CI on the real 3D-R2N2 sample: ``data=r2n2`` with the paper-size
nets and schedule (``model=paper training=paper``), shrunk by ``experiment=smoke`` to one step per stage.
The sample has one model per category, so ``data.splits=all`` puts every model in train, val and test."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ONE_STEP = [f"training.{stage}.{key}=1" for stage in ("coarse", "refine", "finetune")
            for key in ("max_steps", "val_check_interval")]


@pytest.mark.slow
def test_paper_preset_on_real_r2n2_runs_every_stage(real_r2n2_root, tmp_path):
    args = ["+stage=finetune", "data=r2n2", f"data.root={real_r2n2_root}", "data.categories=[airplane,car,chair]",
            "model=paper", "training=paper", "experiment=smoke", "data.splits=all",
            "training.batch_size=2", "data.eval_batch_size=2", "data.views=2", "trainer.limit_val_batches=1",
            *ONE_STEP, "callbacks=none", "logger=none", "choose_thresholds_on_val=false", f"hydra.run.dir={tmp_path / 'run'}"]
    env = dict(os.environ, PSVH_OUTPUT_ROOT=str(tmp_path / "out"))
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "psvh.run", *args], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=600)
    elapsed = time.perf_counter() - started
    assert done.returncode == 0, done.stderr[-4000:]
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["model"] == "paper" and set(metrics["checkpoints"]) == {"coarse", "refine", "finetune"}
    protocol = metrics["protocol"]
    assert protocol["splits"] == "all" and protocol["test_objects"] == 3 and protocol["test_images"] == 6
    test = metrics["test"]
    assert set(test["iou_after"]["0.4"]["per_category"]) == {"airplane", "car", "chair"}
    assert test["pose"]["count"] == {"airplane": 2, "car": 2, "chair": 2}
    assert "not held out" in (done.stderr + done.stdout).lower()  # the splits=all warning
    print(f"real-data paper-preset smoke: {elapsed:.1f} s")
