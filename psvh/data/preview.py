"""``python -m psvh.data.preview ROOT --out sheet.png``: a contact sheet of an R2N2 tree.

Per category a few objects, one row each: the rendering, its silhouette (alpha > 127), the GT voxels
projected into the same view (shaded by depth), and the GT visual hull from the PSVH layer seen from above
(grey) with the GT voxels inside it (red) — the hull must contain the object; the grey margin is what a
single view cannot carve away.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from psvh.data.r2n2 import ALPHA_THRESHOLD, SYNSETS, R2N2Error, load_model_views, scan_tree
from psvh.geometry import project_points, pose_to_rt, r2n2_intrinsics, r2n2_pose, unit_grid_centers
from psvh.hull import visual_hull


def voxel_view(occupancy: np.ndarray, pose: torch.Tensor, K: torch.Tensor, size: int) -> np.ndarray:
    """GT voxels splatted into the image (size², float in [0, 1]: near = bright, 0 = empty)."""
    centers = unit_grid_centers(occupancy.shape[0], torch.float64)[torch.from_numpy(occupancy.reshape(-1))]
    R, t = pose_to_rt(pose[None], K[None])
    uv, depth = project_points(centers[None], R, t, K[None])
    uv, depth = uv[0].numpy(), depth[0].numpy()
    image = np.zeros((size, size))
    order = np.argsort(-depth)  # far first, near last (painter's order)
    shade = 1.0 - (depth - depth.min()) / max(np.ptp(depth), 1e-9) * 0.7
    radius = max(1, int(round(K[0, 0].item() / depth.mean() / occupancy.shape[0] / 2)))
    for i in order:
        c, r = int(uv[i, 0]), int(uv[i, 1])
        image[max(r - radius, 0):r + radius + 1, max(c - radius, 0):c + radius + 1] = shade[i]
    return image


def top_view(hull: np.ndarray, occupancy: np.ndarray) -> np.ndarray:
    """RGB (D, D, 3): hull (grey) and GT voxels (red) seen along −y (from above), x to the right."""
    h = hull.max(axis=1).T  # [z, x]
    g = occupancy.max(axis=1).T.astype(float)
    rgb = np.stack([h * 0.75, h * 0.75, h * 0.75], -1)
    rgb[g > 0] = (0.85, 0.1, 0.1)
    return rgb[::-1]


def contact_sheet(root: str | Path, out: str | Path, per_category: int = 3, view: int = 0) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records, _ = scan_tree(root)
    by_synset: dict[str, list] = {}
    for r in records:
        by_synset.setdefault(r.synset, []).append(r)
    rows = [(s, r) for s in sorted(by_synset) for r in by_synset[s][:per_category]]
    if not rows:
        raise R2N2Error(f"{root}: no readable models to preview")
    fig, axes = plt.subplots(len(rows), 4, figsize=(8, 2.1 * len(rows)), squeeze=False)
    for (synset, record), ax in zip(rows, axes):
        voxels, meta, rgba = load_model_views(record)
        v = min(view, len(rgba) - 1)
        size = rgba.shape[1]
        K = r2n2_intrinsics(size, torch.float64)
        m = torch.from_numpy(meta[v])
        pose = r2n2_pose(m[None, 0], m[None, 1], m[None, 3], torch.tensor([voxels.scale], dtype=torch.float64),
                         voxels.center_offset, K[None], m[None, 2])[0]
        silhouette = rgba[v, ..., 3] > ALPHA_THRESHOLD
        hull = visual_hull(torch.from_numpy(silhouette)[None, None].double(), pose[None], K[None])[0, 0].numpy()
        image = rgba[v, ..., :3] / 255.0 * (rgba[v, ..., 3:] / 255.0) + (1 - rgba[v, ..., 3:] / 255.0)
        panels = [(image, None, f"{SYNSETS.get(synset, synset)} {record.model[:8]}"),
                  (silhouette, "gray", "silhouette"),
                  (voxel_view(voxels.occupancy, pose, K, size), "magma", "GT voxels, same view"),
                  (top_view(hull, voxels.occupancy), None, "GT hull (grey) ⊇ voxels, top")]
        for a, (data, cmap, title) in zip(ax, panels):
            a.imshow(data, cmap=cmap, interpolation="nearest")
            a.set_title(title, fontsize=7)
            a.axis("off")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m psvh.data.preview", description=__doc__.split("\n\n")[0])
    parser.add_argument("root", help="folder holding ShapeNetRendering/ and ShapeNetVox32/")
    parser.add_argument("--out", type=Path, default=Path("sheet.png"))
    parser.add_argument("--per-category", type=int, default=3)
    parser.add_argument("--view", type=int, default=0, help="which rendering of each model")
    args = parser.parse_args(argv)
    try:
        path = contact_sheet(args.root, args.out, args.per_category, args.view)
    except R2N2Error as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"contact sheet → {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
