"""``python -m psvh.data.loader_bench ROOT [--ranks 1 2] [--modes memory cache] [--cache-dir DIR] [--fresh]
[--crop-shift N] [--crop-scale X]``

Host memory per rank and train-loader throughput of :class:`~psvh.data.datamodule.R2N2DataModule`, with the
former in-memory index (``memory``: ``cache_dir=None``) and the memory-mapped cache (``cache``). For each mode
and rank count it starts that many processes with ``RANK`` / ``WORLD_SIZE`` / ``LOCAL_RANK`` set (no process
group is needed: each reads its ``DistributedSampler`` shard of the train set, as under DDP) and reports per
rank:

* ``setup_s``: ``datamodule.setup()`` (decoding, or building / opening the cache; with ``--fresh`` the first
  cache run builds it, so rank 0's ``setup_s`` is the build time);
* ``rss_mb``, ``pss_mb``, ``uss_mb``, ``anon_mb`` after the loader pass, from ``/proc/self/smaps_rollup``
  (mapped page-cache pages count in RSS; PSS splits them between the processes mapping them; USS still counts
  the cache pages that only this rank has touched, its shard; ``anon_mb`` is the process's own heap, what
  cannot be shared or evicted), and ``peak_rss_mb`` (VmHWM);
* ``images_per_s``: train items (crop, background, float conversion; ``num_workers=0``) over ``--batches``
  batches after one warm-up batch. No network runs: these are float-free data-loading figures.
  ``--crop-shift`` / ``--crop-scale`` set the training crop jitter (:mod:`psvh.data.crop_jitter`; off by
  default, as in ``make run``), to weigh its cost.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path


def memory_mb() -> dict[str, float]:
    """RSS, PSS, USS (private clean + dirty) from /proc/self/smaps_rollup, and VmHWM, in MiB."""
    fields = {}
    for line in Path("/proc/self/smaps_rollup").read_text().splitlines()[1:]:
        key, value = line.split(":", 1)
        fields[key] = int(value.split()[0]) / 1024
    hwm = next(ln for ln in Path("/proc/self/status").read_text().splitlines() if ln.startswith("VmHWM"))
    return {"rss_mb": round(fields["Rss"], 1), "pss_mb": round(fields["Pss"], 1),
            "uss_mb": round(fields["Private_Clean"] + fields["Private_Dirty"], 1),
            "anon_mb": round(fields.get("Anonymous", float("nan")), 1),
            "peak_rss_mb": round(int(hwm.split()[1]) / 1024, 1)}


def run_rank(args) -> dict:
    """One rank: set up the data module, read ``args.batches`` train batches of this rank's shard."""
    from lightning.fabric.utilities.distributed import DistributedSamplerWrapper
    from torch.utils.data import DataLoader

    from psvh.data.datamodule import R2N2DataModule

    world, rank = int(os.environ.get("WORLD_SIZE", 1)), int(os.environ.get("RANK", 0))
    started = time.perf_counter()
    dm = R2N2DataModule(args.root, args.categories, batch_size=args.batch_size, num_workers=0,
                        cache_dir=args.cache_dir if args.mode == "cache" else None, seed=0,
                        crop_shift=args.crop_shift, crop_scale=args.crop_scale)
    dm.setup()
    setup_s = time.perf_counter() - started
    loader = dm.train_dataloader()
    if world > 1:  # what Lightning injects under DDP
        sampler = DistributedSamplerWrapper(loader.sampler, num_replicas=world, rank=rank, shuffle=False)
        loader = DataLoader(loader.dataset, batch_size=args.batch_size, sampler=sampler, drop_last=True)
    def endless():  # small trees: next epochs, as the fit loop does
        epoch = 0
        while True:
            loader.sampler.set_epoch(epoch)
            yield from loader
            epoch += 1

    batches = endless()
    next(batches)
    t0, n = time.perf_counter(), 0
    for _ in range(args.batches):
        n += len(next(batches)["image"])
    rate = n / (time.perf_counter() - t0)
    index = dm.datasets["train"].index
    return {"mode": args.mode, "world": world, "rank": rank, "setup_s": round(setup_s, 1),
            "images_per_s": round(rate, 1), **memory_mb(),
            "models": {k: len(v.index) for k, v in dm.datasets.items()}, "views": index.views,
            "rgba_gb_all_splits": round(sum(v.index.rgba.nbytes for v in dm.datasets.values()) / 1e9, 2)}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("root")
    p.add_argument("--categories", default="car,airplane,chair,couch")
    p.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    p.add_argument("--modes", nargs="+", default=["memory", "cache"], choices=["memory", "cache"])
    p.add_argument("--cache-dir", default=None, help="default: ROOT/../<root name>-bench-cache")
    p.add_argument("--fresh", action="store_true", help="delete the cache first (measures its build)")
    p.add_argument("--batches", type=int, default=40)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--json", default=None, help="also write the rows to this file")
    p.add_argument("--crop-shift", type=int, default=0, help="training crop jitter: max shift (pixels)")
    p.add_argument("--crop-scale", type=float, default=0.0, help="training crop jitter: max zoom - 1")
    p.add_argument("--mode", choices=["memory", "cache"], help=argparse.SUPPRESS)  # set in the rank processes
    args = p.parse_args(argv)
    args.categories = args.categories.split(",") if isinstance(args.categories, str) else args.categories
    root = Path(args.root).resolve()
    args.cache_dir = args.cache_dir or str(root.parent / f"{root.name}-bench-cache")
    if args.mode:  # a rank process
        print("ROW " + json.dumps(run_rank(args)), flush=True)
        return
    if args.fresh:
        shutil.rmtree(Path(args.cache_dir) / "views", ignore_errors=True)
    rows = []
    for mode in args.modes:
        for world in args.ranks:
            procs = []
            for rank in range(world):
                env = {**os.environ, "RANK": str(rank), "LOCAL_RANK": str(rank), "WORLD_SIZE": str(world),
                       "LOCAL_WORLD_SIZE": str(world)}
                cmd = [sys.executable, "-m", "psvh.data.loader_bench", str(root), "--mode", mode,
                       "--categories", ",".join(args.categories), "--cache-dir", args.cache_dir,
                       "--batches", str(args.batches), "--batch-size", str(args.batch_size),
                       "--crop-shift", str(args.crop_shift), "--crop-scale", str(args.crop_scale)]
                procs.append(subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, text=True))
            for proc in procs:
                out, _ = proc.communicate()
                if proc.returncode:
                    raise SystemExit(f"a {mode} rank failed (exit {proc.returncode})")
                row = json.loads(next(ln for ln in out.splitlines() if ln.startswith("ROW "))[4:])
                rows.append(row)
                print(json.dumps(row), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    print(f"\n{'mode':7} {'ranks':>5} {'rank':>4} {'setup s':>8} {'img/s':>7} {'RSS MB':>8} {'PSS MB':>8} "
          f"{'USS MB':>8} {'peak RSS':>9}")
    for r in rows:
        print(f"{r['mode']:7} {r['world']:5d} {r['rank']:4d} {r['setup_s']:8.1f} {r['images_per_s']:7.1f} "
              f"{r['rss_mb']:8.0f} {r['pss_mb']:8.0f} {r['uss_mb']:8.0f} {r['peak_rss_mb']:9.0f}")


if __name__ == "__main__":
    main()
