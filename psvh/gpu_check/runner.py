"""What every check of :mod:`psvh.gpu_check` shares: the options and findings (:class:`Context`), running one
named check into a report entry (:func:`run_check`, :class:`Skip`), subprocesses with their logs, the modules a
check requires, and report.json with its table."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[2]
DEMO_INPUTS = REPO.parent / "shared" / "data" / "psvh_demo_inputs"
STAGES = ("coarse", "refine", "finetune")
SMOKE = ("experiment=smoke", "callbacks=none", "logger=none")


@dataclass
class Context:
    """What the checks share: options, the psvh output root of this check, and what earlier checks found."""

    device: torch.device
    quick: bool
    out: Path
    metric_atol: float = 1e-3
    budget_s: float = 240.0  # the whole check's target on one H100 (issue 12: ≤ 4 minutes once started)
    found: dict = field(default_factory=dict)
    started: float = field(default_factory=time.perf_counter)

    def left_s(self) -> float:
        return self.budget_s - (time.perf_counter() - self.started)

    @property
    def root(self) -> Path:  # PSVH_OUTPUT_ROOT of every run here: stages, runs, dataset cache
        return self.out / "psvh"

    @property
    def trainer(self) -> str:
        return "trainer=gpu" if self.device.type == "cuda" else "trainer=cpu"


class Skip(Exception):
    """A check that cannot run here; the message says why."""

# ------------------------------------------------------------------------------------------- report
def run_check(name: str, fn, ctx: Context) -> dict:
    """``fn(ctx) -> figures`` as a named check: pass, fail (an exception, its message and traceback tail) or
    skip (:class:`Skip`)."""
    started = time.perf_counter()
    entry: dict = {"name": name, "status": "pass"}
    try:
        entry["figures"] = fn(ctx)
    except Skip as exc:
        entry.update(status="skip", note=str(exc))
    except Exception as exc:  # a failed check must not stop the others
        entry.update(status="fail", error=f"{type(exc).__name__}: {exc}",
                     traceback=traceback.format_exc().splitlines()[-12:])
    entry["seconds"] = round(time.perf_counter() - started, 1)
    print(f"[{entry['status']:>4}] {name} ({entry['seconds']} s)"
          + (f": {entry.get('error') or entry.get('note')}" if entry["status"] != "pass" else ""), flush=True)
    return entry


def write_report(report: dict, path: Path) -> None:
    """report.json, atomically (a kill leaves the previous report, never half of one)."""
    from psvh.io import atomic_write_text

    atomic_write_text(path, json.dumps(report, indent=2, default=str))


def format_report(report: dict) -> str:
    lines = [f"psvh gpu_check on {report['device']} ({report.get('gpu') or report['cpu']}), torch "
             f"{report['torch']}, {report['wall_s']} s"]
    for c in report["checks"]:
        lines.append(f"  {c['status']:<5} {c['name']:<12} {c['seconds']:>7.1f} s  "
                     + (c.get("error") or c.get("note") or _brief(c.get("figures", {}))))
    s = report["summary"]
    lines.append(f"{s['pass']} passed, {s['fail']} failed, {s['skip']} skipped")
    paper = next((c["figures"] for c in report["checks"] if c["name"] == "paper_step" and c["status"] == "pass"), None)
    if paper:  # the figures for the README
        lines += [f"paper preset, batch {paper['batch']}, {paper['precision']}: step ms "
                  + ", ".join(f"{k} {v}" for k, v in paper["step_ms"].items())
                  + (", max_memory_allocated GiB " + ", ".join(f"{k} {v}" for k, v in
                                                             paper["max_memory_allocated_gib"].items())
                     if paper["max_memory_allocated_gib"] else ""),
                  f"training=paper ({paper['paper_max_steps']}): {paper['schedule_gpu_hours']} GPU-hours at batch "
                  f"{paper['batch']} ({paper['per_stage_h']}), ≈ {paper['schedule_gpu_hours_at_schedule_batch']} "
                  f"scaled to its batch {paper['schedule_batch']}", f"  how: {paper['how']}"]
    return "\n".join(lines)


def _brief(figures: dict) -> str:
    keys = ("wall_s", "iou", "max_abs_diff", "backend", "worst", "schedule_gpu_hours", "images", "cudnn_benchmark")
    return ", ".join(f"{k} {figures[k]}" for k in keys if k in figures)


# ------------------------------------------------------------------------------------------- subprocesses
def run_subprocess(args: list[str], ctx: Context, log_name: str, timeout_s: float) -> tuple[float, str]:
    """Run ``python args...`` in the repo root with this check's output root; its output goes to
    ``--out``/``log_name``. Returns (wall seconds, output); a non-zero exit or a timeout raises with the tail."""
    env = dict(os.environ, PSVH_OUTPUT_ROOT=str(ctx.root), PYTHONUNBUFFERED="1", HYDRA_FULL_ERROR="1")
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [os.environ.get("PYTHONPATH")])])
    log = ctx.out / log_name
    started = time.perf_counter()
    with open(log, "w") as fh:  # streamed, so that a killed check still leaves its log
        fh.write(f"$ {sys.executable} {' '.join(args)}\n")
        fh.flush()
        try:
            rc = subprocess.run([sys.executable, *args], cwd=REPO, env=env, stdout=fh, stderr=subprocess.STDOUT,
                                timeout=timeout_s).returncode
        except subprocess.TimeoutExpired:
            rc = f"timeout ({timeout_s} s)"
    wall = time.perf_counter() - started
    output = log.read_text(errors="replace")
    if rc != 0:
        tail = " | ".join(line for line in output.strip().splitlines()[-4:])
        raise RuntimeError(f"exit {rc} after {wall:.0f} s (log: {log}): {tail[-600:]}")
    return wall, output


def require_module(module: str, why: str) -> None:
    if importlib.util.find_spec(module) is None:
        raise Skip(f"{module} is not installed: {why}")


def require_trimesh() -> None:
    require_module("trimesh", "psvh.data imports it at module level (data/binvox.py, shapes, render, voxelize); "
             "carry it with tools/gpu_wheels.sh")
