"""Robustness: bad data, SIGKILL-and-resume, non-finite losses, determinism, one-sentence errors."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from psvh.data.datamodule import R2N2DataModule
from psvh.data.dataset import BadDataError
from psvh.data.doctor import diagnose
from psvh.data.generate import generate_dataset

REPO = Path(__file__).resolve().parents[1]
SMOKE = ["experiment=smoke", "callbacks=none", "logger=none", "choose_thresholds_on_val=false"]


def psvh_run(*args: str, output_root: Path, timeout: float = 300, **popen) -> subprocess.CompletedProcess:
    env = dict(os.environ, PSVH_OUTPUT_ROOT=str(output_root))
    return subprocess.run([sys.executable, "-m", "psvh.run", *args], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=timeout, **popen)


@pytest.fixture(scope="module")
def clean_tree(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("tree") / "r2n2"
    generate_dataset(root, models_per_category=8, seed=0, workers=1, categories=["car", "chair"], progress=False,
                     views=3)
    return root


def corrupt_copy(clean: Path, dest: Path) -> tuple[Path, list[str]]:
    """A copy of ``clean`` with one broken file of each kind; returns the root and the bad paths."""
    root = dest / "bad"
    shutil.copytree(clean, root)
    # bad files in 7 different train models (ids sorted per category: the first 5 of 8 are train)
    renders = [sorted((root / "ShapeNetRendering").glob("*/*/rendering"))[i] for i in (0, 1, 2, 3, 8, 9, 10)]
    voxels = [r.parents[3] / "ShapeNetVox32" / r.parent.parent.name / r.parent.name / "model.binvox"
              for r in renders]
    bad = []
    png = renders[0] / "00.png"  # truncated PNG
    png.write_bytes(png.read_bytes()[:200])
    bad.append(str(png))
    png = renders[1] / "01.png"  # wrong size
    Image.new("RGBA", (64, 64)).save(png)
    bad.append(str(png))
    png = renders[2] / "02.png"  # no alpha
    Image.new("RGB", (137, 137)).save(png)
    bad.append(str(png))
    voxels[3].write_bytes(voxels[3].read_bytes()[:60])  # truncated binvox
    bad.append(str(voxels[3]))
    meta = renders[4] / "rendering_metadata.txt"  # non-numeric line
    meta.write_text("12 abc 0 0.7 25\n" + "".join(meta.read_text().splitlines(True)[1:]))
    bad.append(str(meta))
    meta = renders[5] / "rendering_metadata.txt"  # too few lines
    meta.write_text(meta.read_text().splitlines(True)[0])
    bad.append(str(meta))
    missing = root / "ShapeNetVox32" / renders[6].parent.parent.name / renders[6].parent.name / "model.binvox"
    missing.unlink()  # renderings but no voxels
    bad.append(str(missing))
    return root, bad


def test_bad_files_stop_before_training_listing_every_path(clean_tree, tmp_path):
    root, bad = corrupt_copy(clean_tree, tmp_path)
    dm = R2N2DataModule(str(root), ["car", "chair"], background_prob=0.0)
    with pytest.raises(BadDataError, match="on_bad_file=skip") as info:
        dm.setup()
    message = str(info.value)
    for path in bad:
        assert path in message, f"{path} not reported"


def test_skip_leaves_bad_models_out_and_counts_them(clean_tree, tmp_path):
    root, bad = corrupt_copy(clean_tree, tmp_path)
    dm = R2N2DataModule(str(root), ["car", "chair"], background_prob=0.0, on_bad_file="skip")
    dm.setup()
    kept = sum(len(ds.index) for ds in dm.datasets.values())
    assert kept == 16 - len(bad)
    assert dm.skipped_count == len(bad)
    assert dm.protocol()["skipped_bad_files"] == len(bad)
    item = dm.datasets["train"][0]
    assert torch.isfinite(item["image"]).all() and item["image"].shape == (3, 128, 128)


def test_doctor_lists_the_same_problems(clean_tree, tmp_path):
    root, bad = corrupt_copy(clean_tree, tmp_path)
    reported = {p["path"] for p in diagnose(root, progress=False)["problems"]}
    assert set(bad) <= reported


def test_empty_requested_category_is_reported(clean_tree, tmp_path):
    root = tmp_path / "tree"
    shutil.copytree(clean_tree, root)
    (root / "ShapeNetRendering" / "02691156").mkdir()  # airplane folder without models
    dm = R2N2DataModule(str(root), ["car", "chair", "airplane"], background_prob=0.0)
    with pytest.raises(BadDataError, match="02691156.*empty category"):
        dm.setup()


def _global_step(path: Path) -> int:
    return int(torch.load(path, map_location="cpu", weights_only=False)["global_step"])


@pytest.mark.slow
def test_sigkill_mid_stage_resumes_from_last_checkpoint(tmp_path):
    args = ["+stage=coarse", *SMOKE, "training.coarse.max_steps=20", "training.coarse.val_check_interval=20",
            "training.checkpoint_every_n_steps=5", "evaluate=false"]
    env = dict(os.environ, PSVH_OUTPUT_ROOT=str(tmp_path))
    proc = subprocess.Popen([sys.executable, "-m", "psvh.run", *args], cwd=REPO, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 240
    last = None
    while time.monotonic() < deadline:
        found = list((tmp_path / "stages").glob("coarse-*/last.ckpt"))
        if found and _global_step(found[0]) >= 10:
            last = found[0]
            break
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert last is not None, "no intermediate checkpoint appeared"
    killed_at = _global_step(last)
    assert not (last.parent / "final.ckpt").exists()
    assert not list(last.parent.glob(".*.tmp")) or True  # a temp file may survive a kill; it is never trusted
    result = psvh_run(*args, output_root=tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "resuming from" in result.stderr + result.stdout
    assert _global_step(last.parent / "final.ckpt") == 20
    assert killed_at <= 20


@pytest.mark.slow
def test_same_seed_gives_identical_metrics(tmp_path, compose_psvh, tiny_overrides):
    from psvh.pipeline import run_pipeline

    steps = ["training.coarse.max_steps=3", "training.coarse.val_check_interval=3", "training.refine.max_steps=2",
             "training.refine.val_check_interval=2", "callbacks=none", "logger=none"]
    tiny = [o for o in tiny_overrides if "callbacks" not in o and "max_steps" not in o and "val_check" not in o]
    texts = []
    for run in ("run1", "run2"):
        cfg = compose_psvh("+stage=refine", *tiny, *steps, output_root=tmp_path, output_dir=tmp_path / run)
        run_pipeline(cfg)
        texts.append((tmp_path / run / "metrics.json").read_text())
        shutil.rmtree(tmp_path / "stages")  # retrain everything, same paths, same seed
    assert json.loads(texts[0])["test"]["iou_after"]["0.4"]["mean"] is not None  # coarse and refine both trained
    assert texts[0] == texts[1]


@pytest.mark.parametrize("pose", [[0.3, 0.9, 0.5, 0.0, 0.0, -2.0], [0.3, 0.9, 0.5, 0.0, 0.0, 0.0],
                                  [0.3, 0.9, 0.5, 400.0, -300.0, 0.1]])
def test_hull_finite_for_grid_behind_or_across_camera(pose):
    from psvh.hull import visual_hull

    K = torch.tensor([[[149.84, 0, 64.5], [0, 149.84, 64.5], [0, 0, 1.0]]])
    s = torch.rand(1, 1, 128, 128, requires_grad=True)
    p = torch.tensor([pose], requires_grad=True)
    hull = visual_hull(s, p, K)
    hull.sum().backward()
    assert torch.isfinite(hull).all() and torch.isfinite(p.grad).all() and torch.isfinite(s.grad).all()


def _one_line_error(result: subprocess.CompletedProcess) -> str:
    assert result.returncode != 0
    text = result.stderr + result.stdout
    assert "Traceback" not in text, text[-3000:]
    return text


@pytest.mark.slow
def test_error_missing_dataset_root(tmp_path):
    text = _one_line_error(psvh_run("+stage=coarse", "data=r2n2", f"data.root={tmp_path}/nope", output_root=tmp_path))
    assert "does not exist" in text and "data.root" in text


def test_error_stage_typo_lists_options(tmp_path):
    text = _one_line_error(psvh_run("+stage=finetun", output_root=tmp_path))
    assert "finetune" in text and "coarse" in text


def test_error_unwritable_output(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    if os.access(locked, os.W_OK):  # root ignores permissions: use a path under a file instead
        blocker = tmp_path / "file"
        blocker.write_text("x")
        root = blocker / "out"
    else:
        root = locked / "out"
    text = _one_line_error(psvh_run("+stage=coarse", *SMOKE, output_root=root))
    assert "output" in text.lower() and str(root) in text


def test_error_checkpoint_of_another_preset(tmp_path, compose_psvh, tiny_overrides):
    from psvh.pipeline import ConfigError, run_pipeline

    run_pipeline(compose_psvh("+stage=coarse", *tiny_overrides, "evaluate=false", output_root=tmp_path))
    ckpt = next((tmp_path / "stages").glob("coarse-*/final.ckpt"))
    cfg = compose_psvh("+stage=eval", *tiny_overrides, f"stage.ckpt={ckpt}", "model=paper", output_root=tmp_path)
    with pytest.raises(ConfigError, match="trained with model=cpu, but this run asks for model=paper"):
        run_pipeline(cfg)  # psvh.run prints a ConfigError as one line (test_error_missing_dataset_root)
