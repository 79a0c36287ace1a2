"""The sweep's launches (:func:`main`): the declared ablation multirun, then one run per ``conf/sweep/eval/*.yaml``
(the values an evaluation needs at run time from :func:`evaluation_overrides`), then the tables and figures and
the ``latest`` link. What the jobs are: :mod:`psvh.ablations`."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from psvh.ablations.seeds import seeds_table
from psvh.ablations.tables import collect, tables
from psvh.compose import CONF_DIR, output_root

REAL_R2N2 = Path(__file__).resolve().parents[3] / "shared" / "data" / "r2n2_real"  # ../shared beside the repo


def _run(args: list[str]) -> None:
    """One ``python -m psvh.run`` launch (its own process: Lightning's DDP ranks re-run ``psvh.run``)."""
    command = [sys.executable, "-m", "psvh.run", *args]
    print("+", " ".join(command), flush=True)
    subprocess.run(command, check=True)


def real_categories(trained: list[str], root: Path = REAL_R2N2) -> list[str]:
    """The trained categories (in their order) whose synset folder ``root`` holds in both R2N2 folders."""
    from psvh.data.r2n2 import CATEGORY_TO_SYNSET, RENDERING_DIR, VOXEL_DIR

    return [c for c in trained if all((root / d / CATEGORY_TO_SYNSET.get(c, c)).is_dir()
                                      for d in (RENDERING_DIR, VOXEL_DIR))]


def point_latest(sweep_dir: Path) -> Path:
    latest = sweep_dir.parent / "latest"
    tmp = sweep_dir.parent / f".latest.{os.getpid()}"
    tmp.unlink(missing_ok=True)
    tmp.symlink_to(sweep_dir.name)
    os.replace(tmp, latest)
    return latest


def evaluation_names(conf_dir: Path = CONF_DIR) -> list[str]:
    """The extra evaluations: one per ``conf/sweep/eval/*.yaml``."""
    return sorted(p.stem for p in (conf_dir / "sweep" / "eval").glob("*.yaml"))


def evaluation_overrides(name: str, trained: list[str]) -> list[str] | None:
    """What an evaluation needs beyond its file (values derived at run time); None: skip it."""
    if name != "sim_to_real":
        return []
    real = real_categories(trained, REAL_R2N2) if REAL_R2N2.is_dir() else []
    if not real:
        print(f"sim-to-real skipped: {REAL_R2N2} is absent or holds none of {trained}")
        return None
    if real != trained[:len(real)]:
        print(f"warning: sim-to-real evaluates {real}, not a prefix of the trained {trained}: their category ids "
              "differ from training's (the P-Net's category input sees other ids)")
    return [f"test_data.root={REAL_R2N2}", f"test_data.categories=[{','.join(real)}]"]


DECLARED = ("ablation=", "stage=", "+stage=", "stage.", "+sweep", "sweep_job=", "test_data", "hydra.sweep.dir=",
            "hydra.run.dir=")


def parse_seeds(overrides: list[str]) -> tuple[list[int] | None, list[str]]:
    """``seeds=[0,1,2]`` (or ``seeds=0,1,2``) taken out of ``overrides``: (the seeds or None, the rest)."""
    given = [o for o in overrides if o.startswith("seeds=")]
    rest = [o for o in overrides if not o.startswith("seeds=")]
    if not given:
        return None, rest
    if len(given) > 1 or any(o.startswith(("seed=", "+seed=")) for o in rest):
        raise SystemExit(f"{given + [o for o in rest if 'seed=' in o]}: give the seeds once, as seeds=[0,1,2]")
    text = given[0].removeprefix("seeds=").strip("[]")
    try:
        seeds = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise SystemExit(f"{given[0]}: expected integers, e.g. seeds=[0,1,2]") from None
    if not seeds or len(set(seeds)) != len(seeds):
        raise SystemExit(f"{given[0]}: expected distinct integers, e.g. seeds=[0,1,2]")
    return seeds, rest


def run_sweep(sweep_dir: Path, overrides: list[str]) -> str:
    """One whole sweep into ``sweep_dir``: the ablation multirun, the evaluations, the tables (markdown)."""
    # hydra.sweeper.* (e.g. hydra.sweeper.params.ablation='full,no_hull') narrows the ablation sweep only
    shared = [o for o in overrides if not o.startswith("hydra.sweeper.")]
    _run(["-m", "+sweep=ablations", f"hydra.sweep.dir={sweep_dir}", *overrides])
    trained = collect(sweep_dir).ablations["full"]["protocol"]["categories"]
    for name in evaluation_names():
        extra = evaluation_overrides(name, trained)
        if extra is not None:
            _run([f"+sweep/eval={name}", f"hydra.run.dir={sweep_dir / name}", *extra, *shared])
    return tables(sweep_dir)


def main(argv: list[str] | None = None) -> int:
    overrides = list(sys.argv[1:] if argv is None else argv)
    declared = [o for o in overrides if o.startswith(DECLARED)]
    if declared:
        raise SystemExit(f"{declared}: the sweep declares its jobs (conf/sweep/); pass only overrides shared by "
                         "every job, e.g. experiment=smoke or seed=1")
    seeds, overrides = parse_seeds(overrides)
    sweep_dir = (output_root() / "ablations" / time.strftime("%Y-%m-%d_%H-%M-%S")).resolve()
    started = time.perf_counter()
    if seeds is None:
        print(run_sweep(sweep_dir, overrides))
    else:  # one whole sweep per seed, in seed<s>/, then Table 1 over the seeds beside them
        for seed in seeds:
            print(run_sweep(sweep_dir / f"seed{seed}", [*overrides, f"seed={seed}"]))
        print(seeds_table(sweep_dir, {s: collect(sweep_dir / f"seed{s}") for s in seeds}))
    latest = point_latest(sweep_dir)
    print(f"ablations: {time.perf_counter() - started:.0f} s; tables and figures in {latest} → {sweep_dir}")
    return 0
