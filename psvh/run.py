"""``python -m psvh.run +stage=<coarse|refine|finetune|eval> [overrides]`` — the main job.

Generates the default dataset if needed, trains every stage of the chain whose checkpoint (keyed by its
config) is missing, resumes an interrupted one, then evaluates and writes ``metrics.json`` and the resolved
config into the run folder. ``-m ablation=full,no_hull,...`` sweeps (Hydra multirun); see README.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys

import hydra
from omegaconf import DictConfig

log = logging.getLogger("psvh")


class _DropTips(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return "💡 Tip" not in record.getMessage()


def quiet_lightning() -> None:
    """One line per message: Lightning's records go through Hydra's handlers (console + run.log) only,
    without its advertising tips."""
    names = [n for n in logging.root.manager.loggerDict if n.startswith("lightning")]
    for name in names:
        logger = logging.getLogger(name)
        for handler in list(logger.handlers):
            logger.removeHandler(handler)
        logger.propagate = True
    for handler in logging.getLogger().handlers:
        handler.addFilter(_DropTips())


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def main(cfg: DictConfig) -> float | None:
    from psvh.data.r2n2 import R2N2Error
    from psvh.pipeline import ConfigError, run_pipeline

    quiet_lightning()
    if "stage" not in cfg:
        log.error("no stage chosen: add +stage=coarse, +stage=refine, +stage=finetune or +stage=eval")
        sys.exit(2)
    try:
        with this_job_only():
            metrics = run_pipeline(cfg)
    except (ConfigError, R2N2Error, PermissionError, FloatingPointError) as exc:
        if cfg.get("debug"):
            raise
        log.error("%s", exc)
        sys.exit(1)
    test = metrics.get("test", {})
    after = test.get("iou_after", test.get("iou_before", {})).get("0.4", {})
    return after.get("mean")  # the objective, for Hydra sweepers


@contextlib.contextmanager
def this_job_only():
    """Inside a multirun (``-m``) job: make what Lightning reads to spawn DDP ranks describe this job alone.

    Lightning's ``_SubprocessScriptLauncher`` (``_hydra_subprocess_cmd``) starts ranks 1..N with ``sys.argv``
    plus ``hydra.run.dir=<HydraConfig run.dir>``: under ``-m`` that is the whole sweep, run again by every
    rank, in the run folder instead of this job's. So for the job's duration ``sys.argv`` holds the job's own
    task overrides (no ``-m``), and ``hydra.run.dir`` this job's output folder. Afterwards ``sys.argv`` and
    ``os.environ`` are restored and the process group is destroyed: the next job of a sequential sweep runs
    in this process and must spawn its own ranks (Lightning treats ``LOCAL_RANK``, which it set here, as
    "ranks are already running", and would reuse a process group whose other ranks have exited).
    Outside a multirun this does nothing.
    """
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode
    from omegaconf import read_write

    hydra_cfg = HydraConfig.get()
    if hydra_cfg.mode != RunMode.MULTIRUN:
        yield
        return
    argv, env = list(sys.argv), dict(os.environ)
    sys.argv[1:] = list(hydra_cfg.overrides.task)
    with read_write(hydra_cfg.run):
        hydra_cfg.run.dir = hydra_cfg.runtime.output_dir
    try:
        yield
    finally:
        import torch.distributed as dist

        if dist.is_available() and dist.is_initialized():
            dist.destroy_process_group()
        sys.argv[:] = argv
        os.environ.clear()
        os.environ.update(env)


def preflight(argv: list[str]) -> None:
    """Fail with one sentence before Hydra tries to create its run folder in an unwritable place."""
    import os
    import tempfile
    from pathlib import Path

    from psvh.compose import output_root

    root = str(output_root())
    for arg in argv:
        if arg.startswith(("paths.output_root=", "hydra.run.dir=", "hydra.sweep.dir=")):
            root = arg.split("=", 1)[1]
    if "${" in root:
        return
    path = Path(root).absolute()
    probe = path
    while not probe.exists():
        probe = probe.parent
    ok = probe.is_dir() and os.access(probe, os.W_OK | os.X_OK)
    if ok:
        try:
            path.mkdir(parents=True, exist_ok=True)
            tempfile.TemporaryFile(dir=path).close()
        except OSError:
            ok = False
    if not ok:
        print(f"error: the output folder {path} is not writable; set PSVH_OUTPUT_ROOT or paths.output_root= to "
              "a folder you can write to", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    from psvh.allocator import keep_freed_memory

    preflight(sys.argv[1:])
    keep_freed_memory()  # fewer page faults per training step; changes no value (psvh/allocator.py)
    main()
