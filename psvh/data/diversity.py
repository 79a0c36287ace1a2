"""``python -m psvh.data.diversity [--version 1|2] [--models-per-category 100] [--seed 0]``: how close each
generated test shape is to a training shape (issue #14 item 2: is a category near a template?).

Shapes only, no rendering: model ``i`` of a category is drawn exactly as :func:`psvh.data.generate.build_model`
draws it (the first of three ``SeedSequence([seed, synset, i])`` children), voxelised at 32³ by
:func:`psvh.data.voxelize.voxelize` (the ShapeNetVox32 grid of the normalised shape), and the models are split by
the dataset's rule (:func:`psvh.data.split.split_ids` on :func:`psvh.data.generate.model_id`). Per category the
figure is the mean over test shapes of the IoU between the test shape's grid and its nearest training grid
(train ids only, not val). Version 2 calls :func:`psvh.data.grammar.generate_shape_v2` directly.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from psvh.data.shapes import CATEGORIES, SYNSET_TO_NAME, generate_shape
from psvh.data.split import split_ids
from psvh.data.voxelize import voxelize


def nearest_iou(test: np.ndarray, train: np.ndarray) -> np.ndarray:
    """IoU of each test grid with its nearest training grid.

    test: bool (T, ...) grids; train: bool (M, ...) grids of the same shape. Returns float64 (T,): for each
    test grid ``max_j |a ∧ b_j| / |a ∨ b_j|`` (two empty grids count as IoU 1). Intersections come from one
    matrix product of the flattened grids.
    """
    if test.shape[1:] != train.shape[1:] or len(train) == 0:
        raise ValueError(f"nearest_iou: test grids {test.shape[1:]} vs train grids {train.shape[1:]} "
                         f"({len(train)} train grids); expected equal grid shapes and at least one train grid")
    a = test.reshape(len(test), -1).astype(np.float32)
    b = train.reshape(len(train), -1).astype(np.float32)
    inter = (a @ b.T).astype(np.float64)                          # (T, M), exact: counts ≤ 2^24
    union = a.sum(1)[:, None] + b.sum(1)[None, :] - inter
    iou = np.where(union > 0, inter / np.maximum(union, 1), 1.0)
    return iou.max(axis=1)


def category_grids(synset: str, models: int, seed: int, version: int, resolution: int = 32) -> dict[str, np.ndarray]:
    """model id -> bool (D, D, D) occupancy [x, y, z] of the first ``models`` models of ``synset``."""
    from psvh.data.generate import model_id, model_streams

    out = {}
    for i in range(models):  # the generator's own shape stream and dispatch, so the figure describes its trees
        rng = np.random.default_rng(model_streams(seed, synset, i, version)[0])
        shape = generate_shape(synset, rng, version=version)
        out[model_id(seed, synset, i)] = voxelize(shape.parts, resolution=resolution)[0]
    return out


def diversity(version: int = 1, models_per_category: int = 100, seed: int = 0, categories=None,
              resolution: int = 32) -> dict[str, float]:
    """Category name -> mean nearest-training-shape IoU of its test shapes, plus ``"mean"`` over categories."""
    names = list(categories or sorted(CATEGORIES))
    out = {}
    for name in names:
        synset = CATEGORIES[name]
        grids = category_grids(synset, models_per_category, seed, version, resolution)
        split = split_ids({synset: list(grids)})
        train = np.stack([grids[m] for m in split["train"][synset]])
        test = np.stack([grids[m] for m in split["test"][synset]])
        out[SYNSET_TO_NAME[synset]] = float(nearest_iou(test, train).mean())
    out["mean"] = float(np.mean([out[n] for n in names]))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m psvh.data.diversity", description=__doc__.split("\n\n")[0])
    p.add_argument("--version", type=int, choices=(1, 2), default=1, help="generator version")
    p.add_argument("--models-per-category", type=int, default=100, help="models generated per category")
    p.add_argument("--seed", type=int, default=0, help="dataset seed (as psvh.data.generate --seed)")
    p.add_argument("--categories", default=None, help="comma-separated names (default: all four)")
    a = p.parse_args(argv)
    if a.models_per_category < 2:
        p.error(f"--models-per-category must be >= 2 (one train and one test shape), got {a.models_per_category}")
    cats = [c.strip() for c in a.categories.split(",")] if a.categories else None
    t0, c0 = time.perf_counter(), time.process_time()
    res = diversity(a.version, a.models_per_category, a.seed, cats)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    print(f"nearest-training-shape IoU (32^3, mean over test shapes), version {a.version}, "
          f"{a.models_per_category} models per category, seed {a.seed}")
    for k, v in res.items():
        print(f"  {k:9s} {v:.3f}")
    print(f"time: {wall:.1f} s wall, {cpu:.1f} s CPU")
    return 0


if __name__ == "__main__":
    sys.exit(main())
