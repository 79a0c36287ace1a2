"""``python -m psvh.ablations.join_seeds SWEEP_DIR... --out DIR``: Table 1 over seeds (:func:`seeds_table`, the
table that ``make ablations ARGS="seeds=[0,1,2]"`` writes) from sweeps run apart, one
``make ablations ARGS="seed=<s>"`` each (other sittings, other output roots). Each sweep's seed is read from its
full job's ``metrics.json``, never from folder names."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from psvh.ablations.seeds import seeds_table
from psvh.ablations.tables import Sweep, collect


def sweep_seed(sweep: Sweep, sweep_dir: Path) -> int:
    """The seed a sweep ran with: its full job's ``metrics.json`` ``seed``."""
    seed = sweep.ablations["full"].get("seed")
    if not isinstance(seed, int):
        raise SystemExit(f"{sweep.ablations['full']['run_dir']}/metrics.json: no integer seed; rerun that sweep "
                         f"({sweep_dir}) with this version of psvh")
    return seed


def main(argv: list[str] | None = None) -> int:
    """Table 1 over the seeds of sweeps run apart (table1_seeds.md / .csv in --out)."""
    parser = argparse.ArgumentParser(prog="python -m psvh.ablations.join_seeds", description=main.__doc__)
    parser.add_argument("sweeps", nargs="+", type=Path, help="sweep folders (outputs/ablations/<time>), one per seed")
    parser.add_argument("--out", type=Path, required=True, help="folder for table1_seeds.md / .csv")
    args = parser.parse_args(argv)
    by_seed: dict[int, Sweep] = {}
    for folder in args.sweeps:
        sweep = collect(folder.resolve())
        seed = sweep_seed(sweep, folder)
        if seed in by_seed:
            raise SystemExit(f"{folder}: seed {seed} again (also {by_seed[seed].ablations['full']['run_dir']}); "
                             "give one sweep per seed")
        by_seed[seed] = sweep
    args.out.mkdir(parents=True, exist_ok=True)
    print(seeds_table(args.out, by_seed))
    for seed, sweep in sorted(by_seed.items()):
        print(f"seed {seed}: {Path(sweep.ablations['full']['run_dir']).parent}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
