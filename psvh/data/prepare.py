"""Turn your own meshes into a 3D-R2N2 tree to train on::

    python -m psvh.data.prepare MESHES... --out ROOT --category NAME [--synset ID] [--views 24] [--seed S]
                                [--workers N] [--up +y] [--front +x]

MESHES are files or folders (searched recursively) of OBJ, GLB/GLTF, PLY, STL or OFF meshes, read by trimesh
(:mod:`psvh.data.mesh_files`).
Per mesh, written in exactly the layout :mod:`psvh.data.generate` writes (and with its helpers):

* **Normalised as ShapeNet v1**: rotated so that ``--up`` becomes +y and ``--front`` becomes +x (the frame of
  :mod:`psvh.data.shapes`), then bounding-box centre at the origin and bounding-box diagonal 1
  (:func:`psvh.data.voxelize.normalize_parts`).
* **Renderings**: ``views`` R2N2 cameras (:func:`psvh.data.generate.sample_views`: azimuth U[0, 360),
  elevation U[25, 30], distance ratio U[0.65, 0.95]) and lights, rendered by :func:`psvh.data.render.render_views`
  as 137² RGBA PNGs with ``rendering_metadata.txt`` and ``renderings.txt``. Colours are the mesh's own:
  trimesh's ``visual.to_color()`` turns face colours, vertex colours, a material colour or a **texture**
  (sampled at each vertex's UV) into vertex colours; a face takes the mean of its three vertices, so texture
  detail finer than a triangle is lost. A mesh without colour is rendered grey (0.7).
* **Voxels**: ``ShapeNetVox32/<synset>/<id>/model.binvox``, 32³, surface-inclusive (:func:`voxelize`): the
  mesh is welded by position and split into connected components; each component is tested alone (exact
  containment for watertight ones, its surface voxels with enclosed voxels flood-filled otherwise) and the
  results ORed, so overlapping components do not cancel; then enclosed empty voxels of the union are
  filled (``scipy.ndimage.binary_fill_holes``), so a closed surface made of separate open pieces (texture
  seams, unwelded faces) is solid while an open cup stays hollow. Windings are made consistent and outward
  first (``trimesh.repair.fix_normals``), so flipped normals do not change the voxels.
* **Model id**: md5 of the file's bytes (32 hex), so the id survives renaming or moving the file, and two
  byte-identical files are one model (the second is reported as a duplicate).
* ``ROOT/split.json``: :func:`psvh.data.split.split_ids` (the generator's rule) over every complete model
  of the tree.

Resumable (a complete model is skipped, same two-rename protocol as the generator), parallel with
``--workers`` (output bytes do not depend on it), deterministic: per model, cameras and lights come from
``SeedSequence((seed, id))``. A mesh that cannot be read is one ``skipped: PATH: reason`` line and is counted;
the summary comes last. Exit status 0 when at least one input mesh is in the tree at the end (written now or
by an earlier run), else 1.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import re
import shutil
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from scipy import ndimage

from psvh.data.generate import (IMAGE_SIZE, N_VIEWS, PROTOCOL, TMP_DIR, _write_json_atomic, is_complete,
                                render_worker_context, sample_views, write_model_files)
from psvh.data.mesh_files import MeshError, find_meshes, load_mesh, orientation, solid_parts
from psvh.data.r2n2 import CATEGORY_TO_SYNSET, VOXEL_DIR
from psvh.data.render import random_light, render_views
from psvh.data.split import split_ids
from psvh.data.voxelize import normalize_parts, voxelize


# --------------------------------------------------------------------------------------------- ids
def file_model_id(path: Path) -> str:
    """md5 (32 hex) of the file's bytes."""
    return hashlib.md5(Path(path).read_bytes()).hexdigest()


def default_synset(category: str) -> str:
    """The R2N2 synset of a known category name, else a stable 8-digit id ``9xxxxxxx`` from the name (ShapeNet
    synsets start with 0, so these never collide with a real one)."""
    if category in CATEGORY_TO_SYNSET:
        return CATEGORY_TO_SYNSET[category]
    return f"9{int(hashlib.md5(category.encode()).hexdigest(), 16) % 10**7:07d}"


# --------------------------------------------------------------------------------------------- one mesh
def prepare_voxels(parts: list[trimesh.Trimesh], resolution: int = 32) -> tuple[np.ndarray, np.ndarray, float]:
    """(occupancy [x, y, z] bool (D, D, D), translate (3,), scale) of normalised parts: :func:`voxelize`,
    then enclosed empty voxels of the union filled."""
    occ, translate, scale = voxelize(parts, resolution)
    return ndimage.binary_fill_holes(occ), translate, scale


@dataclass(frozen=True)
class Result:
    path: str
    model: str | None
    status: str      # written | present | skipped
    reason: str = ""


def prepare_model(path: str | os.PathLike, root: str | os.PathLike, synset: str, seed: int = 0,
                  views: int = N_VIEWS, rotation: np.ndarray | None = None,
                  image_size: int = IMAGE_SIZE) -> Result:
    """Prepare one mesh file into ``root`` unless complete there; never raises for a bad mesh."""
    path, root = Path(path), Path(root)
    try:
        mid = file_model_id(path)
    except OSError as exc:
        return Result(str(path), None, "skipped", f"cannot read the file ({exc.strerror or exc})")
    if is_complete(root, synset, mid):
        return Result(str(path), mid, "present")
    try:
        meshes, colors = load_mesh(path)
        if rotation is not None and not np.allclose(rotation, np.eye(3)):
            T = np.eye(4)
            T[:3, :3] = rotation
            meshes = [m.copy().apply_transform(T) for m in meshes]
        lo = np.min([m.bounds[0] for m in meshes], axis=0)
        hi = np.max([m.bounds[1] for m in meshes], axis=0)
        if not np.all(np.isfinite([lo, hi])) or np.linalg.norm(hi - lo) <= 0:
            raise MeshError("degenerate bounding box (all vertices at one point, or not finite)")
        meshes = normalize_parts(meshes)
        occ, translate, scale = prepare_voxels(solid_parts(meshes))
        ss_views, ss_light = np.random.SeedSequence([int(seed), int(mid, 16)]).spawn(2)
        cams = sample_views(np.random.default_rng(ss_views), views)
        lrng = np.random.default_rng(ss_light)
        lights = [random_light(lrng, az, el) for az, el, _ in cams]
        images = render_views(meshes, np.concatenate(colors), cams, image_size=image_size, lights=lights)
    except MeshError as exc:
        return Result(str(path), mid, "skipped", str(exc))
    except Exception as exc:  # one bad mesh must not lose the others
        return Result(str(path), mid, "skipped", f"{type(exc).__name__}: {exc}")
    write_model_files(root, synset, mid, cams, images, occ, translate, scale)
    return Result(str(path), mid, "written")


# --------------------------------------------------------------------------------------------- tree
def write_split(root: Path, seed: int) -> dict:
    """``ROOT/split.json``: :func:`psvh.data.split.split_ids` over every complete model of the tree."""
    ids: dict[str, list[str]] = {}
    vox = root / VOXEL_DIR
    for sdir in sorted(p for p in vox.iterdir() if p.is_dir()) if vox.is_dir() else []:
        done = [m.name for m in sorted(sdir.iterdir()) if is_complete(root, sdir.name, m.name)]
        if done:
            ids[sdir.name] = done
    split = {"protocol": PROTOCOL, "seed": int(seed), **split_ids(ids)}
    _write_json_atomic(root / "split.json", split)
    return split


def prepare(inputs, out: str | os.PathLike, category: str, synset: str | None = None, views: int = N_VIEWS,
            seed: int = 0, workers: int = 1, up: str = "+y", front: str | None = None,
            log=print) -> list[Result]:
    """Prepare every mesh of ``inputs`` into the R2N2 tree ``out``; return one :class:`Result` per file."""
    if views < 1:
        raise ValueError(f"views must be >= 1, got {views}")
    synset = synset or default_synset(category)
    if not re.fullmatch(r"[0-9A-Za-z_-]+", synset):
        raise ValueError(f"synset must be a folder name of letters, digits, _ or -, got {synset!r}")
    rotation = orientation(up, front)
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    if (root / TMP_DIR).exists():  # partial models of an interrupted run
        shutil.rmtree(root / TMP_DIR)
    files = find_meshes(inputs)
    args = (root, synset, seed, views, rotation)
    results: list[Result] = []
    workers = max(1, min(int(workers), len(files)))
    if workers == 1:
        results = [prepare_model(f, *args) for f in files]
    else:
        with ProcessPoolExecutor(max_workers=workers, mp_context=render_worker_context()) as pool:
            futures = {pool.submit(prepare_model, f, *args): i for i, f in enumerate(files)}
            done = {}
            for fut in as_completed(futures):
                i = futures[fut]
                try:
                    done[i] = fut.result()
                except Exception as exc:  # a dead worker breaks the pool: its unfinished meshes are reported
                    done[i] = Result(str(files[i]), None, "skipped", f"worker failed ({type(exc).__name__}: {exc})")
        results = [done[i] for i in range(len(files))]
    seen: dict[str, str] = {}
    for i, r in enumerate(results):   # in input order, whatever the workers did
        if r.model is not None and r.status != "skipped":
            if r.model in seen:
                results[i] = r = Result(r.path, r.model, "duplicate", f"same bytes as {seen[r.model]}")
            else:
                seen[r.model] = r.path
        if r.status in ("skipped", "duplicate"):
            log(f"{r.status}: {r.path}: {r.reason}")
    if (root / TMP_DIR).exists():
        shutil.rmtree(root / TMP_DIR)
    if seen:
        write_split(root, seed)
    return results


def _cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m psvh.data.prepare", description=__doc__.split("\n\n")[0])
    p.add_argument("meshes", nargs="+", help="mesh files or folders (OBJ, GLB, GLTF, PLY, STL, OFF)")
    p.add_argument("--out", required=True, help="root of the R2N2 tree to write (or complete)")
    p.add_argument("--category", required=True, help="category name used in data.categories")
    p.add_argument("--synset", default=None,
                   help="folder id of the category (default: R2N2's for a known name, else 9xxxxxxx from the name)")
    p.add_argument("--views", type=int, default=N_VIEWS, help="renderings per model (R2N2: 24)")
    p.add_argument("--seed", type=int, default=0, help="camera/light seed; same seed = byte-identical files")
    p.add_argument("--workers", type=int, default=_cpu_count(), help="processes (default: all usable CPUs)")
    p.add_argument("--up", default="+y", help="the files' up axis, made +y (default +y, as ShapeNet v1)")
    p.add_argument("--front", default=None, help="the files' front axis, made +x (default +x)")
    a = p.parse_args(argv)
    synset = a.synset or default_synset(a.category)
    results = prepare(a.meshes, a.out, a.category, synset, views=a.views, seed=a.seed, workers=a.workers,
                      up=a.up, front=a.front)
    count = {s: sum(r.status == s for r in results) for s in ("written", "present", "duplicate", "skipped")}
    print(f"{len(results)} mesh file(s): {count['written']} written, {count['present']} already present, "
          f"{count['duplicate']} duplicate(s), {count['skipped']} skipped (unreadable) -> {a.out}")
    if count["written"] + count["present"]:
        print(f"train on it: python -m psvh.run +stage=finetune data=r2n2 data.root={a.out} "
              f"data.categories=[{a.category}] 'data.synsets={{{a.category}: \"{synset}\"}}'")
        return 0
    return 1


if __name__ == "__main__":
    sys.exit(main())
