"""Read and write ShapeNetVox32 ``model.binvox`` files.

Parsing and run-length coding come from trimesh (``trimesh.exchange.binvox``, ``trimesh.voxel.runlength``);
this module fixes the two conventions that matter for R2N2 (SPEC §6):

* **Axis order.** binvox stores voxels in x-z-y order; :func:`read_binvox` returns ``occupancy[x, y, z]`` in
  the world (ShapeNet v1 model) frame, i.e. binvox_rw's ``fix_coords=True``.
* **Header.** The grid is a cube of side ``scale`` whose low corner is ``min(translate)`` on *every* axis:
  the centre of voxel ``i`` on any axis is ``min(translate) + scale * (i + 0.5) / dim``. Using each axis's own
  translate is wrong for R2N2 files (IoU 0.02–0.19 against the renderings).
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from trimesh.exchange.binvox import parse_binvox
from trimesh.voxel.runlength import dense_to_rle, rle_to_dense

from psvh.io import atomic_write_bytes


class BinvoxError(ValueError):
    """A binvox file that cannot be read; the message names the file."""


@dataclass(frozen=True)
class Voxels:
    """A voxel grid read from a binvox file.

    occupancy: bool array of shape (D, D, D), indexed [x, y, z] in the world frame.
    translate: (3,) header translate (per-axis bounding-box minimum in R2N2 files).
    scale: header scale = side of the cubic grid, world units.
    """

    occupancy: np.ndarray
    translate: np.ndarray
    scale: float

    @property
    def resolution(self) -> int:
        return int(self.occupancy.shape[0])

    @property
    def origin(self) -> float:
        """Low corner of the cubic grid on every axis (world units): ``min(translate)``."""
        return float(np.min(self.translate))

    @property
    def center_offset(self) -> float:
        """World coordinate of the grid centre on every axis, ``origin + scale / 2`` (≈ 0 for R2N2)."""
        return self.origin + self.scale / 2.0


def read_binvox(path: str | os.PathLike, resolution: int | None = 32) -> Voxels:
    """Read ``path`` into :class:`Voxels` (occupancy [x, y, z]); raise :class:`BinvoxError` naming the file.

    ``resolution``: expected grid size (None accepts any cubic grid).
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise BinvoxError(f"{path}: cannot read binvox file ({exc.strerror or exc})") from exc
    try:
        parsed = parse_binvox(io.BytesIO(raw))
        shape = tuple(int(s) for s in parsed.shape)
        dense = rle_to_dense(parsed.rle_data, dtype=bool)
    except Exception as exc:  # trimesh raises IOError/ValueError/IndexError on bad headers or data
        raise BinvoxError(f"{path}: not a valid binvox file ({exc})") from exc
    if len(shape) != 3 or len(set(shape)) != 1:
        raise BinvoxError(f"{path}: grid must be cubic, header says dim {shape}")
    if resolution is not None and shape[0] != resolution:
        raise BinvoxError(f"{path}: expected a {resolution}³ grid, header says dim {shape}; "
                          f"regenerate the voxels at {resolution}³ (ShapeNetVox32)")
    if dense.size != int(np.prod(shape)):
        raise BinvoxError(f"{path}: truncated or corrupt data: {dense.size} voxels decoded, "
                          f"{int(np.prod(shape))} expected")
    d = shape[0]
    # stored x-z-y (y fastest): reshape to [x, z, y], then swap to [x, y, z]
    occupancy = np.ascontiguousarray(dense.reshape(d, d, d).transpose(0, 2, 1))
    return Voxels(occupancy, np.asarray(parsed.translate, dtype=np.float64), float(parsed.scale))


def binvox_to_bytes(occupancy: np.ndarray, translate, scale: float) -> bytes:
    """Encode ``occupancy[x, y, z]`` (bool, cubic) as binvox bytes in x-z-y order."""
    occupancy = np.asarray(occupancy, dtype=bool)
    if occupancy.ndim != 3 or len(set(occupancy.shape)) != 1:
        raise ValueError(f"occupancy must be a cubic 3-D array, got shape {occupancy.shape}")
    flat = np.ascontiguousarray(occupancy.transpose(0, 2, 1)).reshape(-1)
    rle = np.asarray(dense_to_rle(flat, dtype=np.uint8), dtype=np.uint8)
    translate = np.asarray(translate, dtype=np.float64).reshape(3)
    # the header exactly as ShapeNetVox32 writes it (no comment line, 6 significant digits): binvox_rw-style
    # readers used by R2N2 and its peers expect `dim` on the second line
    d = occupancy.shape[0]
    header = (f"#binvox 1\ndim {d} {d} {d}\ntranslate {translate[0]:g} {translate[1]:g} {translate[2]:g}\n"
              f"scale {float(scale):g}\ndata\n")
    return header.encode("ascii") + rle.tobytes()


def write_binvox(path: str | os.PathLike, occupancy: np.ndarray, translate, scale: float) -> None:
    """Write a binvox file atomically (temp file + rename), R2N2 axis order and header convention."""
    atomic_write_bytes(path, binvox_to_bytes(occupancy, translate, scale))
