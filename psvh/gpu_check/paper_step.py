"""Check 4 of :mod:`psvh.gpu_check`: ``model=paper`` training steps of each stage through a real Lightning
Trainer, and the GPU-hours of ``training=paper`` they imply (:func:`schedule_gpu_hours`)."""

from __future__ import annotations

import logging
import statistics
import time

import torch

from psvh.gpu_check.runner import SMOKE, STAGES, Context, require_trimesh

def schedule_gpu_hours(step_s: dict[str, float], max_steps: dict[str, int]) -> dict:
    """GPU-hours of a schedule: Σ over stages of max_steps × that stage's measured seconds per step ÷ 3600.

    Counts training steps only (no validation, checkpointing or data-loading stalls); every stage of
    ``max_steps`` needs a measured step time.
    """
    missing = sorted(set(max_steps) - set(step_s))
    if missing:
        raise ValueError(f"no step time measured for stage(s) {missing}; measured: {sorted(step_s)}")
    per_stage = {s: max_steps[s] * step_s[s] / 3600.0 for s in max_steps}
    return {"per_stage_h": {s: round(h, 3) for s, h in per_stage.items()}, "total_h": round(sum(per_stage.values()), 3)}


def check_paper_step(ctx: Context) -> dict:
    require_trimesh()
    import lightning as L
    from hydra.utils import instantiate

    from psvh.compose import compose_config
    from psvh.pipeline import build_module

    cuda = ctx.device.type == "cuda"
    batch, warmup, steps = (2, 1, 2) if ctx.quick else (32, 3, 5)
    precision = ["trainer.precision=bf16-mixed"] if cuda else []  # CPU: the trainer's own (bf16 only with AMX)
    logging.getLogger("lightning.pytorch").setLevel(logging.WARNING)  # no per-fit banners in the table
    schedule = compose_config("+stage=finetune", "training=paper", output_root=ctx.root)
    # images per step: training.batch_size where the config has it (data.batch_size follows), else data's
    sizes = [f"data.batch_size={batch}"] + (["training.batch_size=" + str(batch)] if "batch_size" in schedule.training
                                           else [])
    cfg = compose_config("+stage=finetune", *SMOKE, "model=paper", "training=paper", ctx.trainer, *sizes,
                         *precision, output_root=ctx.root)
    if int(cfg.data.batch_size) != batch:
        raise RuntimeError(f"asked for batch {batch}, the composed config loads {cfg.data.batch_size} per step")
    dm = instantiate(cfg.data)
    dm.prepare_data()
    dm.setup()

    class StepTimer(L.Callback):
        def __init__(self):
            self.times: list[float] = []

        def on_train_batch_start(self, *args):
            if cuda:
                torch.cuda.synchronize()
            self.t = time.perf_counter()

        def on_train_batch_end(self, *args):
            if cuda:
                torch.cuda.synchronize()
            self.times.append(time.perf_counter() - self.t)

    step_s, memory = {}, {}
    for stage in STAGES:
        module = build_module(cfg, stage, dm.category_names)
        timer = StepTimer()
        trainer = instantiate(cfg.trainer, max_steps=warmup + steps, max_epochs=-1, logger=False, callbacks=[timer],
                              enable_checkpointing=False, enable_progress_bar=False, limit_val_batches=0,
                              num_sanity_val_steps=0)
        if cuda:
            torch.cuda.empty_cache()
            torch.cuda.reset_peak_memory_stats()
        trainer.fit(module, datamodule=dm)
        step_s[stage] = statistics.median(timer.times[warmup:])
        if cuda:
            memory[stage] = round(torch.cuda.max_memory_allocated() / 2**30, 2)
        del module, trainer
    max_steps = {s: int(schedule.training[s].max_steps) for s in STAGES}
    hours = schedule_gpu_hours(step_s, max_steps)
    schedule_batch = int(schedule.training.get("batch_size") or schedule.data.batch_size)
    return {"batch": batch, "precision": str(cfg.trainer.precision), "warmup_steps": warmup, "timed_steps": steps,
            "step_ms": {s: round(v * 1e3, 1) for s, v in step_s.items()}, "max_memory_allocated_gib": memory,
            "paper_max_steps": max_steps, "schedule_gpu_hours": hours["total_h"], "per_stage_h": hours["per_stage_h"],
            "schedule_batch": schedule_batch,
            "schedule_gpu_hours_at_schedule_batch": round(hours["total_h"] * schedule_batch / batch, 3),
            "how": f"Σ_stage max_steps(training=paper) × median step time of that stage at batch {batch} "
                   f"({'bf16-mixed' if cuda else cfg.trainer.precision}, after {warmup} warm-up steps, forward + "
                   "backward + optimiser, no loader) ÷ 3600; training steps only, no validation; the "
                   "'at_schedule_batch' figure scales linearly to training=paper's data.batch_size (an estimate)"}
