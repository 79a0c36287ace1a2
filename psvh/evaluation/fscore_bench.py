"""What F-score@1 % adds to an evaluation: ``python -m psvh.evaluation.fscore_bench [--models 4 --views 16]``.

Prints CPU time (``time.process_time``, so other work on the machine inflates it less than wall time) of

* :func:`~psvh.evaluation.fscore.fscore_per_sample` per grid at the 4 thresholds, once with the views of a model
  sharing its GT grid (as in the test split) and once with a GT of its own per grid;
* :class:`~psvh.evaluation.evaluator.Evaluator` per test image, V and V⁺, with and without F-score;
* wall time of ``fscore_per_sample`` per grid (views sharing a GT) in this process and in ``--workers`` worker
  processes (default: torch's thread count when the bench starts), as the test epoch scores a batch.

Shapes like a trained net's on the embedded data: 32³ GT = unions of three random ellipsoids, V = the GT blurred
(σ 0.8–1.6 voxel) plus Gaussian noise (σ 0.08), V⁺ = 1.1 · V clipped. Best of ``--repeats`` passes, the caches
emptied before each. The CPU times are single-process (``torch.set_num_threads(1)``, so no worker processes,
whose time ``process_time`` would not see).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from scipy.ndimage import gaussian_filter

from psvh.evaluation import fscore
from psvh.evaluation.evaluator import Evaluator
from psvh.precision import cpu_name


def shapes(models: int, views: int, seed: int = 0, size: int = 32) -> tuple[torch.Tensor, torch.Tensor]:
    """(models · views, 1, size³) probabilities V and GT voxels, model-major (the views of a model together)."""
    rng = np.random.default_rng(seed)
    axis = (np.arange(size) + 0.5) / size - 0.5
    x, y, z = np.meshgrid(axis, axis, axis, indexing="ij")
    gts, probs = [], []
    for _ in range(models):
        occ = np.zeros((size,) * 3, bool)
        for _ in range(3):
            c, r = rng.uniform(-0.2, 0.2, 3), rng.uniform(0.08, 0.3, 3)
            occ |= ((x - c[0]) / r[0]) ** 2 + ((y - c[1]) / r[1]) ** 2 + ((z - c[2]) / r[2]) ** 2 <= 1
        for _ in range(views):
            blurred = gaussian_filter(occ.astype(float), rng.uniform(0.8, 1.6))
            probs.append(np.clip(blurred + rng.normal(0, 0.08, occ.shape), 0, 1))
            gts.append(occ)
    return (torch.tensor(np.array(probs), dtype=torch.float32)[:, None],
            torch.tensor(np.array(gts), dtype=torch.float32)[:, None])


def best_ms(fn, count: int, repeats: int, clock=time.process_time) -> float:
    """Best time of ``fn()`` over ``repeats`` passes by ``clock`` (CPU time by default), per item of ``count``, in ms
    (caches emptied first)."""
    best = float("inf")
    for _ in range(repeats):
        fscore._cached_surface.cache_clear()
        fscore._cached_reference.cache_clear()
        start = clock()
        fn()
        best = min(best, clock() - start)
    return best / count * 1000


def best_wall_ms(fn, count: int, repeats: int, threads: int) -> float:
    """:func:`best_ms` in wall time with ``threads`` torch threads (= F-score worker processes); the worker pool is
    started by a first, untimed call."""
    torch.set_num_threads(threads)
    try:
        fn()
        return best_ms(fn, count, repeats, time.perf_counter)
    finally:
        torch.set_num_threads(1)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", type=int, default=4)
    parser.add_argument("--views", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--workers", type=int, default=torch.get_num_threads(),
                        help="worker processes for the wall-time figure (default: torch's thread count)")
    args = parser.parse_args(argv)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    n = args.models * args.views
    coarse, gt = shapes(args.models, args.views)
    own_coarse, own_gt = shapes(n, 1, seed=1)
    refined = (coarse * 1.1).clamp(0, 1)
    batch = {"voxels": gt, "silhouette": torch.zeros(n, 1, 128, 128), "pose": torch.rand(n, 6),
             "K": torch.eye(3).expand(n, 3, 3) * 100, "category": torch.arange(n) % 4}
    probs = {"coarse": coarse, "refined": refined, "silhouette": torch.rand(n, 1, 128, 128), "pose": torch.rand(n, 6)}

    def evaluate(with_fscore: bool) -> None:
        evaluator = Evaluator(["a", "b", "c", "d"], fscore=with_fscore)
        evaluator.update(probs, batch)
        evaluator.results()

    out = {"cpu": cpu_name(), "grids": n,
           "grid_ms_gt_shared": best_ms(lambda: fscore.fscore_per_sample(coarse, gt), n, args.repeats),
           "grid_ms_gt_own": best_ms(lambda: fscore.fscore_per_sample(own_coarse, own_gt), n, args.repeats),
           "image_ms_evaluator_without": best_ms(lambda: evaluate(False), n, args.repeats),
           "image_ms_evaluator_with": best_ms(lambda: evaluate(True), n, args.repeats),
           "workers": args.workers,
           "grid_wall_ms_in_process": best_wall_ms(lambda: fscore.fscore_per_sample(coarse, gt), n, args.repeats, 1),
           "grid_wall_ms_workers": best_wall_ms(lambda: fscore.fscore_per_sample(coarse, gt), n, args.repeats,
                                                args.workers)}
    torch.set_num_threads(threads)
    print(f"{out['cpu']}, {n} grids of 32³, 4 thresholds, {fscore.FSCORE_NUM_POINTS} points, CPU time:\n"
          f"  fscore_per_sample: {out['grid_ms_gt_shared']:.1f} ms per grid ({args.views} views per GT), "
          f"{out['grid_ms_gt_own']:.1f} ms (a GT per grid)\n"
          f"  Evaluator, V and V⁺: {out['image_ms_evaluator_with']:.1f} ms per image with F-score, "
          f"{out['image_ms_evaluator_without']:.1f} ms without\n"
          f"  wall time per grid: {out['grid_wall_ms_in_process']:.1f} ms in this process, "
          f"{out['grid_wall_ms_workers']:.1f} ms in {args.workers} worker processes")
    return out


if __name__ == "__main__":
    main()
