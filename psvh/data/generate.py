"""Generate the embedded synthetic dataset in the exact 3D-R2N2 on-disk layout (SPEC §6).

::

    python -m psvh.data.generate --root DIR --models-per-category 8 --seed 0 [--workers K]
                                 [--categories car,airplane,chair,couch] [--views 24] [--version 1]

writes, per model, ``ROOT/ShapeNetRendering/<synset>/<id>/rendering/{00..23.png, rendering_metadata.txt,
renderings.txt}`` and ``ROOT/ShapeNetVox32/<synset>/<id>/model.binvox``, then ``ROOT/split.json`` (3D-R2N2
protocol) and ``ROOT/dataset.json`` (generator parameters, ``version`` among them).

* **Versioned** (``data.generate.version``, :data:`VERSIONS`): 1 (the default) renders flat colours under one
  light, byte-identical to the generator before versions existed; 2 renders materials, textures, specular
  highlights, three lights and smooth normals (:mod:`psvh.data.materials`) on the shapes of
  :func:`psvh.data.shapes.generate_shape` ``(version=2)``. A tree holds one version (``dataset.json``).

* **Deterministic**: every model draws from its own ``SeedSequence((seed, synset, index))`` and PNGs are
  encoded by Pillow without metadata, so the files are byte-identical for a given seed whatever ``workers``.
* **Resumable**: a model is built in ``ROOT/.psvh_tmp/`` and moved into place by two renames, the voxel
  folder first and the rendering folder last. A model is complete when both folders exist; a voxel folder
  without its rendering folder (an interrupted run) is discarded and rebuilt. ``split.json`` is written
  last, so its presence marks a complete dataset. Two runs must not write into the same root at once.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import multiprocessing
import os
import shutil
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np
from PIL import Image
from tqdm import tqdm

from psvh.data import materials
from psvh.data.binvox import write_binvox
from psvh.data.render import random_light, render_views
from psvh.data.shapes import CATEGORIES, SYNSET_TO_NAME, generate_shape
from psvh.data.split import split_ids
from psvh.data.version import VERSIONS, check_shapes, check_version
from psvh.data.voxelize import voxelize
from psvh.io import atomic_write_text

N_VIEWS = 24
IMAGE_SIZE = 137
TMP_DIR = ".psvh_tmp"
PROTOCOL = ("3d-r2n2: per category, model ids sorted; first 80% train, rest test; "
            "val = last 10% (at least 1) of the train ids, removed from train")


# --------------------------------------------------------------------------------------------- one model
def model_id(seed: int, synset: str, index: int) -> str:
    """32-hex-character model id, a deterministic function of (seed, synset, index)."""
    return hashlib.md5(f"psvh-synthetic/{seed}/{synset}/{index}".encode()).hexdigest()


def sample_views(rng: np.random.Generator, n: int) -> list[tuple[float, float, float]]:
    """R2N2 view distribution: azimuth U[0,360), elevation U[25,30], distance_ratio U[0.65,0.95] (degrees)."""
    return [(float(rng.uniform(0, 360)), float(rng.uniform(25, 30)), float(rng.uniform(0.65, 0.95)))
            for _ in range(n)]


def metadata_text(views) -> str:
    """``rendering_metadata.txt``: ``azimuth elevation 0 distance_ratio 25`` per line, like the real files."""
    return "".join(f"{az:.12g} {el:.12g} 0 {dr:.12g} 25\n" for az, el, dr in views)


def png_bytes(rgba: np.ndarray) -> bytes:
    """Deterministic PNG encoding (no metadata chunks) of a uint8 (H, W, 4) image."""
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgba)).save(buf, format="PNG", compress_level=6)
    return buf.getvalue()


def model_streams(seed: int, synset: str, index: int, version: int = 1) -> list[np.random.SeedSequence]:
    """The random streams of one model: shape, views, lights, and for version 2 materials (children of
    ``SeedSequence((seed, synset, index))``; ``spawn(4)``'s first three are ``spawn(3)``'s)."""
    return np.random.SeedSequence([int(seed), int(synset), int(index)]).spawn(3 if version == 1 else 4)


def build_model(synset: str, index: int, seed: int, views: int = N_VIEWS, image_size: int = IMAGE_SIZE,
                version: int = 1, shapes: str | None = None):
    """Generate one model in memory: (shape, view list, images (V, H, W, 4) uint8, (occupancy, translate, scale)).

    Streams: :func:`model_streams` (version 2's shape and cameras are drawn as version 1's).
    """
    version = check_version(version)
    grammar = check_shapes(shapes, version) is None
    streams = model_streams(seed, synset, index, version)
    ss_shape, ss_views, ss_light = streams[:3]
    shape = generate_shape(synset, np.random.default_rng(ss_shape), version=version, grammar=grammar)
    cams = sample_views(np.random.default_rng(ss_views), views)
    lrng = np.random.default_rng(ss_light)
    if version == 1:
        lights = [random_light(lrng, az, el) for az, el, _ in cams]
        images = render_views(shape.parts, shape.colors, cams, image_size=image_size, lights=lights)
    else:
        lights = [materials.random_lights(lrng, az, el) for az, el, _ in cams]
        look = materials.appearance_for(shape, synset, np.random.default_rng(streams[3]))
        images = render_views(shape.parts, None, cams, image_size=image_size, lights=lights, appearance=look)
    return shape, cams, images, voxelize(shape.parts)


def _model_dirs(root: Path, synset: str, mid: str) -> tuple[Path, Path]:
    return root / "ShapeNetRendering" / synset / mid, root / "ShapeNetVox32" / synset / mid


def is_complete(root: Path, synset: str, mid: str) -> bool:
    ren, vox = _model_dirs(root, synset, mid)
    return (ren / "rendering" / "renderings.txt").is_file() and (vox / "model.binvox").is_file()


def write_model(root: str | os.PathLike, synset: str, index: int, seed: int, views: int = N_VIEWS,
                image_size: int = IMAGE_SIZE, version: int = 1, shapes: str | None = None) -> str:
    """Build and write one model unless it is already complete; return its id."""
    root = Path(root)
    mid = model_id(seed, synset, index)
    if is_complete(root, synset, mid):
        return mid
    _, cams, images, (occ, translate, scale) = build_model(synset, index, seed, views, image_size, version, shapes)
    write_model_files(root, synset, mid, cams, images, occ, translate, scale)
    return mid


def write_model_files(root: Path, synset: str, mid: str, cams, images, occ, translate, scale) -> None:
    """One model's files in the R2N2 layout: built in ROOT/.psvh_tmp, then the voxel folder renamed into place,
    then the rendering folder (last: its presence marks the model complete). Used by :mod:`psvh.data.prepare`
    too."""
    tmp = root / TMP_DIR / f"{synset}_{mid}"
    if tmp.exists():
        shutil.rmtree(tmp)
    rdir = tmp / "render" / "rendering"
    rdir.mkdir(parents=True)
    names = [f"{i:02d}.png" for i in range(len(cams))]
    for name, img in zip(names, images):
        (rdir / name).write_bytes(png_bytes(img))
    (rdir / "rendering_metadata.txt").write_text(metadata_text(cams))
    (rdir / "renderings.txt").write_text("".join(n + "\n" for n in names))
    write_binvox(tmp / "vox" / "model.binvox", occ, translate, scale)

    final_ren, final_vox = _model_dirs(root, synset, mid)
    for d in (final_ren, final_vox):  # leftovers of an interrupted run
        if d.exists():
            shutil.rmtree(d)
        d.parent.mkdir(parents=True, exist_ok=True)
    os.rename(tmp / "vox", final_vox)
    os.rename(tmp / "render", final_ren)   # last: its presence marks the model complete
    shutil.rmtree(tmp)


# --------------------------------------------------------------------------------------------- dataset
def _resolve_categories(categories) -> list[str]:
    if categories is None:
        return list(CATEGORIES.values())
    if isinstance(categories, str):
        categories = [c for c in categories.split(",") if c.strip()]
    synsets = []
    for c in categories:
        c = c.strip()
        s = CATEGORIES.get(c, c)
        if s not in SYNSET_TO_NAME:
            raise ValueError(f"unknown category {c!r}; expected names {sorted(CATEGORIES)} "
                             f"or synsets {sorted(SYNSET_TO_NAME)}")
        if s not in synsets:
            synsets.append(s)
    return synsets


def _write_json_atomic(path: Path, obj) -> None:
    """``obj`` as indented JSON, written by :func:`psvh.io.atomic_write_text` (temp file, fsync, rename)."""
    atomic_write_text(path, json.dumps(obj, indent=2) + "\n")


def render_worker_context():
    """The start method of rendering worker processes: never ``fork``. Rendering runs torch (psvh.geometry's
    camera), and a child forked after the parent's OpenMP threads ran waits forever at its first parallel
    region; forkserver workers (spawn where it is absent) start clean."""
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")


def generate_dataset(root: str | os.PathLike, models_per_category: int, seed: int = 0, workers: int = 1,
                     categories=None, progress: bool = True, views: int = N_VIEWS,
                     image_size: int = IMAGE_SIZE, version: int = 1, shapes: str | None = None) -> Path:
    """Generate (or finish) the synthetic dataset under ``root``; return ``root`` as a Path.

    categories: names ("car") or synsets ("02958343"), a list or a comma-separated string; None = all four.
    workers: processes (1 = in this process). Output bytes do not depend on it.
    version: the generator version, one of :data:`VERSIONS` (``data.generate.version``).
    shapes: None (the version's own) or "v1" (version 1's shapes under version 2's appearance;
        ``data.generate.shapes``); recorded in dataset.json when set.
    """
    version = check_version(version)
    shapes = check_shapes(shapes, version)
    if models_per_category < 1:
        raise ValueError(f"models_per_category must be >= 1, got {models_per_category}")
    if views < 1:
        raise ValueError(f"views must be >= 1, got {views}")
    root = Path(root)
    synsets = _resolve_categories(categories)
    params = {"generator": "psvh.data.generate", "version": str(version), "seed": int(seed),
              "models_per_category": int(models_per_category), "views": int(views), "image_size": int(image_size),
              "categories": {SYNSET_TO_NAME[s]: s for s in synsets}}
    if shapes is not None:  # unset: dataset.json as before the field existed
        params["shapes"] = shapes
    root.mkdir(parents=True, exist_ok=True)
    info = root / "dataset.json"
    if info.exists():
        old = json.loads(info.read_text())
        if old != params:
            raise ValueError(f"{root} holds a dataset generated with other parameters:\n  found    {old}\n"
                             f"  expected {params}\nuse another --root or delete it")
    else:
        _write_json_atomic(info, params)
    if (root / TMP_DIR).exists():  # partial models of an interrupted run
        shutil.rmtree(root / TMP_DIR)

    tasks = [(s, i) for s in synsets for i in range(models_per_category)]
    ids: dict[str, list[str]] = {s: [] for s in synsets}
    bar = tqdm(total=len(tasks), desc="psvh dataset", unit="model", disable=not progress)
    workers = max(1, min(int(workers), len(tasks)))
    if workers == 1:
        for s, i in tasks:
            ids[s].append(write_model(root, s, i, seed, views, image_size, version, shapes))
            bar.update()
    else:
        with ProcessPoolExecutor(max_workers=workers, mp_context=render_worker_context()) as pool:
            futures = {pool.submit(write_model, root, s, i, seed, views, image_size, version, shapes): s for s, i in tasks}
            for fut in as_completed(futures):
                ids[futures[fut]].append(fut.result())
                bar.update()
    bar.close()
    if (root / TMP_DIR).exists():
        shutil.rmtree(root / TMP_DIR)
    _write_json_atomic(root / "split.json", {"protocol": PROTOCOL, "seed": int(seed), **split_ids(ids)})
    return root


def _cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def main(argv: list[str] | None = None) -> Path:
    p = argparse.ArgumentParser(prog="python -m psvh.data.generate", description=__doc__.split("\n\n")[0])
    p.add_argument("--root", required=True, help="output folder (3D-R2N2 layout)")
    p.add_argument("--models-per-category", type=int, required=True, help="models per category")
    p.add_argument("--seed", type=int, default=0, help="dataset seed; same seed = byte-identical files")
    p.add_argument("--workers", type=int, default=_cpu_count(), help="processes (default: all usable CPUs)")
    p.add_argument("--categories", default=None,
                   help=f"comma-separated names or synsets (default: all of {','.join(CATEGORIES)})")
    p.add_argument("--views", type=int, default=N_VIEWS, help="renderings per model (R2N2: 24)")
    p.add_argument("--version", type=int, default=1, choices=VERSIONS,
                   help="generator version: 1 flat colours (default), 2 materials and soft shading")
    p.add_argument("--shapes", choices=["v1"], default=None,
                   help="v1: version 1's shapes under version 2's appearance (default: the version's own)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    a = p.parse_args(argv)
    return generate_dataset(a.root, a.models_per_category, seed=a.seed, workers=a.workers,
                            categories=a.categories, progress=not a.no_progress, views=a.views,
                            version=a.version, shapes=a.shapes)


if __name__ == "__main__":
    main()
