"""Refactors change no behaviour: today's stage keys, training losses and smoke metrics, recorded in
``tests/reference/``, are reproduced.

Three guards of decreasing reach and increasing strictness:

- **stage keys** (any machine): the config that determines each stage's weights hashes as before, so a refactor
  never retrains (or, worse, reuses) a checkpoint because the config moved around;
- **training losses** (any machine, rtol 1e-3): every training step's loss of a 3-step-per-stage chain on a tiny
  generated tree in float32. It covers initialisation order, the forward graph, the hull, the losses and the
  optimisers' parameter groups, and drifts only by float rounding between CPUs;
- **the smoke experiment's metrics.json** (only on the CPU that recorded it, 1e-5): trained metrics are chaotic
  across CPU instruction sets — measured here: forcing oneDNN/ATen to AVX2 on an AVX-512 machine moves the
  smoke experiment's IoUs by up to 0.04 and a rotation median by 3° — so elsewhere this check skips, naming
  the recorded CPU.

Re-record after a change that is *meant* to change behaviour (and say so in the commit):
``PSVH_RECORD_REFERENCE=1 .venv/bin/pytest tests/test_reference.py``.
"""

from __future__ import annotations

import csv
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import THREAD_VARS

REFERENCE = Path(__file__).resolve().parent / "reference"
REPO = Path(__file__).resolve().parents[1]
RECORD = os.environ.get("PSVH_RECORD_REFERENCE") == "1"
ABLATION_NAMES = ("full", "no_hull", "gt_hull", "no_prob_maps", "no_finetune")
KEY_OVERRIDE_SETS = ((), ("experiment=smoke",), ("experiment=vnet16",), ("model=paper", "training=paper"),
                     ("data=r2n2", "data.root=/r2n2"), ("trainer.precision=32-true", "seed=1"))
# ISA flags that select different float kernels in oneDNN / ATen
ISA_FLAGS = ("avx2", "avx512f", "avx512_vnni", "avx512_bf16", "amx_tile", "amx_bf16")


def _compare_or_record(name: str, value) -> object:
    """The recorded value of ``name`` (writing ``value`` first when recording)."""
    path = REFERENCE / name
    if RECORD:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(value, indent=1, sort_keys=True) + "\n")
    if not path.is_file():
        pytest.fail(f"{path} is missing; record it with PSVH_RECORD_REFERENCE=1 pytest {__file__}")
    return json.loads(path.read_text())


def cpu_fingerprint() -> dict:
    """CPU model, the kernel-selecting ISA flags and the torch build: what decides float32 kernels."""
    import torch

    model, flags = platform.processor(), set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
            elif line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return {"cpu": model, "isa": [f for f in ISA_FLAGS if f in flags], "torch": torch.__version__,
            "capability": torch.backends.cpu.get_cpu_capability()}


def _flatten(obj, prefix: str = "") -> dict:
    if isinstance(obj, dict):
        return {k: v for key, val in obj.items() for k, v in _flatten(val, f"{prefix}/{key}").items()}
    if isinstance(obj, list):
        return {k: v for i, val in enumerate(obj) for k, v in _flatten(val, f"{prefix}/{i}").items()}
    return {prefix: obj}


def assert_close(actual, expected, rtol: float, atol: float, what: str, new_entries_ok: bool = False) -> None:
    """``new_entries_ok``: entries of ``actual`` the reference does not have (metrics added since it was recorded)
    are left out; every recorded entry must still be there."""
    a, e = _flatten(actual), _flatten(expected)
    if new_entries_ok:
        a = {k: v for k, v in a.items() if k in e}
    assert a.keys() == e.keys(), f"{what}: entries differ: {sorted(a.keys() ^ e.keys())[:10]}"
    bad = [(k, a[k], e[k]) for k in e if isinstance(e[k], float) and a[k] is not None and
           abs(a[k] - e[k]) > atol + rtol * abs(e[k])]
    bad += [(k, a[k], e[k]) for k in e if not isinstance(e[k], float) and a[k] != e[k]]
    assert not bad, f"{what}: {len(bad)} values differ from the reference, e.g. {bad[:5]}"


@pytest.mark.slow
def test_stage_keys_match_reference(compose_psvh):
    from psvh.pipeline import stage_chain, stage_key

    keys = {}
    for extra in KEY_OVERRIDE_SETS:
        for ablation in ABLATION_NAMES:
            cfg = compose_psvh("+stage=finetune", f"ablation={ablation}", "paths.cache_dir=/psvh-cache", *extra,
                               output_root=Path("/o"), output_dir=Path("/o/r"))
            keys[" ".join([*extra, f"ablation={ablation}"])] = (
                {"chain": stage_chain(cfg)} | {s: stage_key(cfg, s) for s in ("coarse", "refine", "finetune")})
    assert keys == _compare_or_record("stage_keys.json", keys)


def _run(*args: str, root: Path) -> Path:
    run_dir = root / "run"
    env = dict(os.environ, PSVH_OUTPUT_ROOT=str(root))
    for var in THREAD_VARS:  # torch's default threads, as the reference was recorded (not an xdist worker's share)
        env.pop(var, None)
    result = subprocess.run([sys.executable, "-m", "psvh.run", *args, f"hydra.run.dir={run_dir}"], cwd=REPO,
                            env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    return run_dir


def test_training_losses_match_reference(tiny_overrides, compose_psvh, tmp_path):
    from psvh.pipeline import run_pipeline

    steps = [f"training.{s}.{k}=3" for s in ("coarse", "refine", "finetune") for k in ("max_steps",
                                                                                       "val_check_interval")]
    tiny = [o for o in tiny_overrides if "callbacks." not in o]  # no callbacks at all
    run_dir = tmp_path / "run"
    run_pipeline(compose_psvh("+stage=finetune", *tiny, *steps, "trainer.precision=32-true", "callbacks=none",
                              "evaluate=false", output_root=tmp_path, output_dir=run_dir))
    losses = {}
    for stage in ("coarse", "refine", "finetune"):
        rows = list(csv.DictReader((run_dir / "logs" / stage / "metrics.csv").open()))
        losses[stage] = {name: [float(r[name]) for r in rows if r.get(name)]
                         for name in sorted(rows[0]) if name.startswith("train/")}
    expected = _compare_or_record("training_losses.json", losses)
    # 1e-3: float32 kernels of other CPUs round differently and the drift grows with the steps (an AMD EPYC,
    # AVX2 only, differs from the recording Xeon by 1.2e-4 at the 9th step); a behaviour change moves these
    # losses by far more than 0.1 %
    assert_close(losses, expected, rtol=1e-3, atol=1e-6, what="training losses")


@pytest.mark.slow
def test_smoke_metrics_match_reference(tmp_path):
    recorded = REFERENCE / "smoke_metrics.json"
    if not RECORD and recorded.is_file():  # skip before training when this CPU is not the recording one
        expected_fingerprint = json.loads(recorded.read_text())["fingerprint"]
        if cpu_fingerprint() != expected_fingerprint:
            pytest.skip(f"trained metrics are compared on the CPU that recorded them ({expected_fingerprint}); "
                        f"this is {cpu_fingerprint()}: the stage-key and training-loss references still apply")
    run_dir = _run("+stage=finetune", "experiment=smoke", "trainer.precision=32-true", "callbacks=none",
                   "logger=none", root=tmp_path)
    metrics = json.loads((run_dir / "metrics.json").read_text())
    measured = {"fingerprint": cpu_fingerprint(), "test": metrics["test"], "before_refine": metrics["before_refine"],
                "split_sha256_12": metrics["protocol"]["split_sha256_12"]}
    expected = _compare_or_record("smoke_metrics.json", measured)
    assert measured["split_sha256_12"] == expected["split_sha256_12"], "the smoke dataset's split changed"
    assert measured["fingerprint"] == expected["fingerprint"]
    assert_close({k: measured[k] for k in ("test", "before_refine")},
                 {k: expected[k] for k in ("test", "before_refine")}, rtol=0.0, atol=1e-5, what="smoke metrics",
                 new_entries_ok=True)  # e.g. the F-score blocks: the recorded IoU, pose and silhouette stay exact
