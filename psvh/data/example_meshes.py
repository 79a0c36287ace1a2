"""Example meshes to try ``python -m psvh.data.prepare`` on, with nothing downloaded: the embedded generator's
objects written as mesh files.

Usage::

    python -m psvh.data.example_meshes OUT --category chair [--count 30] [--seed 0] [--format glb]

Each object is :func:`psvh.data.shapes.generate_shape`'s (generator version 1, the default data's), in its
normalised frame (+y up, front +x, bounding-box centre at the origin, diagonal 1: ShapeNet v1's, so ``prepare``
needs no ``--up`` / ``--front``), its parts concatenated into one mesh as they are (overlapping solids: like CAD
exports, not watertight as a whole), each part's colour (:attr:`Shape.colors <psvh.data.shapes.Shape>`, RGB in
[0, 1], as the renderer takes it) as 8-bit face colours. Files are ``OUT/<category>_<NNN>.<format>``, written
atomically; the same ``--seed`` gives the same files. GLB, PLY and OBJ keep the colours, OFF and STL the geometry
only (``prepare`` renders those grey). The seed stream is not the embedded data's, so these objects are new ones.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import trimesh

from psvh.data.shapes import CATEGORIES, generate_shape
from psvh.io import atomic_write_bytes

FORMATS = ("glb", "ply", "obj", "off", "stl")


def example_mesh(category: str, rng: np.random.Generator) -> trimesh.Trimesh:
    """One generated object of ``category`` as a single mesh with per-face colours (uint8 RGBA)."""
    shape = generate_shape(category, rng)
    parts = []
    for part, colour in zip(shape.parts, shape.colors):
        part = part.copy()
        rgba = np.append(np.clip(np.rint(np.asarray(colour) * 255), 0, 255), 255).astype(np.uint8)
        part.visual = trimesh.visual.ColorVisuals(part, face_colors=np.tile(rgba, (len(part.faces), 1)))
        parts.append(part)
    return trimesh.util.concatenate(parts)


def write_example_meshes(out: str | Path, category: str, count: int = 30, seed: int = 0,
                         fmt: str = "glb") -> list[Path]:
    """``count`` generated objects of ``category`` into folder ``out`` as ``<category>_<NNN>.<fmt>``; returns the
    paths. Deterministic per ``seed``."""
    if category not in CATEGORIES:
        raise ValueError(f"unknown category {category!r}; expected one of {sorted(CATEGORIES)}")
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}; expected one of {FORMATS}")
    out = Path(out)
    # a stream of its own (the trailing 17 sets it apart from the data generator's), one per category
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), sorted(CATEGORIES).index(category), 17]))
    paths = []
    for n in range(int(count)):
        path = out / f"{category}_{n:03d}.{fmt}"
        data = example_mesh(category, rng).export(file_type=fmt)   # OBJ and OFF come as text
        atomic_write_bytes(path, data.encode() if isinstance(data, str) else data)
        paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m psvh.data.example_meshes", description=__doc__.split("\n\n")[0])
    parser.add_argument("out", type=Path, help="folder to write the meshes into")
    parser.add_argument("--category", required=True, choices=sorted(CATEGORIES))
    parser.add_argument("--count", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--format", dest="fmt", choices=FORMATS, default="glb")
    args = parser.parse_args(argv)
    if args.count < 1:
        print("error: --count must be ≥ 1", file=sys.stderr)
        return 2
    paths = write_example_meshes(args.out, args.category, args.count, args.seed, args.fmt)
    print(f"wrote {len(paths)} {args.category} meshes to {args.out}; next: python -m psvh.data.prepare {args.out} "
          f"--out ROOT --category {args.category}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
