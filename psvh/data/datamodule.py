"""LightningDataModule over any R2N2 tree — the embedded synthetic one (generated on first use) or a user's
ShapeNet download. Splits follow 3D-R2N2 (first 80 % of each category's sorted ids train, the rest test;
validation = a slice of train), read from ``ROOT/split.json`` when the tree has one.

Renderings are decoded once into a memory-mapped cache (:mod:`psvh.data.view_cache`) that every rank and
loader worker shares; ``cache_dir=None`` keeps the former in-memory index per process. Each rank's loaders
are :func:`psvh.data.loaders.rank_loader`'s: under DDP the train loader is sharded by Lightning; val and test use
an ``UnrepeatedDistributedSampler`` so every image is evaluated exactly once (shards may differ in length by one).
"""

from __future__ import annotations

import copy
import hashlib
import json
import logging
import os
from pathlib import Path

import lightning as L
from lightning.pytorch.accelerators import CUDAAccelerator
from lightning.pytorch.utilities.rank_zero import rank_zero_only
from torch.utils.data import DataLoader

from psvh.data.augment import ImageAugment, as_augment
from psvh.data.backgrounds import load_backgrounds
from psvh.data.dataset import BadDataError, ModelIndex, R2N2Views, build_index
from psvh.data.loaders import rank_batch_size, rank_loader, resolve_num_workers
from psvh.data.view_cache import cached_index
from psvh.data.r2n2 import CATEGORY_TO_SYNSET, SYNSETS, ModelRecord, Problem, R2N2Error, scan_tree
from psvh.data.split import split_ids

log = logging.getLogger(__name__)

SPLITS = ("train", "val", "test")
_INDEX_CACHE: dict[tuple, tuple[ModelIndex, list[Problem]]] = {}  # shared by the stages of one process


def protocol_split(records: list[ModelRecord]) -> dict[str, dict[str, list[str]]]:
    """The 3D-R2N2 protocol split of a tree without ``split.json``: :func:`psvh.data.split.split_ids` over
    the records' ids, the same rule the generator writes into ``split.json``."""
    by_synset: dict[str, list[str]] = {}
    for r in records:
        by_synset.setdefault(r.synset, []).append(r.model)
    return split_ids(by_synset)


class R2N2DataModule(L.LightningDataModule):
    """Data for all stages.

    Args:
        root: folder holding ShapeNetRendering/ and ShapeNetVox32/.
        categories: category names or synsets, in the order of the category ids.
        generate: when set (a mapping of :func:`psvh.data.generate.generate_dataset` arguments), the tree is
            generated into ``root`` if incomplete (resumable; a no-op when complete). ``enabled: false`` in it
            (a real tree) turns generation off whatever else an experiment sets in it.
        batch_size: images per optimiser step over all ranks (each of N DDP ranks loads batch_size / N).
            eval_batch_size (per rank) defaults to batch_size.
        num_workers: loader worker processes, or ``"auto"`` (:func:`resolve_num_workers`). Memory is pinned
            when the trainer's accelerator is CUDA.
        image_size: network input (128); renderings are centre-cropped to it.
        crop_shift: max random crop shift in training (pixels; updates t_u, t_v).
        crop_scale: max random zoom of the crop in training, log-uniform in [1/(1+x), 1+x] (updates t_u, t_v,
            t_Z); 0 = none (:mod:`psvh.data.crop_jitter`).
        background_prob: fraction of training images on natural-image crops (paper: 0.5).
        backgrounds_dir: folder of photos (e.g. SUN397); None = scikit-image's bundled photos.
        augment: training-image augmentation (:class:`psvh.data.augment.ImageAugment` or its fields: colour
            jitter, gamma, blur, noise, JPEG, procedural backgrounds), applied to the train split only, after
            the background blend; val and test items are never augmented. None or all-off = none (the
            default, ``conf/data/augment/none.yaml``).
        test_background: ``clean`` or ``images`` (natural-image crops, fixed per item; paper Table 2).
        test_split: which split ``test_dataloader`` serves: ``test``, ``val`` or ``all`` (every model, e.g.
            for a handful of real models).
        splits: ``protocol`` (the 3D-R2N2 split, or ``ROOT/split.json``) or ``all``: every model in train,
            val and test, for samples with one model per category; such results are not held out (a
            warning says so and ``protocol()`` records it).
        cache_dir: folder of the memory-mapped rendering cache built once by global rank 0 and shared by all
            ranks (:mod:`psvh.data.view_cache`); None = decode into memory in every process.
        views: views per model to use (None = all listed).
        max_models_per_category: cap per split and category (None = all), for quick runs.
        on_bad_file: ``error`` (stop before training, listing every bad path) or ``skip`` (leave out, count).
        seed: seed for augmentation.
        split_file: a Pix2Vox ``ShapeNet.json`` (per synset: train / val / test ids) to split by; None = use
            ``ROOT/ShapeNet.json`` when present. ``ROOT/split.json`` takes precedence over both; without any
            file the 3D-R2N2 protocol rule applies. ``protocol()`` records the source and the counts of listed
            models missing on disk and of unlisted models (:mod:`psvh.data.split_files`).
        synsets: extra categories, name -> synset folder id (quoted: "02691156" keeps its zero), merged over
            the built-in R2N2 table (:data:`psvh.data.r2n2.CATEGORY_TO_SYNSET`); None = the table only.
    """

    def __init__(self, root: str, categories: list[str], generate: dict | None = None, batch_size: int = 32,
                 eval_batch_size: int | None = None, num_workers: int | str = "auto", image_size: int = 128,
                 crop_shift: int = 0, crop_scale: float = 0.0, background_prob: float = 0.5,
                 backgrounds_dir: str | None = None,
                 test_background: str = "clean", test_split: str = "test", views: int | None = None,
                 max_models_per_category: int | None = None, on_bad_file: str = "error", seed: int = 0,
                 splits: str = "protocol", cache_dir: str | None = None, synsets: dict | None = None,
                 split_file: str | None = None, augment: ImageAugment | dict | None = None):
        super().__init__()
        self.root = Path(root)
        extra = {str(name): str(folder) for name, folder in (synsets or {}).items()}
        to_synset, to_name = {**CATEGORY_TO_SYNSET, **extra}, {**SYNSETS, **{f: n for n, f in extra.items()}}
        self.synsets = [to_synset.get(c, c) for c in categories]
        unknown = [c for c, s in zip(categories, self.synsets) if s not in to_name]
        if unknown:
            raise ValueError(f"unknown categories {unknown}; choose from {sorted(to_synset)} or add them to "
                             f"data.synsets as name: \"folder id\" (e.g. data.synsets={{{unknown[0]}: \"90000001\"}})")
        self.category_names = [to_name[s] for s in self.synsets]
        generate = dict(generate or {})
        self.generate = generate if generate.pop("enabled", True) and generate else None
        self.batch_size, self.num_workers = batch_size, num_workers
        resolve_num_workers(num_workers)  # check it now
        self.eval_batch_size = eval_batch_size or batch_size
        self.image_size, self.crop_shift, self.background_prob = image_size, crop_shift, background_prob
        self.crop_scale = crop_scale
        self.backgrounds_dir = backgrounds_dir
        self.augment = as_augment(augment)  # None when it changes nothing
        if test_background not in ("clean", "images"):
            raise ValueError(f"data.test_background must be 'clean' or 'images', got {test_background!r}")
        if test_split not in ("test", "val", "all"):
            raise ValueError(f"data.test_split must be 'test', 'val' or 'all', got {test_split!r}")
        self.test_background, self.test_split = test_background, test_split
        if splits not in ("protocol", "all"):
            raise ValueError(f"data.splits must be 'protocol' or 'all', got {splits!r}")
        self.splits = splits
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self.views, self.max_models = views, max_models_per_category
        self.on_bad_file, self.seed = on_bad_file, seed
        self.datasets: dict[str, R2N2Views] = {}
        self.problems: list[Problem] = []
        self.split: dict | None = None
        self.split_file = split_file
        self.split_source: str | None = None  # set by _load_split: split.json | pix2vox:<name> | protocol | all
        self.split_counts: dict = {}

    # ------------------------------------------------------------------ preparation
    def prepare_data(self) -> None:
        if getattr(self, "_prepared", False):  # trainer.fit/test call this again for every stage
            return
        self._prepared = True
        if self.generate is not None:
            from psvh.data.generate import generate_dataset

            generate_dataset(self.root, categories=self.category_names, **self.generate)
        elif not self.root.is_dir():
            raise R2N2Error(f"{self.root}: dataset root does not exist; set data.root to a folder holding "
                            "ShapeNetRendering/ and ShapeNetVox32/ (or use data=synthetic)")

    def _load_split(self, records: list[ModelRecord]) -> dict:
        """The split and where it came from (``self.split_source``, ``self.split_counts``), by precedence:
        ``ROOT/split.json`` > a Pix2Vox ``ShapeNet.json`` (``split_file``, else ``ROOT/ShapeNet.json``) > the
        3D-R2N2 protocol rule (:mod:`psvh.data.split_files`)."""
        from psvh.data import split_files

        on_disk: dict[str, set[str]] = {}
        for r in records:
            on_disk.setdefault(r.synset, set()).add(r.model)
        self.split_counts = {"split_listed_missing": 0, "split_unlisted_on_disk": 0, "split_val_carved": False}
        if self.splits == "all":
            log.warning("data.splits=all: every model is in train, val and test, so the results are NOT held "
                        "out (a smoke test of the pipeline on a handful of models, not a benchmark)")
            self.split_source = "all"
            return {s: {k: sorted(v) for k, v in on_disk.items()} for s in SPLITS}
        ours, pix2vox = self.root / "split.json", (Path(self.split_file) if self.split_file is not None
                                                   else self.root / "ShapeNet.json")
        if self.split_file is not None and not pix2vox.is_file():
            raise R2N2Error(f"data.split_file={self.split_file}: no such file; set it to a Pix2Vox ShapeNet.json "
                            "or null")
        if ours.is_file():
            if self.split_file is not None:
                log.warning("data.split_file=%s is ignored: %s exists and takes precedence; delete it to use "
                            "the file", self.split_file, ours)
            split, self.split_source = split_files.read_ours(ours), "split.json"
        elif pix2vox.is_file():
            split, carved = split_files.read_pix2vox(pix2vox, self.synsets)
            self.split_source = f"pix2vox:{pix2vox.name}"
            self.split_counts["split_val_carved"] = carved
        else:
            self.split_source = "protocol"
            return protocol_split(records)
        self.split_counts.update(split_files.reconcile(split, on_disk, self.split_source))
        return split

    def split_hash(self) -> str:
        """sha256 (12 hex) of the split actually used, for metrics.json's protocol record."""
        payload = json.dumps({s: {k: sorted(v) for k, v in sorted(self.split[s].items())} for s in SPLITS},
                             sort_keys=True)
        return hashlib.sha256(payload.encode()).hexdigest()[:12]

    def _records_for(self, records: list[ModelRecord], split_name: str) -> list[ModelRecord]:
        if split_name == "all":
            chosen = records
        else:
            wanted = {(s, m) for s, ids in self.split[split_name].items() for m in ids}
            chosen = [r for r in records if (r.synset, r.model) in wanted]
        if self.max_models is not None:
            capped, counts = [], {}
            for r in chosen:
                counts[r.synset] = counts.get(r.synset, 0) + 1
                if counts[r.synset] <= self.max_models:
                    capped.append(r)
            chosen = capped
        return chosen

    def setup(self, stage: str | None = None) -> None:
        if self.datasets:
            return
        records, problems = scan_tree(self.root, self.synsets)
        self.split = self._load_split(records)
        category_of = {s: i for i, s in enumerate(self.synsets)}
        # test backgrounds are held out: train blends the training pool, val/test the held-out one
        backgrounds = {
            "train": load_backgrounds(self.backgrounds_dir, pool="train") if self.background_prob > 0 else [],
            "heldout": load_backgrounds(self.backgrounds_dir, pool="heldout")
            if self.test_background == "images" else []}
        self.problems = list(problems)
        # test_split=all (e.g. a handful of real models) serves evaluation only
        for name in ("test",) if self.test_split == "all" else ("train", "val", "test"):
            split_name = self.test_split if name == "test" else name
            chosen = self._records_for(records, split_name)
            if not chosen:
                raise R2N2Error(f"{self.root}: split '{split_name}' has no models for {self.category_names}")
            key = (str(self.root.resolve()), tuple((r.synset, r.model) for r in chosen), self.views,
                   tuple(category_of[r.synset] for r in chosen), str(self.cache_dir))
            if key not in _INDEX_CACHE:
                # always collect every bad file first ("skip"), so that one message lists them all
                _INDEX_CACHE[key] = self._index(chosen, category_of)
            index, bad = _INDEX_CACHE[key]
            self.problems += bad
            if index is None:
                continue
            train = name == "train"
            use_bg = self.background_prob if train else float(self.test_background == "images")
            self.datasets[name] = R2N2Views(
                index, self.image_size, crop_shift=self.crop_shift if train else 0,
                crop_scale=self.crop_scale if train else 0.0, background_prob=use_bg,
                backgrounds=backgrounds["train" if train else "heldout"],
                seed=self.seed + (0 if train else 1000 + SPLITS.index(name)), deterministic=not train,
                augment=self.augment if train else None)
        if self.problems and self.on_bad_file == "error":
            self.datasets = {}
            raise BadDataError(self.problems)
        missing = [n for n in (("test",) if self.test_split == "all" else SPLITS) if n not in self.datasets]
        if missing:
            raise R2N2Error(f"{self.root}: no usable models left in split(s) {missing} after leaving out "
                            f"{self.skipped_count} bad file(s)")
        if self.problems:
            log.warning("data.on_bad_file=skip: %d bad file(s) left out (listed above)", self.skipped_count)
        for name, ds in self.datasets.items():
            log.info("%s: %d models × %d views", name, len(ds.index), ds.index.views)

    def _index(self, chosen: list[ModelRecord], category_of: dict[str, int]) -> tuple[ModelIndex | None, list]:
        threads = max(2, min(8, os.cpu_count() or 2))  # PNG decoding threads
        if self.cache_dir is None:
            return build_index(chosen, category_of, self.views, "skip", workers=threads)
        # the global rank before any process group exists (Lightning reads RANK / LOCAL_RANK / SLURM_PROCID)
        rank = int(getattr(rank_zero_only, "rank", 0) or 0)
        return cached_index(self.root, chosen, category_of, self.views, self.cache_dir, rank=rank, workers=threads)

    @property
    def skipped_count(self) -> int:
        return len({p.path for p in self.problems})

    # ------------------------------------------------------------------ loaders
    def _world(self) -> tuple[int, int, int]:
        """(world size, global rank, local world size) of the attached trainer, else of this process alone."""
        trainer = self.trainer
        if trainer is None:
            return 1, 0, int(os.environ.get("LOCAL_WORLD_SIZE", 1))
        return int(trainer.world_size), int(trainer.global_rank), int(trainer.num_devices)

    def _loader(self, name: str, shuffle: bool) -> DataLoader:
        world, rank, local_world = self._world()
        pin = self.trainer is not None and isinstance(self.trainer.accelerator, CUDAAccelerator)
        return rank_loader(self.datasets[name], name, shuffle,
                           self.rank_batch_size(world) if shuffle else self.eval_batch_size, self.num_workers,
                           self.seed, world, rank, local_world, pin_memory=pin)

    def rank_batch_size(self, world_size: int) -> int:
        """Each rank's share of ``batch_size`` (:func:`psvh.data.loaders.rank_batch_size`)."""
        return rank_batch_size(self.batch_size, world_size)

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", shuffle=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", shuffle=False)

    def with_test_split(self, split: str) -> "R2N2DataModule":
        """This (set-up) data module serving its ``split`` ("val") as the test split: the same datasets, nothing
        read again; e.g. to choose thresholds on val (:mod:`psvh.evaluation.thresholds`)."""
        if split not in self.datasets:
            raise R2N2Error(f"{self.root}: no '{split}' split to evaluate on (data.test_split={self.test_split})")
        other = copy.copy(self)
        other.datasets = dict(self.datasets, test=self.datasets[split])
        other.test_split = split
        return other

    def protocol(self) -> dict:
        """What the test numbers were measured on (written into metrics.json)."""
        test = self.datasets["test"]
        return {"dataset_root": str(self.root), "categories": self.category_names, "test_split": self.test_split,
                "split_sha256_12": self.split_hash(), "test_objects": len(test.index),
                "views_per_model": test.index.views, "test_images": len(test),
                "test_background": self.test_background, "image_size": self.image_size, "splits": self.splits,
                "skipped_bad_files": self.skipped_count, "split_source": self.split_source, **self.split_counts}

