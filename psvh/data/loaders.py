"""The DataLoader of one rank (what :class:`psvh.data.datamodule.R2N2DataModule` serves): its sampler — an
:class:`~psvh.data.dataset.EpochShuffleSampler` in training (Lightning shards it under DDP and calls its
``set_epoch``), an ``UnrepeatedDistributedSampler`` for val and test under DDP, so every image is evaluated exactly
once (shards may differ in length by one) — its batch, its worker processes and memory pinning."""

from __future__ import annotations

import os

from lightning.pytorch.overrides.distributed import UnrepeatedDistributedSampler
from torch.utils.data import DataLoader, Dataset

from psvh.data.dataset import EpochShuffleSampler


def resolve_num_workers(num_workers: int | str, local_world_size: int = 1, cpus: int | None = None) -> int:
    """``"auto"``: 0 (in-process loading) on machines with ≤ 4 CPU cores, else the cores per local rank
    minus one for the training process, capped at 8; an int is used as given."""
    if num_workers != "auto":
        if isinstance(num_workers, str) and not num_workers.isdigit():
            raise ValueError(f"data.num_workers must be 'auto' or an int >= 0, got {num_workers!r}")
        return int(num_workers)
    if cpus is None:
        cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    if cpus <= 4:
        return 0
    return max(1, min(8, cpus // max(1, local_world_size) - 1))


def rank_batch_size(batch_size: int, world_size: int, setting: str = "training.batch_size") -> int:
    """Each rank's share of ``batch_size``, which is the batch of one optimiser step over all ranks: learning
    rates and milestones then mean the same at any world size. ``setting``: the config key the count comes from,
    named in the error."""
    if batch_size % world_size:
        raise ValueError(f"{setting}={batch_size} (images of one step, all ranks together) is not divisible by "
                         f"the {world_size} ranks; set {setting} to a multiple of {world_size}")
    return batch_size // world_size


def rank_loader(dataset: Dataset, name: str, shuffle: bool, batch_size: int, num_workers: int | str, seed: int,
                world: int, rank: int, local_world: int, pin_memory: bool) -> DataLoader:
    """The loader of split ``name`` on global ``rank`` of ``world`` (``local_world`` ranks on this machine).

    shuffle: training (epoch-seeded shuffle, incomplete last batch dropped); else every image once, in order.
    batch_size: this rank's batch; num_workers: as :func:`resolve_num_workers` takes it."""
    if shuffle:  # Lightning shards this sampler under DDP and calls its set_epoch every epoch
        sampler = EpochShuffleSampler(len(dataset), seed=seed)
    elif world > 1:  # unpadded shards: every image evaluated exactly once (Lightning leaves these alone)
        if len(dataset) < world:
            raise ValueError(f"{name} split has {len(dataset)} image(s), fewer than the {world} ranks")
        sampler = UnrepeatedDistributedSampler(dataset, num_replicas=world, rank=rank, shuffle=False)
    else:
        sampler = None
    workers = resolve_num_workers(num_workers, local_world)
    return DataLoader(dataset, batch_size=batch_size, sampler=sampler, num_workers=workers, drop_last=shuffle,
                      persistent_workers=workers > 0, pin_memory=pin_memory)
