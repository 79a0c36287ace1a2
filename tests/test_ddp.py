"""Distributed training on CPU (gloo): a 2-process run trains, writes one output folder, and evaluates to the
same metrics as a single process over the same data."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch.distributed as dist

REPO = Path(__file__).resolve().parents[1]
SMOKE = ["experiment=smoke", "callbacks=none", "logger=none", "trainer.accelerator=cpu",
         "choose_thresholds_on_val=false"]  # two extra evaluations per run; DDP evaluation is tested without them

pytestmark = pytest.mark.skipif(not dist.is_available() or not dist.is_gloo_available(),
                                reason="torch.distributed with gloo is not available")


def run(args: list[str], output_root: Path, run_dir: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PSVH_OUTPUT_ROOT=str(output_root))
    for var in ("LOCAL_RANK", "RANK", "WORLD_SIZE", "MASTER_ADDR", "MASTER_PORT", "PSVH_RUN_TOKEN"):
        env.pop(var, None)
    return subprocess.run([sys.executable, "-m", "psvh.run", *args, f"hydra.run.dir={run_dir}"], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=420)


@pytest.mark.slow
def test_two_process_ddp_trains_and_evaluates_like_one_process(tmp_path, shared_dataset_cache):
    ddp = ["trainer=ddp", "trainer.devices=2"]
    short = ["training.coarse.max_steps=4", "training.coarse.val_check_interval=4"]
    trained = run(["+stage=coarse", *SMOKE, *ddp, *short], tmp_path, tmp_path / "ddp_train")
    assert trained.returncode == 0, trained.stderr[-3000:]
    runs = [p for p in (tmp_path / "ddp_train").parent.iterdir() if p.name.startswith("ddp_train")]
    assert runs == [tmp_path / "ddp_train"], "ranks must share one output folder"
    assert not list((tmp_path / "runs").glob("**/metrics.json")), "no rank may write a folder of its own"
    metrics = json.loads((tmp_path / "ddp_train" / "metrics.json").read_text())
    ckpt = Path(metrics["checkpoints"]["coarse"])
    assert ckpt.is_file()

    # an odd number of test images (3 models x 5 views = 15) on 2 ranks: shards of 8 and 7, no padding
    # (the smoke tree read as a real one: a synthetic config with fewer categories would regenerate it)
    odd = ["data=r2n2", f"data.root={shared_dataset_cache / 'synthetic-n5-seed0'}", "data.categories=[car,chair,couch]",
           "data.views=5"]
    single = run(["+stage=eval", *SMOKE, *odd, f"stage.ckpt={ckpt}"], tmp_path, tmp_path / "eval_single")
    assert single.returncode == 0, single.stderr[-3000:]
    double = run(["+stage=eval", *SMOKE, *odd, *ddp, f"stage.ckpt={ckpt}"], tmp_path, tmp_path / "eval_ddp")
    assert double.returncode == 0, double.stderr[-3000:]
    one = json.loads((tmp_path / "eval_single" / "metrics.json").read_text())["test"]
    two = json.loads((tmp_path / "eval_ddp" / "metrics.json").read_text())["test"]
    # synced metrics equal one process's (bf16 kernels may round differently for other batch shapes, hence a
    # small tolerance, not equality); the padding duplicates of a DistributedSampler would shift them
    for key in ("iou_before", "silhouette_iou", "pose"):
        assert _close(two[key], one[key]), (key, two[key], one[key])
    assert one["pose"]["count"] == two["pose"]["count"] == {"car": 5, "chair": 5, "couch": 5}
    rows_one, rows_two = (_rows(tmp_path / name / "per_sample.csv") for name in ("eval_single", "eval_ddp"))
    assert len(rows_two) == len(set(rows_two)) == 15, "every test image once, no padding duplicates"
    assert set(rows_two) == set(rows_one)


def _rows(path: Path) -> list[tuple[str, str]]:
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    m, v = header.index("model_index"), header.index("view")
    return [(cols[m], cols[v]) for cols in (line.split(",") for line in lines[1:])]


def _close(a, b, tol: float = 5e-3) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k], tol) for k in a)
    if a is None or b is None:
        return a is b
    return abs(a - b) <= tol
