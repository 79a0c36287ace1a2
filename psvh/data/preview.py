"""``python -m psvh.data.preview ROOT --out sheet.png``: a contact sheet of an R2N2 tree.

Per category a few objects, one row each: the rendering, its silhouette (alpha > 127), the GT voxels
projected into the same view (shaded by depth), and the GT visual hull from the PSVH layer seen from above
(grey) with the GT voxels inside it (red) — the hull must contain the object; the grey margin is what a
single view cannot carve away.

``python -m psvh.data.preview --compare --versions 1,2 --real DIR --models 2 --seed 0 --out sheet.png``: the
generated-vs-real sheet (``docs/figures/sim_to_real_views.png``), with no tree written: one labelled row per
generator version (per category ``--models`` models built in memory by :func:`psvh.data.generate.build_model`,
the same pixels as that seed's tree, view ``--view``), then the real renderings of the R2N2 tree ``--real``
(one view of every model folder, read at run time; wrapped onto further rows when there are more models than
columns), all composited on white. Without ``--real`` the real row is left out, with a note.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageDraw, ImageFont

from psvh.data.r2n2 import (ALPHA_THRESHOLD, RENDERING_DIR, SYNSETS, R2N2Error, load_model_views, read_rendering_list,
                            read_rgba, rgba_to_image_and_silhouette, scan_tree)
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


# ------------------------------------------------------------------------------------ generated vs real
COMPARE_CATEGORIES = ("car", "airplane", "chair", "couch")
LABEL_HEIGHT = 14  # pixels of the label strip above each row


def _on_white(rgba: np.ndarray, size: int) -> np.ndarray:
    """uint8 RGB (size, size, 3) of an RGBA rendering composited on white (resized when it is not size²)."""
    image, _ = rgba_to_image_and_silhouette(rgba, background=1.0)
    rgb = np.clip(np.round(image * 255.0), 0, 255).astype(np.uint8)
    if rgb.shape[:2] != (size, size):
        rgb = np.asarray(Image.fromarray(rgb).resize((size, size), Image.Resampling.LANCZOS))
    return rgb


def generated_row(version: int, categories, models: int, seed: int, view: int, image_size: int) -> list:
    """View ``view`` of models 0..models-1 of each category, built in memory by generator ``version``: a list of
    RGB uint8 (image_size², 3), category by category; the pixels of that seed's generated tree."""
    from psvh.data.generate import _resolve_categories, build_model

    cells = []
    for synset in _resolve_categories(list(categories)):
        for index in range(models):
            # views are drawn in order from their own stream, so view `view` of a (view + 1)-view build is
            # the same image as in the full 24-view tree
            _, _, images, _ = build_model(synset, index, seed, views=view + 1, image_size=image_size,
                                          version=version)
            cells.append(_on_white(images[view], image_size))
    return cells


def real_cells(root: str | Path, view: int, image_size: int, first=COMPARE_CATEGORIES) -> tuple[list, list[str]]:
    """One rendering (``view``, else the last listed) of every model folder of the R2N2 tree ``root``, on white:
    (RGB cells, their category names). The synsets of ``first`` come first in that order, the others after by
    synset id. Needs only ``ShapeNetRendering/``; raises :class:`R2N2Error` when nothing is readable."""
    render_root = Path(root) / RENDERING_DIR
    if not render_root.is_dir():
        raise R2N2Error(f"{root}: not an R2N2 tree, expected {RENDERING_DIR}/ inside it")
    from psvh.data.r2n2 import CATEGORY_TO_SYNSET

    order = {CATEGORY_TO_SYNSET.get(c, c): i for i, c in enumerate(first)}
    synsets = sorted((p for p in render_root.iterdir() if p.is_dir() and not p.name.startswith(".")),
                     key=lambda p: (order.get(p.name, len(order)), p.name))
    cells, names = [], []
    for synset_dir in synsets:
        for model_dir in sorted(p for p in synset_dir.iterdir() if p.is_dir() and not p.name.startswith(".")):
            rendering = read_rendering_list(model_dir / "rendering")
            rgba = read_rgba(model_dir / "rendering" / rendering[min(view, len(rendering) - 1)], size=None)
            cells.append(_on_white(rgba, image_size))
            names.append(SYNSETS.get(synset_dir.name, synset_dir.name))
    if not cells:
        raise R2N2Error(f"{root}: no model folders under {RENDERING_DIR}/")
    return cells, names


def compare_sheet(out: str | Path, versions=(1, 2), real: str | Path | None = None, models: int = 2,
                  seed: int = 0, categories=COMPARE_CATEGORIES, view: int = 0, image_size: int = 137) -> Path:
    """The generated-vs-real contact sheet (module docstring): one labelled row per generator version, then the
    real renderings of ``real`` (skipped when None), image_size² cells on white; width = columns × image_size
    with columns = len(categories) × models, each row LABEL_HEIGHT + image_size tall. Deterministic bytes."""
    if models < 1:
        raise ValueError(f"models must be >= 1, got {models}")
    categories = list(categories)
    columns = len(categories) * models
    rows: list[tuple[str, list]] = []
    for version in versions:
        label = f"generator v{version} (seed {seed}, view {view}, {models} per category: {', '.join(categories)})"
        rows.append((label, generated_row(version, categories, models, seed, view, image_size)))
    if real is not None:
        cells, names = real_cells(real, view, image_size, first=categories)
        for start in range(0, len(cells), columns):
            shown = list(dict.fromkeys(names[start:start + columns]))
            rows.append((f"real R2N2 ({', '.join(shown)})", cells[start:start + columns]))
    cell = LABEL_HEIGHT + image_size
    sheet = Image.new("RGB", (columns * image_size, len(rows) * cell), "white")
    draw = ImageDraw.Draw(sheet)
    font = ImageFont.load_default()
    for r, (label, cells) in enumerate(rows):
        draw.text((3, r * cell + 1), label, fill=(0, 0, 0), font=font)
        for c, rgb in enumerate(cells):
            sheet.paste(Image.fromarray(rgb), (c * image_size, r * cell + LABEL_HEIGHT))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out, format="PNG", optimize=True)  # no metadata chunks: same bytes for the same arguments
    return out


def _versions(text: str) -> list[int]:
    from psvh.data.version import check_version

    try:
        return [check_version(v.strip()) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m psvh.data.preview", description=__doc__.split("\n\n")[0])
    parser.add_argument("root", nargs="?", help="folder holding ShapeNetRendering/ and ShapeNetVox32/")
    parser.add_argument("--out", type=Path, default=Path("sheet.png"))
    parser.add_argument("--per-category", type=int, default=3)
    parser.add_argument("--view", type=int, default=0, help="which rendering of each model")
    compare = parser.add_argument_group("generated vs real (--compare; no ROOT, nothing written but --out)")
    compare.add_argument("--compare", action="store_true",
                         help="one row per generator version built in memory, then the real renderings")
    compare.add_argument("--versions", type=_versions, default=[1, 2], help="comma-separated (default 1,2)")
    compare.add_argument("--real", type=Path, default=None, help="a real R2N2 tree (default: no real row)")
    compare.add_argument("--models", type=int, default=2, help="models per category and version")
    compare.add_argument("--seed", type=int, default=0, help="dataset seed of the generated models")
    compare.add_argument("--categories", default=",".join(COMPARE_CATEGORIES), help="comma-separated names")
    compare.add_argument("--image-size", type=int, default=137, help="pixels per cell side (R2N2: 137)")
    args = parser.parse_args(argv)
    if args.view < 0:
        parser.error("--view must be >= 0")
    if args.compare:
        if args.root is not None:
            parser.error("--compare takes no ROOT (the real tree is --real)")
        if args.models < 1:
            parser.error("--models must be >= 1")
        if args.real is None:
            print("note: no --real tree given, the sheet has no real R2N2 row")
        try:
            categories = [c.strip() for c in args.categories.split(",") if c.strip()]
            path = compare_sheet(args.out, args.versions, args.real, args.models, args.seed, categories, args.view,
                                 args.image_size)
        except (R2N2Error, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        print(f"comparison sheet → {path}")
        return 0
    if args.root is None:
        parser.error("ROOT is required (or --compare)")
    try:
        path = contact_sheet(args.root, args.out, args.per_category, args.view)
    except R2N2Error as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"contact sheet → {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
