"""``python -m psvh.data.doctor ROOT [--json FILE]``: check an R2N2 tree before training on it.

Reports models and views per category, every unreadable or missing file with its path, and per model the
*GT hull recall*: the fraction of GT voxels with H ≥ 0.5 when H is built by :func:`psvh.hull.visual_hull`
(bilinear) from each view's GT silhouette (alpha > 127) and GT pose, averaged over views, twice:

* ``hull_recall`` (column "centre"): one sample per voxel centre, the hull the PSVH layer gives R-Net;
* ``hull_recall_voxel`` (column "voxel"): 27 samples per voxel (3×3×3 lattice), i.e. does the voxel's cube
  project into the mask. This is the consistency test for surface-inclusive voxels such as ShapeNetVox32's,
  where a voxel is occupied when the solid touches it, so a 1-voxel wing's voxel centre may lie beside it.

Low recall means the cameras, voxels or masks of a model disagree. Exit status 0 when everything
is readable, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from psvh.data.r2n2 import (ALPHA_THRESHOLD, IMAGE_SIZE, ModelRecord, Problem, R2N2Error, read_metadata, read_rgba,
                            read_voxels, scan_tree)
from psvh.geometry import r2n2_intrinsics, r2n2_pose
from psvh.hull import visual_hull
from psvh.io import atomic_write_text


def check_model(record: ModelRecord, image_size: int = IMAGE_SIZE) -> tuple[dict | None, list[Problem]]:
    """Read every file of a model; return its report (or None) and the problems found."""
    problems: list[Problem] = []
    voxels = meta = None
    try:
        voxels = read_voxels(record)
    except R2N2Error as exc:
        problems.append(Problem(str(record.voxel_path), str(exc).split(": ", 1)[-1]))
    try:
        meta = read_metadata(record.metadata_path, views=len(record.image_names))
    except R2N2Error as exc:
        problems.append(Problem(str(record.metadata_path), str(exc).split(": ", 1)[-1]))
    images = []
    for name in record.image_names:
        try:
            images.append(read_rgba(record.rendering_dir / name, image_size))
        except R2N2Error as exc:
            problems.append(Problem(str(record.rendering_dir / name), str(exc).split(": ", 1)[-1]))
    if problems:
        return None, problems
    rgba = np.stack(images)
    recall, recall_voxel = gt_hull_recalls(voxels, meta[: len(images)], rgba, samples_per_voxel=(1, 27))
    return {"synset": record.synset, "model": record.model, "views": len(images),
            "voxels": int(voxels.occupancy.sum()), "hull_recall": round(recall, 4),
            "hull_recall_voxel": round(recall_voxel, 4)}, []


def gt_hull_recalls(voxels, meta: np.ndarray, rgba: np.ndarray, samples_per_voxel: tuple[int, ...]) -> list[float]:
    """Per sample count (1 = voxel centre, 27 = voxel cube), the mean over views of the fraction of GT voxels
    inside the GT hull (H ≥ 0.5). The GT poses and masks are built once for all counts."""
    V, size = rgba.shape[0], rgba.shape[1]
    silhouettes = torch.from_numpy(rgba[..., 3] > ALPHA_THRESHOLD).to(torch.float32)[:, None]
    K = r2n2_intrinsics(size).expand(V, 3, 3)
    m = torch.from_numpy(meta).to(torch.float32)
    pose = r2n2_pose(m[:, 0], m[:, 1], m[:, 3], torch.full((V,), voxels.scale), voxels.center_offset, K,
                     in_plane_deg=m[:, 2])
    occupied = torch.from_numpy(voxels.occupancy)
    if not occupied.any():
        return [0.0] * len(samples_per_voxel)
    hulls = (visual_hull(silhouettes, pose, K, samples_per_voxel=n)[:, 0] for n in samples_per_voxel)
    return [float((hull[:, occupied] >= 0.5).float().mean(dim=1).mean()) for hull in hulls]


def diagnose(root: str | Path, progress: bool = True) -> dict:
    """Check a whole tree → ``{"models": [...], "problems": [...], "categories": {...}}``."""
    records, problems = scan_tree(root)
    models = []
    for record in tqdm(records, desc="doctor", unit="model", disable=not progress):
        report, bad = check_model(record)
        problems += bad
        if report is not None:
            models.append(report)
    categories: dict[str, dict] = defaultdict(lambda: {"models": 0, "views": 0, "recalls": [], "voxel": []})
    for m in models:
        c = categories[m["synset"]]
        c["models"] += 1
        c["views"] += m["views"]
        c["recalls"].append(m["hull_recall"])
        c["voxel"].append(m["hull_recall_voxel"])
    summary = {s: {"models": c["models"], "views": c["views"],
                   "mean_hull_recall": round(float(np.mean(c["recalls"])), 4),
                   "mean_hull_recall_voxel": round(float(np.mean(c["voxel"])), 4)}
               for s, c in categories.items()}
    return {"root": str(root), "models": models, "categories": summary,
            "problems": [{"path": p.path, "error": p.error} for p in problems]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m psvh.data.doctor", description=__doc__.split("\n\n")[0])
    parser.add_argument("root", help="folder holding ShapeNetRendering/ and ShapeNetVox32/")
    parser.add_argument("--json", type=Path, help="write the full report here")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    try:
        report = diagnose(args.root, progress=not args.quiet)
    except R2N2Error as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    from psvh.data.r2n2 import SYNSETS
    print(f"{'':<38}{'GT hull recall':>16}")
    print(f"{'category':<12}{'synset':<10}{'models':>8}{'views':>8}{'centre':>8}{'voxel':>8}")
    for synset, c in sorted(report["categories"].items()):
        print(f"{SYNSETS.get(synset, '?'):<12}{synset:<10}{c['models']:>8}{c['views']:>8}"
              f"{c['mean_hull_recall']:>8.3f}{c['mean_hull_recall_voxel']:>8.3f}")
    total_models = sum(c["models"] for c in report["categories"].values())
    total_views = sum(c["views"] for c in report["categories"].values())
    print(f"{'total':<22}{total_models:>8}{total_views:>8}")
    for p in report["problems"]:
        print(f"problem: {p['path']}: {p['error']}")
    print(f"{len(report['problems'])} problem(s)")
    if args.json:
        atomic_write_text(args.json, json.dumps(report, indent=2))
    return 1 if report["problems"] else 0


if __name__ == "__main__":
    sys.exit(main())
