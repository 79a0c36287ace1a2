"""The README's prediction figure: one row per photo, what ``python -m psvh.predict`` made of it.

Usage::

    python -m psvh.predict.figure IMAGE... --ckpt CKPT --out docs/figures/demo_predictions.png [--workdir DIR]
                                  [--threshold 0.4] [--azimuth 45 --elevation 25] [--distance RATIO]
                                  [--rows 4] [--cell 256] [--crop {alpha,auto,centre}] [--bbox X0 Y0 X1 Y1]
                                  [--category NAME] [--device auto]

The photos are reconstructed by :func:`psvh.predict.cli.main` itself (``--ckpt`` defaults as there), into
``--workdir`` (default: a temp folder, removed afterwards), and each row is read back from its files
(:mod:`psvh.predict.writers`). Columns, each a ``--cell``² square:

1. the photo (EXIF orientation applied, transparency on white), scaled to fit with the square fed to the
   network (``crop_box`` of ``NAME_pose.json``, original pixels, x1/y1 exclusive) drawn in :data:`BOX_RGB`;
   where the square reaches outside the photo the cell shows that part white;
2. the 128² network input as the nets saw it, ``NAME_input.png`` (the square, matted where the automatic crop
   matted it), enlarged nearest-neighbour;
3. S-Net's silhouette, ``NAME_silhouette.png`` (probability as grey: 1 white), enlarged nearest-neighbour;
4. ``NAME.obj`` (the surface at ``--threshold``, unit-grid frame) rendered by :func:`psvh.data.render.render_views`,
   flat-shaded light grey, composited on white: the R2N2 camera of :mod:`psvh.geometry` (degrees; azimuth
   ``--azimuth``, elevation ``--elevation``, looking at the grid centre, +y up, the training field of view), at
   distance ratio ``--distance`` (× 1.75 grid units) or, by default, the nearest one at which the mesh's
   farthest vertex from the centre stays inside the view (so each mesh fills its cell; sizes are not
   comparable between rows). An empty surface gives a white cell reading "empty".

Rows go ``--rows`` to a block, blocks side by side (8 photos: 2 blocks of 4 rows), each under a header naming the
columns. The PNG is written atomically (:mod:`psvh.io`). Exit codes are those of ``python -m psvh.predict``
(1: some photo failed; the figure has the others), and 2 for bad figure arguments.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from psvh.geometry import R2N2_DISTANCE_SCALE
from psvh.io import atomic_write_png
from psvh.predict.images import INPUT_SIZE, expand_inputs, read_photo
from psvh.predict.reconstruct import CROPS, safe_names

BOX_RGB = (230, 30, 60)      # the crop square on the photo
MESH_RGB = (0.8, 0.8, 0.8)   # the rendered surface, before shading
GAP = 4                      # px between cells; 4 × GAP between blocks
FIT_MARGIN = 1.05            # auto distance: the farthest vertex's sphere spans 1 / FIT_MARGIN of the view


def column_labels(azimuth: float, elevation: float) -> tuple[str, ...]:
    """The header of each column (ASCII "x": Pillow's default font has no "²" or "×")."""
    return ("photo, crop square", f"network input {INPUT_SIZE}x{INPUT_SIZE}", "S-Net silhouette",
            f"mesh, az {azimuth:g}° el {elevation:g}°")


def _font(size: int):
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1: the fixed bitmap font
        return ImageFont.load_default()


def text_cell(text: str, width: int, height: int | None = None, fill=(110, 110, 110)) -> Image.Image:
    """A white ``width × height`` (default square) RGB cell with ``text`` centred."""
    height = width if height is None else height
    cell = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(cell)
    font = _font(max(10, min(height // 2, width // max(1, len(text)) * 3 // 2, 18)))
    x0, y0, x1, y1 = draw.textbbox((0, 0), text, font=font)
    draw.text(((width - (x1 - x0)) / 2 - x0, (height - (y1 - y0)) / 2 - y0), text, fill=fill, font=font)
    return cell


def draw_box(image: Image.Image, box, colour=BOX_RGB, width: int = 3) -> Image.Image:
    """A copy of RGB ``image`` with the outline of ``box`` ``[x0, y0, x1, y1]`` (its pixels, x1/y1 exclusive)
    drawn ``width`` px thick inside the box: the pixels in columns ``x0 … x0+width−1`` and ``x1−width … x1−1``
    (and the same rows), clipped to the image; everything else is unchanged."""
    out = image.convert("RGB")
    x0, y0, x1, y1 = (int(v) for v in box)
    ImageDraw.Draw(out).rectangle([x0, y0, x1 - 1, y1 - 1], outline=tuple(colour), width=int(width))
    return out


def photo_cell(photo: Image.Image, crop_box, size: int, colour=BOX_RGB) -> Image.Image:
    """``photo`` and ``crop_box`` (its pixels) scaled together to fit a white ``size``² cell, centred, the box
    drawn on it (:func:`draw_box`, ``size // 85`` px, at least 2); the cell covers the photo and the box."""
    width, height = photo.size
    bx0, by0, bx1, by1 = (int(v) for v in crop_box)
    left, top = min(0, bx0), min(0, by0)
    scale = size / max(max(width, bx1) - left, max(height, by1) - top)
    shown = photo.convert("RGB").resize((max(1, round(width * scale)), max(1, round(height * scale))),
                                        Image.Resampling.LANCZOS)
    extent = (round((max(width, bx1) - left) * scale), round((max(height, by1) - top) * scale))
    ox, oy = (size - extent[0]) // 2 - round(left * scale), (size - extent[1]) // 2 - round(top * scale)
    cell = Image.new("RGB", (size, size), (255, 255, 255))
    cell.paste(shown, (ox, oy))
    box = [ox + round(bx0 * scale), oy + round(by0 * scale), ox + round(bx1 * scale), oy + round(by1 * scale)]
    return draw_box(cell, box, colour, max(2, size // 85))


def enlarged(image: Image.Image, size: int) -> Image.Image:
    """``image`` as RGB ``size``², nearest-neighbour (the network's pixels stay visible)."""
    return image.convert("RGB").resize((size, size), Image.Resampling.NEAREST)


def fit_distance_ratio(mesh, image_size: int, margin: float = FIT_MARGIN) -> float:
    """The R2N2 distance ratio at which a sphere round the grid centre through ``mesh``'s farthest vertex spans
    ``1 / margin`` of the view's narrower half-angle (``tan = (S/2) / f``, :func:`psvh.data.render.focal_length`)."""
    from psvh.data.render import focal_length

    radius = float(np.linalg.norm(np.asarray(mesh.vertices, np.float64), axis=1).max())
    half = math.atan(image_size / 2 / focal_length(image_size))
    return margin * radius / math.sin(half) / R2N2_DISTANCE_SCALE


def mesh_cell(mesh, size: int, azimuth: float = 45.0, elevation: float = 25.0,
              distance_ratio: float | None = None) -> Image.Image:
    """``mesh`` (unit-grid frame) rendered ``size``² by :func:`psvh.data.render.render_views` from the R2N2
    camera at ``azimuth``, ``elevation`` (degrees) and ``distance_ratio`` (None: :func:`fit_distance_ratio`),
    :data:`MESH_RGB` per face, composited on white. None or a mesh without faces: :func:`text_cell` "empty"."""
    if mesh is None or len(mesh.faces) == 0:
        return text_cell("empty", size)
    from psvh.data.render import render_views

    ratio = fit_distance_ratio(mesh, size) if distance_ratio is None else float(distance_ratio)
    rgba = render_views(mesh, MESH_RGB, [(azimuth, elevation, ratio)], image_size=size)[0].astype(np.float32)
    alpha = rgba[..., 3:] / 255.0
    return Image.fromarray((rgba[..., :3] * alpha + 255.0 * (1.0 - alpha) + 0.5).astype(np.uint8))


def row_cells(folder: Path, name: str, size: int, azimuth: float = 45.0, elevation: float = 25.0,
              distance_ratio: float | None = None) -> list[Image.Image]:
    """The four cells of output ``name`` in ``folder`` (``NAME_pose.json``, ``NAME_input.png``,
    ``NAME_silhouette.png``, ``NAME.obj``, and the photo its ``source`` names)."""
    import trimesh

    record = json.loads((folder / f"{name}_pose.json").read_text())
    photo = read_photo(record["source"]).rgb
    with Image.open(folder / f"{name}_input.png") as network_input, \
            Image.open(folder / f"{name}_silhouette.png") as silhouette:
        network_input.load()
        silhouette.load()
    mesh = trimesh.load(folder / f"{name}.obj", file_type="obj", force="mesh")
    return [photo_cell(photo, record["crop_box"], size), enlarged(network_input, size), enlarged(silhouette, size),
            mesh_cell(mesh, size, azimuth, elevation, distance_ratio)]


def assemble(rows: list[list[Image.Image]], labels: tuple[str, ...] | None = None, rows_per_block: int = 4,
             gap: int = GAP) -> Image.Image:
    """The grid: ``rows`` (each a list of equal-sized cells, the same count per row) in blocks of
    ``rows_per_block`` placed left to right, ``gap`` px between cells, ``4·gap`` between blocks, white; with
    ``labels`` (one per column) a header of height ``cell_height // 8`` (at least 14) above each block."""
    if not rows:
        raise ValueError("assemble: no rows")
    columns = len(rows[0])
    cw, ch = rows[0][0].size
    blocks = math.ceil(len(rows) / rows_per_block)
    per_block = min(rows_per_block, len(rows))
    header = 0 if labels is None else max(14, ch // 8)
    block_width = columns * cw + (columns - 1) * gap
    grid = Image.new("RGB", (blocks * block_width + (blocks - 1) * 4 * gap, header + per_block * ch
                             + (per_block - 1) * gap), (255, 255, 255))
    for b in range(blocks):
        x = b * (block_width + 4 * gap)
        for c, label in enumerate(labels or ()):
            grid.paste(text_cell(label, cw, header, fill=(0, 0, 0)), (x + c * (cw + gap), 0))
        for r, cells in enumerate(rows[b * rows_per_block:(b + 1) * rows_per_block]):
            if len(cells) != columns:
                raise ValueError(f"assemble: a row of {len(cells)} cells, expected {columns}")
            for c, cell in enumerate(cells):
                grid.paste(cell, (x + c * (cw + gap), header + r * (ch + gap)))
    return grid


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m psvh.predict.figure", description=__doc__.split("\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("images", nargs="+", metavar="IMAGE", help="PNG/JPEG files, or folders of them")
    parser.add_argument("--ckpt", type=Path, help="checkpoint (default: as python -m psvh.predict)")
    parser.add_argument("--out", type=Path, required=True, help="the PNG to write")
    parser.add_argument("--workdir", type=Path, help="where python -m psvh.predict writes (default: a temp folder)")
    parser.add_argument("--threshold", type=float, default=0.4, help="occupancy threshold of the mesh")
    parser.add_argument("--azimuth", type=float, default=45.0, help="render azimuth, degrees (R2N2 camera)")
    parser.add_argument("--elevation", type=float, default=25.0, help="render elevation, degrees")
    parser.add_argument("--distance", type=float, metavar="RATIO",
                        help="render distance ratio (× 1.75 grid units; default: fit each mesh)")
    parser.add_argument("--rows", type=int, default=4, help="rows per block; blocks go side by side")
    parser.add_argument("--cell", type=int, default=256, help="cell side in px")
    parser.add_argument("--crop", choices=CROPS, default="auto", help="as python -m psvh.predict")
    parser.add_argument("--bbox", type=int, nargs=4, metavar=("X0", "Y0", "X1", "Y1"), help="as python -m psvh.predict")
    parser.add_argument("--category", help="as python -m psvh.predict")
    parser.add_argument("--device", default="auto", help="as python -m psvh.predict")
    args = parser.parse_args(argv)
    if args.rows < 1 or args.cell < 32 or (args.distance is not None and args.distance <= 0):
        print("error: need --rows ≥ 1, --cell ≥ 32 and --distance > 0", file=sys.stderr)
        return 2
    from psvh.predict.cli import main as predict

    with tempfile.TemporaryDirectory(prefix="psvh_figure_") as tmp:
        folder = args.workdir or Path(tmp)
        options = ["--out", str(folder), "--threshold", str(args.threshold), "--crop", args.crop,
                   "--device", args.device]
        options += ["--ckpt", str(args.ckpt)] * (args.ckpt is not None)
        options += ["--bbox", *map(str, args.bbox)] if args.bbox else []
        options += ["--category", args.category] if args.category is not None else []
        started = time.time()
        rc = predict([*args.images, *options])
        if rc == 2:
            return rc
        paths = expand_inputs(args.images)
        rows = []
        for path, name in zip(paths, safe_names(paths)):
            pose = folder / f"{name}_pose.json"
            if pose.is_file() and pose.stat().st_mtime >= started - 1.0:  # not a file left by an earlier run
                rows.append(row_cells(folder, name, args.cell, args.azimuth, args.elevation, args.distance))
        if not rows:
            print("error: no photo was reconstructed; no figure", file=sys.stderr)
            return 1
    atomic_write_png(args.out, assemble(rows, column_labels(args.azimuth, args.elevation), args.rows), optimize=True)
    print(f"figure: {len(rows)} rows of {len(rows[0])} cells ({math.ceil(len(rows) / args.rows)} blocks) → {args.out}")
    return rc


if __name__ == "__main__":
    sys.exit(main())
