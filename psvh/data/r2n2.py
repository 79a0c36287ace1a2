"""Reader for any tree in the 3D-R2N2 on-disk layout (SPEC §6), real or generated::

    ROOT/ShapeNetRendering/<synset>/<model>/rendering/{00..23}.png, rendering_metadata.txt, renderings.txt
    ROOT/ShapeNetVox32/<synset>/<model>/model.binvox

Every reading error is a :class:`R2N2Error` whose message starts with the offending path.
Cameras and poses: :mod:`psvh.geometry`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from psvh.data.binvox import BinvoxError, Voxels, read_binvox

SYNSETS = {"02691156": "airplane", "02958343": "car", "03001627": "chair", "04256520": "couch",
           "02828884": "bench", "02933112": "cabinet", "03211117": "display", "03636649": "lamp",
           "03691459": "speaker", "04090263": "rifle", "04379243": "table", "04401088": "telephone",
           "04530566": "watercraft"}
CATEGORY_TO_SYNSET = {name: synset for synset, name in SYNSETS.items()}
CATEGORY_TO_SYNSET["sofa"] = "04256520"
RENDERING_DIR, VOXEL_DIR = "ShapeNetRendering", "ShapeNetVox32"
ALPHA_THRESHOLD = 127  # silhouette = alpha > 127
IMAGE_SIZE = 137

R2N2_OBJECT_SIDE = 88
"""Median longer side, in pixels, of an R2N2 object's silhouette (``alpha > 127``) bounding box in its view.

Measured with :func:`psvh.predict.autocrop.object_sides` on the renderings: the 168 views of the 7 ShapeNet
models in ``../shared/data/r2n2_real`` (one per category, 24 views each): median 88 px (10th / 90th percentile
64 / 114); the 480 views of a generated tree (``psvh.data.generate``, 5 models of each of the 4 categories, seed 0):
median 88 px (66 / 111). Training crops the 137² rendering to its centred 128² without rescaling, so the object
spans 88 px of the 128² network input; ``tests/predict/test_autocrop.py`` re-measures it where the real
renderings are present."""

R2N2_CENTRE_OFFSET = (0.0, -0.06)
"""Where an R2N2 view's centre lies from its object's box centre, ``(x right, y down)`` in units of the box's
longer side: the camera looks at the bounding-box centre from 25–30° above, and perspective stretches the
box further below that point than above it, so the object sits low in the frame. The nets learn this
convention (V-Net reads a shifted picture as a shifted shape), so a crop around a found box keeps it
(:func:`psvh.predict.autocrop.margin_squares`). Measured on the renderings (the point is the centre of the
centred 128² crop; medians of x, y): the 168 views of ``../shared/data/r2n2_real``: (−0.005, −0.046); the
6,912 views of the training split of the default generated tree (288 models, seed 0): (−0.005, −0.069); the
value is y rounded between the two. On the crop benchmark's oracle boxes (``python -m psvh.predict.crop_bench``,
the default ``make run`` model; README: Predict) the square centred on the box gives 0.845 of the reference,
with this offset 0.936."""

R2N2_FILL = R2N2_OBJECT_SIDE / 128
"""Fraction (0.6875) of the 128² input's side that the object's longer side spans in training: the square crop
around an object box of longer side L has side ``ceil(L / R2N2_FILL)`` ≈ 1.45·L
(:func:`psvh.predict.autocrop.margin_squares`)."""


class R2N2Error(ValueError):
    """A file of an R2N2 tree that cannot be used; the message names the file and what is wrong."""


@dataclass(frozen=True)
class Problem:
    path: str
    error: str


@dataclass
class ModelRecord:
    """One model of an R2N2 tree: where its files are (nothing read yet)."""

    synset: str
    model: str
    rendering_dir: Path
    voxel_path: Path
    image_names: list[str] = field(default_factory=list)

    @property
    def metadata_path(self) -> Path:
        return self.rendering_dir / "rendering_metadata.txt"

    @property
    def category(self) -> str:
        return SYNSETS.get(self.synset, self.synset)


def read_metadata(path: str | os.PathLike, views: int | None = None) -> np.ndarray:
    """``rendering_metadata.txt`` → float64 array (V, 5): azimuth, elevation, in_plane, distance_ratio, fov
    (degrees; distance_ratio unitless). ``views``: expected number of lines (None: any)."""
    path = Path(path)
    try:
        lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    except (OSError, UnicodeDecodeError) as exc:
        raise R2N2Error(f"{path}: cannot read metadata ({exc})") from exc
    rows = []
    for n, line in enumerate(lines, 1):
        fields = line.split()
        try:
            values = [float(x) for x in fields]
        except ValueError:
            raise R2N2Error(f"{path}: line {n} is not numeric: {line.strip()!r}") from None
        if len(values) < 4:
            raise R2N2Error(f"{path}: line {n} has {len(values)} fields, expected 5 "
                            "(azimuth elevation in_plane distance_ratio fov)")
        if not np.all(np.isfinite(values)):
            raise R2N2Error(f"{path}: line {n} has a non-finite value: {line.strip()!r}")
        rows.append((values + [25.0])[:5])
    if not rows:
        raise R2N2Error(f"{path}: metadata is empty")
    if views is not None and len(rows) < views:
        raise R2N2Error(f"{path}: {len(rows)} metadata lines for {views} renderings")
    meta = np.asarray(rows, dtype=np.float64)
    if np.any(meta[:, 3] <= 0):
        raise R2N2Error(f"{path}: distance_ratio must be > 0")
    return meta


def read_rendering_list(rendering_dir: str | os.PathLike) -> list[str]:
    """PNG names of a model, from ``renderings.txt`` (or the sorted ``*.png`` files when it is absent)."""
    rendering_dir = Path(rendering_dir)
    listing = rendering_dir / "renderings.txt"
    if listing.is_file():
        try:
            names = [ln.strip() for ln in listing.read_text().splitlines() if ln.strip()]
        except (OSError, UnicodeDecodeError) as exc:
            raise R2N2Error(f"{listing}: cannot read ({exc})") from exc
    else:
        names = sorted(p.name for p in rendering_dir.glob("*.png"))
    if not names:
        raise R2N2Error(f"{rendering_dir}: no renderings listed")
    return names


def read_rgba(path: str | os.PathLike, size: int | None = IMAGE_SIZE) -> np.ndarray:
    """An RGBA rendering → uint8 (H, W, 4). Raises if unreadable, without alpha, or not ``size``² pixels."""
    path = Path(path)
    try:
        with Image.open(path) as im:
            im.load()
            mode, image = im.mode, im
            if mode not in ("RGBA", "LA") and not (mode == "P" and "transparency" in im.info):
                raise R2N2Error(f"{path}: image has no alpha channel (mode {mode}); R2N2 renderings are RGBA "
                                "with a transparent background")
            array = np.asarray(image.convert("RGBA"))
    except R2N2Error:
        raise
    except (OSError, UnidentifiedImageError, SyntaxError, ValueError) as exc:
        raise R2N2Error(f"{path}: unreadable or truncated PNG ({exc})") from exc
    if size is not None and array.shape[:2] != (size, size):
        raise R2N2Error(f"{path}: image is {array.shape[1]}×{array.shape[0]}, expected {size}×{size}")
    return array


def rgba_to_image_and_silhouette(rgba: np.ndarray, background: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """RGBA uint8 (H, W, 4) → RGB float32 (H, W, 3) in [0, 1] composited on a plain ``background`` grey
    level, and silhouette bool (H, W) = alpha > 127."""
    rgb = rgba[..., :3].astype(np.float32) / 255.0
    alpha = rgba[..., 3:4].astype(np.float32) / 255.0
    image = rgb * alpha + background * (1.0 - alpha)
    return image, rgba[..., 3] > ALPHA_THRESHOLD


def read_voxels(record: ModelRecord) -> Voxels:
    try:
        return read_binvox(record.voxel_path)
    except BinvoxError as exc:
        raise R2N2Error(str(exc)) from exc


def load_model_views(record: ModelRecord, image_size: int = IMAGE_SIZE) -> tuple[Voxels, np.ndarray, np.ndarray]:
    """Read and validate everything of one model: (voxels, metadata float (V, 5), rgba uint8 (V, H, W, 4)),
    V = ``len(record.image_names)``.

    Raises :class:`R2N2Error` naming the first bad file; :func:`psvh.data.doctor.check_model` collects all of
    them.
    """
    voxels = read_voxels(record)
    meta = read_metadata(record.metadata_path, views=len(record.image_names))
    rgba = np.stack([read_rgba(record.rendering_dir / name, image_size) for name in record.image_names])
    return voxels, meta, rgba


def load_model_views_or_problem(record: ModelRecord) -> tuple[tuple | None, Problem | None]:
    """:func:`load_model_views`, with its error as a :class:`Problem` instead: ``(views, None)`` or
    ``(None, Problem(bad path, what is wrong))``, for loaders that collect every bad model before failing."""
    try:
        return load_model_views(record), None
    except R2N2Error as exc:
        path, _, error = str(exc).partition(": ")
        return None, Problem(path, error)


def scan_tree(root: str | os.PathLike, synsets: list[str] | None = None,
              check_files: bool = True) -> tuple[list[ModelRecord], list[Problem]]:
    """List the models of an R2N2 tree, and the problems found without reading pixel data.

    A model is listed when its rendering folder, metadata, listed PNGs and binvox file all exist; otherwise
    each missing file is a :class:`Problem`. ``synsets``: restrict to these synsets (ids or category names).
    Raises :class:`R2N2Error` when ``root`` is not an R2N2 tree at all.
    """
    root = Path(root)
    render_root, voxel_root = root / RENDERING_DIR, root / VOXEL_DIR
    if not root.is_dir():
        raise R2N2Error(f"{root}: dataset root does not exist; point data.root at a folder that holds "
                        f"{RENDERING_DIR}/ and {VOXEL_DIR}/")
    if not render_root.is_dir() or not voxel_root.is_dir():
        raise R2N2Error(f"{root}: not an R2N2 tree, expected {RENDERING_DIR}/ and {VOXEL_DIR}/ inside it")
    wanted = None if synsets is None else {CATEGORY_TO_SYNSET.get(s, s) for s in synsets}
    records: list[ModelRecord] = []
    problems: list[Problem] = []
    synset_dirs = sorted(p for p in render_root.iterdir() if p.is_dir() and not p.name.startswith("."))
    for synset_dir in synset_dirs:
        if wanted is not None and synset_dir.name not in wanted:
            continue
        model_dirs = sorted(p for p in synset_dir.iterdir() if p.is_dir() and not p.name.startswith("."))
        if not model_dirs:
            problems.append(Problem(str(synset_dir), "empty category: no model folders"))
        for model_dir in model_dirs:
            record = ModelRecord(synset_dir.name, model_dir.name, model_dir / "rendering",
                                 voxel_root / synset_dir.name / model_dir.name / "model.binvox")
            bad = []
            if not record.voxel_path.is_file():
                bad.append(Problem(str(record.voxel_path), "missing voxels (model.binvox) for a rendered model"))
            if not record.metadata_path.is_file():
                bad.append(Problem(str(record.metadata_path), "missing rendering_metadata.txt"))
            try:
                record.image_names = read_rendering_list(record.rendering_dir)
            except R2N2Error as exc:
                bad.append(Problem(str(record.rendering_dir), str(exc).split(": ", 1)[-1]))
            if check_files:
                bad += [Problem(str(record.rendering_dir / n), "missing rendering listed in renderings.txt")
                        for n in record.image_names if not (record.rendering_dir / n).is_file()]
            problems += bad
            if not bad:
                records.append(record)
    if wanted is not None:
        for synset in sorted(wanted - {p.name for p in synset_dirs}):
            problems.append(Problem(str(render_root / synset), "requested category not in the tree"))
    return records, problems
