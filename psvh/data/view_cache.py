"""A memory-mapped cache of decoded R2N2 renderings, built once by global rank 0 and shared by every rank.

:func:`psvh.data.dataset.build_index` decodes every PNG of a split into one in-memory uint8 array in every
process: ~39 GB per rank for the 21,492 models of the 4 paper categories. :func:`cached_index` gives the same
:class:`~psvh.data.dataset.ModelIndex` (bit-identical arrays, identical bad-file problems) backed by ``.npy``
files opened with ``np.load(..., mmap_mode="r")``, so the pages live once in the OS page cache whatever the
number of ranks or loader workers.

Layout: ``CACHE_DIR/views/<key>/{rgba,voxels,meta,scale,center,category}.npy`` plus ``index.json`` (model
names and the bad-file problems), the completion marker. ``<key>`` is a digest of the resolved root, the chosen
records (synset, model, listed image names, category id), ``views``, and the size and mtime of every file a
record reads, so an edited tree gets a new key and is rebuilt, never served stale.

* **Built once, atomically.** Global rank 0 decodes with a thread pool into ``CACHE_DIR/views/.<key>.tmp-<pid>``
  model by model (``np.lib.format.open_memmap``; peak RAM: a few models), writes ``index.json`` last, then
  renames the folder into place. A folder named ``<key>`` is therefore always complete.
* **Other ranks wait** for ``index.json`` (polling, ``timeout_s``), then open the same files.
* Old keys are never deleted automatically: remove ``CACHE_DIR/views`` to reclaim the space.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from psvh.data.dataset import ARRAY_FIELDS, ModelIndex
from psvh.data.r2n2 import IMAGE_SIZE, ModelRecord, Problem, R2N2Error, load_model_views_or_problem

log = logging.getLogger(__name__)

VERSION = 1
MARKER = "index.json"


def cache_key(root: str | os.PathLike, records: list[ModelRecord], category_of: dict[str, int],
              views: int | None) -> str:
    """sha256 (16 hex) of everything the cached arrays depend on (see the module docstring)."""
    h = hashlib.sha256(json.dumps({"version": VERSION, "root": str(Path(root).resolve()), "views": views,
                                   "image_size": IMAGE_SIZE}).encode())
    for r in records:
        files = [r.voxel_path, r.metadata_path] + [r.rendering_dir / n for n in r.image_names]
        stats = []
        for f in files:
            try:
                st = os.stat(f)
                stats.append((st.st_size, st.st_mtime_ns))
            except OSError:
                stats.append(None)  # a missing file is a problem the build records; its later arrival changes the key
        h.update(json.dumps([r.synset, r.model, category_of[r.synset], list(r.image_names), stats]).encode())
    return h.hexdigest()[:16]


def cached_index(root: str | os.PathLike, records: list[ModelRecord], category_of: dict[str, int],
                 views: int | None, cache_dir: str | os.PathLike, rank: int = 0, workers: int = 2,
                 timeout_s: float = 4 * 3600.0, poll_s: float = 1.0) -> tuple[ModelIndex | None, list[Problem]]:
    """The :func:`~psvh.data.dataset.build_index` result of ``records`` (with ``on_bad_file="skip"``: bad
    models are left out and returned as problems; the index is None when no model is usable), memory-mapped
    from ``cache_dir``. Rank 0 builds the cache when absent; other ranks wait up to ``timeout_s`` for it."""
    folder = Path(cache_dir) / "views" / cache_key(root, records, category_of, views)
    if not (folder / MARKER).is_file():
        if rank == 0:
            _build(folder, records, category_of, views, workers)
        else:
            _wait(folder, timeout_s, poll_s)
    return open_index(folder)


def open_index(folder: str | os.PathLike) -> tuple[ModelIndex | None, list[Problem]]:
    """Open a complete cache folder: arrays memory-mapped read-only, problems as stored."""
    folder = Path(folder)
    info = json.loads((folder / MARKER).read_text())
    problems = [Problem(p, e) for p, e in info["problems"]]
    if problems:
        log.warning("data.on_bad_file=skip: left out %d bad file(s): %s", len(problems),
                    "; ".join(f"{p.path} ({p.error})" for p in problems))
    if not info["names"]:
        return None, problems
    arrays = {name: np.load(folder / f"{name}.npy", mmap_mode="r") for name in ARRAY_FIELDS}
    return ModelIndex(**arrays, names=list(info["names"]), source=str(folder)), problems


def _wait(folder: Path, timeout_s: float, poll_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not (folder / MARKER).is_file():
        if time.monotonic() > deadline:
            raise R2N2Error(f"{folder}: rank 0 did not finish the rendering cache in {timeout_s:.0f} s (no "
                            f"{MARKER}); check rank 0's log, or delete the folder's .tmp siblings and rerun")
        time.sleep(poll_s)


def _build(folder: Path, records: list[ModelRecord], category_of: dict[str, int], views: int | None,
           workers: int) -> None:
    started = time.perf_counter()
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = folder.parent / f".{folder.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        M = len(records)
        v_alloc = views or max((len(r.image_names) for r in records), default=1)
        rgba = np.lib.format.open_memmap(tmp / "rgba.full.npy", "w+", np.uint8, (M, v_alloc, IMAGE_SIZE, IMAGE_SIZE, 4))
        voxels = np.zeros((M, 32, 32, 32), dtype=bool)  # 32 KiB per model; the image array is the big one
        meta = np.zeros((M, v_alloc, 5), dtype=np.float64)
        scale, center = np.zeros(M, dtype=np.float64), np.zeros(M, dtype=np.float64)
        load_problems: list[Problem] = []
        n_loaded: list[int | None] = []  # views read per record, None when it failed
        with ThreadPoolExecutor(max(1, workers)) as pool:
            window = max(1, workers) * 4  # bounded read-ahead: decoded models are written out as they come
            for start in range(0, M, window):
                batch = pool.map(load_model_views_or_problem, records[start:start + window])
                for i, (data, problem) in enumerate(batch, start):
                    if data is None:
                        load_problems.append(problem)
                        n_loaded.append(None)
                        continue
                    vox, md, images = data
                    n = min(images.shape[0], v_alloc)
                    rgba[i, :n] = images[:n]
                    meta[i, :n] = md[:n]
                    voxels[i], scale[i], center[i] = vox.occupancy, vox.scale, vox.center_offset
                    n_loaded.append(images.shape[0])
        # the same problems, in the same order, as build_index
        problems = list(load_problems)
        if views is not None:
            problems += [Problem(str(r.rendering_dir), f"{n} views, {views} expected")
                         for r, n in zip(records, n_loaded) if n is not None and n < views]
        bad_dirs = {p.path for p in problems}
        keep = [i for i, (r, n) in enumerate(zip(records, n_loaded))
                if n is not None and str(r.rendering_dir) not in bad_dirs]
        n_views = views or (min(n_loaded[i] for i in keep) if keep else v_alloc)
        if len(keep) == M and n_views == v_alloc:
            rgba.flush()
            del rgba
            os.replace(tmp / "rgba.full.npy", tmp / "rgba.npy")
        elif not keep:  # no usable model: nothing is ever mapped (open_index returns None)
            del rgba
            (tmp / "rgba.full.npy").unlink()
            np.save(tmp / "rgba.npy", np.zeros((0, n_views, IMAGE_SIZE, IMAGE_SIZE, 4), dtype=np.uint8))
        else:  # compact into a file of the kept models only, model by model
            out = np.lib.format.open_memmap(tmp / "rgba.npy", "w+", np.uint8,
                                            (len(keep), n_views, IMAGE_SIZE, IMAGE_SIZE, 4))
            for j, i in enumerate(keep):
                out[j] = rgba[i, :n_views]
            out.flush()
            del out, rgba
            (tmp / "rgba.full.npy").unlink()
        np.save(tmp / "voxels.npy", voxels[keep])
        np.save(tmp / "meta.npy", meta[keep, :n_views])
        np.save(tmp / "scale.npy", scale[keep])
        np.save(tmp / "center.npy", center[keep])
        np.save(tmp / "category.npy", np.array([category_of[records[i].synset] for i in keep], dtype=np.int64))
        info = {"version": VERSION, "names": [f"{records[i].synset}/{records[i].model}" for i in keep],
                "views": int(n_views), "problems": [[p.path, p.error] for p in problems]}
        (tmp / MARKER).write_text(json.dumps(info))
        try:
            os.rename(tmp, folder)
        except OSError:  # another job built the same key meanwhile: its folder is complete, use it
            if not (folder / MARKER).is_file():
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    log.info("rendering cache: %d models × %d views → %s (%.1f s)", len(keep), n_views, folder,
             time.perf_counter() - started)
