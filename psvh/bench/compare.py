"""``python -m psvh.bench --compare 'OVERRIDES A' 'OVERRIDES B' ...``: training-step time of config arms,
interleaved in one process.

A single whole ``make run`` on a shared VM moves by ±15 % between sittings (and epochs of one run by more),
so comparing two runs made an hour apart says little about a lever. Here every arm runs each stage's real
training loop (a fresh LightningModule from :func:`psvh.pipeline.build_module`, the same generated data and
loader) for a few steps, round after round, arm after arm: a slow spell of the machine hits all arms alike.
Per arm and stage the median step time of all rounds (the first ``skip`` steps of each round left out:
allocator and thread-pool warm-up), its ratio to the first arm, and the training time of ``make run`` it
implies (Σ over stages of median step × the arm's ``max_steps``).
"""

from __future__ import annotations

import logging
import statistics
from collections.abc import Callable, Sequence

STAGES = ("coarse", "refine", "finetune")


def interleave(n_arms: int, rounds: int, measure: Callable[[int, str], list[float]],
               stages: Sequence[str] = STAGES) -> dict[tuple[int, str], list[float]]:
    """Step times ``{(arm, stage): [s, ...]}``: for each round, for each stage, every arm in turn
    (``measure(arm, stage)`` → that sitting's step times in seconds)."""
    times: dict[tuple[int, str], list[float]] = {(k, s): [] for k in range(n_arms) for s in stages}
    for _ in range(rounds):
        for stage in stages:
            for arm in range(n_arms):
                times[(arm, stage)] += measure(arm, stage)
    return times


def summarise(times: dict[tuple[int, str], list[float]], names: Sequence[str],
              max_steps: Sequence[dict[str, int]], stages: Sequence[str] = STAGES) -> list[dict]:
    """One row per arm: ``name``, per stage ``{stage}_ms`` (median step) and ``{stage}_ratio`` (÷ arm 0's),
    ``make_run_training_s`` (Σ median step × ``max_steps[arm][stage]``) and its ``make_run_ratio``."""
    median = {key: statistics.median(values) for key, values in times.items()}
    rows = []
    for arm, name in enumerate(names):
        row: dict = {"name": name}
        for stage in stages:
            row[f"{stage}_ms"] = round(1000 * median[(arm, stage)], 1)
            row[f"{stage}_ratio"] = round(median[(arm, stage)] / median[(0, stage)], 3)
        row["make_run_training_s"] = round(sum(median[(arm, s)] * max_steps[arm][s] for s in stages), 1)
        rows.append(row)
    for row in rows:
        row["make_run_ratio"] = round(row["make_run_training_s"] / rows[0]["make_run_training_s"], 3)
    return rows


def arm_datamodules(cfgs: Sequence) -> list:
    """One set-up data module per arm; arms whose ``data`` config is the same share one (an arm that changes
    the batch size or the augmentation is timed on its own data)."""
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    built: dict[str, object] = {}
    out = []
    for cfg in cfgs:
        key = OmegaConf.to_yaml(cfg.data, resolve=True)
        if key not in built:
            built[key] = instantiate(cfg.data)
            built[key].setup()
        out.append(built[key])
    return out


def bench_compare(arms: Sequence[str], device, rounds: int = 3, steps: int = 12, skip: int = 2) -> dict:
    """Interleaved step times of each arm (a space-separated override string; ``''`` = the default) on
    generated data (16 models per category): ``{"rounds", "steps", "arms": summarise(...)}``."""
    import tempfile
    from pathlib import Path

    from psvh.bench.training import StepTimer, fit_steps
    from psvh.compose import compose_config
    from psvh.data.generate import generate_dataset

    # one line per arm and stage of "GPU available" and tips would bury the table (restored afterwards)
    rank_zero = logging.getLogger("lightning.pytorch.utilities.rank_zero")
    level = rank_zero.level
    rank_zero.setLevel(logging.WARNING)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "data"
        generate_dataset(root, models_per_category=16, seed=0, workers=2, progress=False)
        trainer_cfg = "trainer=gpu" if device.type == "cuda" else "trainer=cpu"
        cfgs = [compose_config("+stage=finetune", f"data.root={root}", "data.generate=null", "logger=none",
                               "callbacks=none", trainer_cfg, *arm.split(), output_root=f"{tmp}/out") for arm in arms]
        datamodules = arm_datamodules(cfgs)

        def measure(arm: int, stage: str) -> list[float]:
            timer = StepTimer()
            fit_steps(cfgs[arm], stage, datamodules[arm], steps, timer)
            return timer.times[skip:]

        try:
            times = interleave(len(arms), rounds, measure)
        finally:
            rank_zero.setLevel(level)
    max_steps = [{s: int(cfg.training[s].max_steps) for s in STAGES} for cfg in cfgs]
    return {"rounds": rounds, "steps": steps, "arms": summarise(times, [a or "default" for a in arms], max_steps)}


def format_compare(c: dict) -> str:
    """The comparison as a table (ratios to the first arm)."""
    lines = [f"interleaved: {c['rounds']} rounds × {c['steps']} steps per stage and arm, median step (ratio to the "
             f"first arm); make run training = Σ median step × max_steps",
             f"{'arm':<48}{'coarse':>17}{'refine':>17}{'finetune':>17}{'make run':>18}"]
    for row in c["arms"]:
        cells = "".join(f"{row[f'{s}_ms']:>7.0f} ms ({row[f'{s}_ratio']:.2f})" for s in STAGES)
        lines.append(f"{row['name'][:47]:<48}{cells}{row['make_run_training_s']:>9.0f} s ({row['make_run_ratio']:.2f})")
    return "\n".join(lines)
