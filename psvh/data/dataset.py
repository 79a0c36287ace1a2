"""An index of R2N2 models and the per-view dataset the stages train on.

Everything is read and validated **once** — into memory (:func:`build_index`) or into a memory-mapped cache
shared by all ranks (:func:`psvh.data.view_cache.cached_index`, the data module's default); ``__getitem__``
only crops, blends and converts arrays — no file parsing in the training loop.

Item layout (one view; frames and units in :mod:`psvh.geometry`):

* ``image``: float32 (3, 128, 128) in [0, 1], the rendering centre-cropped 137 → 128 (in training moved and
  zoomed by the crop jitter when on, :mod:`psvh.data.crop_jitter`) and composited on a plain white background
  or, with probability ``background_prob``, on a random natural-image crop (or, for a share
  ``augment.procedural_backgrounds`` of those, a procedural background); training images are then augmented
  (:mod:`psvh.data.augment`: colour, gamma, blur, noise, JPEG; none by default, never in evaluation);
* ``silhouette``: float32 (1, 128, 128), alpha > ``ALPHA_THRESHOLD`` (127);
* ``voxels``: float32 (1, 32, 32, 32) in {0, 1}, indexed [x, y, z] of the unit grid;
* ``pose``: float32 (6,) GT pose in grid units for this crop; ``K``: float32 (3, 3) of the crop;
* ``category``: int64 index into the data module's category list; ``model_index``, ``view``: int64.

Training augmentation depends on the epoch: :class:`EpochShuffleSampler` yields ``(epoch, item)`` pairs, so
the epoch reaches the dataset inside each index, also in persistent loader workers that never see a
``set_epoch`` call. Evaluation items (``deterministic=True``) ignore the epoch.
"""

from __future__ import annotations

import logging
from pathlib import Path
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from psvh.data.augment import ImageAugment, as_augment, recolour_object
from psvh.data.backgrounds import plain_background, procedural_background, random_crop
from psvh.data.crop_jitter import draw_jitter, jitter_pose, jitter_window
from psvh.data.r2n2 import ALPHA_THRESHOLD, ModelRecord, Problem, R2N2Error, load_model_views_or_problem
from psvh.geometry import crop_intrinsics, r2n2_intrinsics, r2n2_pose

log = logging.getLogger(__name__)


class BadDataError(R2N2Error):
    """Raised before training when a tree holds bad files and ``on_bad_file=error``."""

    def __init__(self, problems: list[Problem]):
        self.problems = problems
        listing = "\n".join(f"  {p.path}: {p.error}" for p in problems)
        super().__init__(f"{len(problems)} bad file(s) in the dataset:\n{listing}\n"
                         "Fix or remove them, or set data.on_bad_file=skip to leave those models out "
                         "(they are counted in metrics.json).")


ARRAY_FIELDS = ("rgba", "voxels", "meta", "scale", "center", "category")  # also the cache's file names


@dataclass
class ModelIndex:
    """All views of a list of models, in memory or memory-mapped from a cache folder.

    rgba: uint8 (M, V, 137, 137, 4); voxels: bool (M, 32, 32, 32) [x, y, z]; meta: float64 (M, V, 5);
    scale, center: float64 (M,) binvox grid side and centre; category: int64 (M,); names: 'synset/model'.
    source: the cache folder holding ``<field>.npy`` for each array (None: in memory). A memory-mapped index
    pickles as its folder only (DataLoader workers under spawn reopen the files; the data is never copied).
    """

    rgba: np.ndarray
    voxels: np.ndarray
    meta: np.ndarray
    scale: np.ndarray
    center: np.ndarray
    category: np.ndarray
    names: list[str]
    source: str | None = None

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        if self.source is not None:
            for name in ARRAY_FIELDS:
                state[name] = None
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        if self.source is not None:
            for name in ARRAY_FIELDS:
                setattr(self, name, np.load(Path(self.source) / f"{name}.npy", mmap_mode="r"))

    @property
    def views(self) -> int:
        return int(self.rgba.shape[1])

    def __len__(self) -> int:
        return len(self.names)


def build_index(records: list[ModelRecord], category_of: dict[str, int], views: int | None = None,
                on_bad_file: str = "error", workers: int = 2) -> tuple[ModelIndex | None, list[Problem]]:
    """Read every model once. Bad models raise :class:`BadDataError` (``on_bad_file="error"``) listing
    every bad path, or are left out and returned as problems (``"skip"``; the index is None when no model
    is usable)."""
    if on_bad_file not in ("error", "skip"):
        raise ValueError(f"data.on_bad_file must be 'error' or 'skip', got {on_bad_file!r}")

    with ThreadPoolExecutor(max(1, workers)) as pool:
        loaded = list(pool.map(load_model_views_or_problem, records))
    problems = [p for _, p in loaded if p is not None]
    if views is not None:
        for (data, _), record in zip(loaded, records):
            if data is not None and data[2].shape[0] < views:
                problems.append(Problem(str(record.rendering_dir), f"{data[2].shape[0]} views, {views} expected"))
    if problems and on_bad_file == "error":
        raise BadDataError(problems)
    bad_dirs = {p.path for p in problems}
    keep = [(d, r) for (d, _), r in zip(loaded, records) if d is not None and str(r.rendering_dir) not in bad_dirs]
    if problems:
        log.warning("data.on_bad_file=skip: left out %d bad file(s): %s", len(problems),
                    "; ".join(f"{p.path} ({p.error})" for p in problems))
    if not keep:
        return None, problems
    n_views = views or min(d[2].shape[0] for d, _ in keep)
    index = ModelIndex(
        rgba=np.stack([d[2][:n_views] for d, _ in keep]),
        voxels=np.stack([d[0].occupancy for d, _ in keep]),
        meta=np.stack([d[1][:n_views] for d, _ in keep]),
        scale=np.array([d[0].scale for d, _ in keep], dtype=np.float64),
        center=np.array([d[0].center_offset for d, _ in keep], dtype=np.float64),
        category=np.array([category_of[r.synset] for _, r in keep], dtype=np.int64),
        names=[f"{r.synset}/{r.model}" for _, r in keep])
    return index, problems


class EpochShuffleSampler(Sampler):
    """A random permutation of ``range(n)`` per epoch, yielding ``(epoch, item)`` pairs.

    The order is a function of ``(seed, epoch)`` only, so every DDP rank draws the same permutation (Lightning
    wraps this sampler in a ``DistributedSamplerWrapper`` that shards it and forwards ``set_epoch``, which its
    fit loop calls at each epoch start). The epoch travels inside the index to the dataset, in the main
    process or in persistent workers alike.
    """

    def __init__(self, n: int, seed: int = 0):
        self.n, self.seed, self.epoch = int(n), int(seed), 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.n

    def __iter__(self):
        g = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
        epoch = self.epoch
        return ((epoch, i) for i in torch.randperm(self.n, generator=g).tolist())


class R2N2Views(Dataset):
    """Per-view dataset over a :class:`ModelIndex` (item layout in the module docstring).

    crop_shift: max random shift (pixels) of the 128² crop window in training; the GT (t_u, t_v) move with
        the image so the object centre stays consistent (first-order exact: the shift is modelled as an
        in-plane translation of the object). Beyond the rendering's margin the window sees transparency.
    crop_scale: max random zoom of the window in training, log-uniform in [1/(1+crop_scale), 1+crop_scale]
        about its principal point (t_u, t_v, t_Z follow); 0 = none. Both: :mod:`psvh.data.crop_jitter`.
    background_prob: probability of a natural-image background (else plain white).
    backgrounds: list of uint8 photos (required when background_prob > 0).
    augment: the training image augmentation (:class:`psvh.data.augment.ImageAugment`, or its fields), drawn
        after the crop and the background from the same per-item generator; None or all-off = none. Training
        only: an enabled one with ``deterministic=True`` is an error.
    seed: base seed; with ``deterministic=True`` (evaluation) each item's background is a fixed function of
        its index, so test sets with backgrounds are identical across runs.

    An item index is an int (epoch ``self.epoch``, 0 unless :meth:`set_epoch` was called) or an
    ``(epoch, item)`` pair from :class:`EpochShuffleSampler`; training crops, backgrounds and augmentation
    are drawn from ``(seed, epoch, item, torch.initial_seed())``.
    """

    def __init__(self, index: ModelIndex, image_size: int = 128, crop_shift: int = 0, crop_scale: float = 0.0,
                 background_prob: float = 0.0, backgrounds: list[np.ndarray] | None = None, seed: int = 0,
                 deterministic: bool = False, augment: ImageAugment | dict | None = None):
        self.index, self.image_size = index, image_size
        self.crop_shift, self.crop_scale = int(crop_shift), float(crop_scale)
        self.augment = as_augment(augment)
        if self.augment is not None and deterministic:
            raise ValueError("image augmentation is for training items only; evaluation items "
                             "(deterministic=True) are never augmented: pass augment=None")
        on = self.augment is not None
        self.procedural = self.augment.procedural_backgrounds if on else 0.0
        self.plain = self.augment.plain_backgrounds if on else 0.0
        self.recolour = self.augment.object_recolour if on else 0.0
        self.background_prob, self.backgrounds = background_prob, backgrounds or []
        if background_prob > 0 and not self.backgrounds:
            raise ValueError("background_prob > 0 needs background images")
        self.seed, self.deterministic, self.epoch = seed, deterministic, 0
        if self.crop_shift < 0 or self.crop_scale < 0:
            raise ValueError(f"crop_shift ({crop_shift}) and crop_scale ({crop_scale}) must be >= 0")
        full = index.rgba.shape[2]
        self.offset = (full - image_size) // 2
        M, V = index.meta.shape[:2]
        K = crop_intrinsics(r2n2_intrinsics(full, torch.float64), self.offset, self.offset)
        m = torch.from_numpy(np.array(index.meta, dtype=np.float64).reshape(M * V, 5))  # a copy: memmaps are read-only
        pose = r2n2_pose(m[:, 0], m[:, 1], m[:, 3], torch.from_numpy(np.repeat(index.scale, V)),
                         torch.from_numpy(np.repeat(index.center, V)), K.expand(M * V, 3, 3), m[:, 2])
        self.pose = pose.to(torch.float32).reshape(M, V, 6)
        self.K = K.to(torch.float32)

    def __len__(self) -> int:
        return len(self.index) * self.index.views

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def _rng(self, item: int, epoch: int) -> np.random.Generator:
        if self.deterministic:
            return np.random.default_rng([self.seed, item])
        return np.random.default_rng([self.seed, epoch, item, torch.initial_seed() % (2**31)])

    def __getitem__(self, item: int | tuple[int, int]) -> dict[str, torch.Tensor]:
        epoch, item = (int(item[0]), int(item[1])) if isinstance(item, (tuple, list)) else (self.epoch, int(item))
        m, v = divmod(item, self.index.views)
        rng = self._rng(item, epoch)
        dx, dy, zoom = draw_jitter(rng, self.crop_shift, self.crop_scale)
        s = self.image_size
        rgb, alpha = jitter_window(self.index.rgba[m, v], s, dx, dy, zoom)
        silhouette = alpha[..., 0] > np.float32(ALPHA_THRESHOLD) / np.float32(255.0)
        if self.background_prob > 0 and rng.random() < self.background_prob:
            if self.plain > 0 and rng.random() < self.plain:
                background = plain_background(s, rng).astype(np.float32) / 255.0
            elif self.procedural > 0 and rng.random() < self.procedural:
                background = procedural_background(s, rng).astype(np.float32) / 255.0
            else:
                background = random_crop(self.backgrounds, s, rng).astype(np.float32) / 255.0
        else:
            background = np.float32(1.0)
        if self.recolour > 0 and rng.random() < self.recolour:
            rgb = recolour_object(rgb, rng)
        image = rgb * alpha + background * (1.0 - alpha)
        image = np.ascontiguousarray(image.transpose(2, 0, 1))
        if self.augment is not None and self.augment.image_ops_enabled:
            image = self.augment(image, rng)  # the composited RGB only: silhouette, voxels, pose untouched
        return {
            "image": torch.from_numpy(image),
            "silhouette": torch.from_numpy(silhouette.astype(np.float32))[None],
            "voxels": torch.from_numpy(self.index.voxels[m].astype(np.float32))[None],
            "pose": jitter_pose(self.pose[m, v], dx, dy, zoom),
            "K": self.K,
            "category": torch.tensor(self.index.category[m], dtype=torch.int64),
            "model_index": torch.tensor(m, dtype=torch.int64),
            "view": torch.tensor(v, dtype=torch.int64),
        }

