"""The training-side measurements of ``python -m psvh.bench`` (see :mod:`psvh.bench`): the cudnn.benchmark value
training uses, and each stage's real training loop, the data loader and data generation on generated data."""

from __future__ import annotations

import resource
import statistics
import tempfile
import time
from pathlib import Path

import lightning as L
import torch
from hydra.utils import instantiate
from torch.utils.flop_counter import FlopCounterMode

from psvh.compose import compose_config


def training_cudnn_benchmark(device: torch.device, *overrides: str) -> tuple[bool, str]:
    """The ``torch.backends.cudnn.benchmark`` value a training run on ``device`` uses, and where it comes from.

    Read from the composed trainer config's ``benchmark`` field (``trainer=gpu`` for CUDA, else the default
    trainer) with Lightning's rule: ``null`` keeps torch's current value, and ``deterministic: true`` makes
    ``null`` mean False.
    """
    trainer = "trainer=gpu" if device.type == "cuda" else "trainer=cpu"
    cfg = compose_config(trainer, *overrides)
    value = cfg.trainer.get("benchmark")
    source = f"{trainer} benchmark: {value}"
    if value is None:
        value = False if cfg.trainer.get("deterministic") else bool(torch.backends.cudnn.benchmark)
        source += f" (Lightning keeps torch's value: {value})"
    return bool(value), source


class StepTimer(L.Callback):
    """Wall time of every training step (``times``, seconds) and the process's minor page faults and system CPU
    time in it (``faults``, ``system_s``; :mod:`psvh.allocator` is what moves them); with ``count_flops_at``, the
    FLOPs (forward, backward, optimiser) of that step, counted by FlopCounterMode on the real step (``flops``;
    that step is not timed: counting slows it)."""

    def __init__(self, count_flops_at: int | None = None):
        self.times: list[float] = []
        self.faults: list[int] = []
        self.system_s: list[float] = []
        self.count_flops_at, self.flops, self._counter = count_flops_at, 0, None

    def on_train_batch_start(self, trainer, module, batch, batch_idx):
        if batch_idx == self.count_flops_at:
            self._counter = FlopCounterMode(display=False)
            self._counter.__enter__()
        self.usage = resource.getrusage(resource.RUSAGE_SELF)
        self.t = time.perf_counter()

    def on_train_batch_end(self, trainer, module, outputs, batch, batch_idx):
        elapsed = time.perf_counter() - self.t
        usage = resource.getrusage(resource.RUSAGE_SELF)
        if self._counter is not None:
            self._counter.__exit__(None, None, None)
            self.flops, self._counter = self._counter.get_total_flops(), None
        else:
            self.times.append(elapsed)
            self.faults.append(usage.ru_minflt - self.usage.ru_minflt)
            self.system_s.append(usage.ru_stime - self.usage.ru_stime)


def fit_steps(cfg, stage: str, datamodule, max_steps: int, timer: StepTimer) -> None:
    """``max_steps`` steps of ``stage``'s real training loop (a fresh module from the composed ``cfg``, its
    trainer without validation, checkpoints, logger or progress bar), timed by ``timer``."""
    from psvh.pipeline import build_module

    module = build_module(cfg, stage, datamodule.category_names)
    trainer = instantiate(cfg.trainer, max_steps=max_steps, logger=False, callbacks=[timer],
                          enable_checkpointing=False, enable_progress_bar=False, limit_val_batches=0,
                          enable_model_summary=False)
    trainer.fit(module, datamodule=datamodule)


def bench_training_and_data(device: torch.device, steps: int, limit: float | None = None,
                            overrides: tuple[str, ...] = ()) -> dict:
    """Images/s of each stage's real training loop, its FLOPs per step and their fraction of the matmul
    ``limit`` (GFLOP/s), the training FLOPs of ``make run``, the loader alone, and data generation.
    ``overrides``: config overrides (e.g. another schedule or V-Net) applied to what is measured."""
    from psvh.data.generate import generate_dataset

    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "data"
        start = time.perf_counter()
        generate_dataset(root, models_per_category=4, seed=0, workers=2, progress=False)
        out["generation_views_per_s"] = round(16 * 24 / (time.perf_counter() - start), 1)
        overrides = ["+stage=finetune", f"data.root={root}", "data.generate=null", "logger=none", "callbacks=none",
                     "trainer=gpu" if device.type == "cuda" else "trainer=cpu", *overrides]
        cfg = compose_config(*overrides, output_root=f"{tmp}/out")
        dm = instantiate(cfg.data)
        dm.setup()
        loader = dm.train_dataloader()
        batch_size = cfg.data.batch_size
        start, n = time.perf_counter(), 0
        while n < 3 * steps:
            for _ in loader:
                n += 1
                if n >= 3 * steps:
                    break
        out["loader_images_per_s"] = round(n * batch_size / (time.perf_counter() - start), 1)

        make_run_flops = 0.0
        for stage in ("coarse", "refine", "finetune"):
            timer = StepTimer(count_flops_at=1)
            fit_steps(cfg, stage, dm, steps + 2, timer)
            step = sorted(timer.times[2:])[len(timer.times[2:]) // 2]
            out[f"train_{stage}_images_per_s"] = round(batch_size / step, 1)
            out[f"train_{stage}_page_faults_per_step"] = round(statistics.median(timer.faults[2:]))
            out[f"train_{stage}_system_ms_per_step"] = round(1e3 * statistics.median(timer.system_s[2:]), 1)
            out[f"train_{stage}_gflops_per_step"] = round(timer.flops / 1e9, 2)
            out[f"train_{stage}_achieved_gflops_per_s"] = round(timer.flops / 1e9 / step, 1)
            if limit:
                out[f"train_{stage}_fraction_of_matmul"] = round(timer.flops / 1e9 / step / limit, 3)
            make_run_flops += timer.flops * int(cfg.training[stage].max_steps)
        # what `make run` trains (same preset, schedule and batch): Σ stages max_steps × FLOPs of one step
        out["make_run_training_tflops"] = round(make_run_flops / 1e12, 1)
        out["make_run_steps"] = {s: int(cfg.training[s].max_steps) for s in ("coarse", "refine", "finetune")}
        fastest = max(out[f"train_{s}_images_per_s"] for s in ("coarse", "refine", "finetune"))
        out["loader_over_training"] = round(out["loader_images_per_s"] / fastest, 2)
    return out
