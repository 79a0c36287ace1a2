"""The data module's loaders (psvh.data.datamodule through psvh.data.loaders): DDP eval shards, epoch-dependent
training items, worker settings, splits=all."""

from __future__ import annotations

import logging
from types import SimpleNamespace

import pytest
import torch
from lightning.pytorch.accelerators import CPUAccelerator, CUDAAccelerator

from psvh.data.datamodule import R2N2DataModule
from psvh.data.loaders import resolve_num_workers


def _fake_trainer(world: int, rank: int, accelerator=None):
    return SimpleNamespace(world_size=world, global_rank=rank, num_devices=world,
                           accelerator=accelerator or CPUAccelerator())


def _dm(root, tmp_path, **kwargs):
    kwargs.setdefault("categories", ["car", "chair"])
    return R2N2DataModule(str(root), background_prob=0.0, num_workers=0, cache_dir=str(tmp_path / "cache"),
                          **kwargs)


@pytest.mark.parametrize("views", [3, 1])
def test_uneven_eval_shards_cover_each_image_once(tiny_r2n2, tmp_path, views):
    # one car in val and one in test: 3 (odd) or 1 image(s); 2 ranks
    dm = _dm(tiny_r2n2, tmp_path, categories=["car"], views=views, eval_batch_size=2)
    dm.setup()
    for name in ("val", "test"):
        n = len(dm.datasets[name])
        if n < 2:
            dm.trainer = _fake_trainer(2, 0)
            with pytest.raises(ValueError, match=f"{name} split has 1 image\\(s\\), fewer than the 2 ranks"):
                getattr(dm, f"{name}_dataloader")()
            continue
        seen = []
        for rank in (0, 1):
            dm.trainer = _fake_trainer(2, rank)
            loader = getattr(dm, f"{name}_dataloader")()
            for batch in loader:
                seen += list(zip(batch["model_index"].tolist(), batch["view"].tolist()))
        assert sorted(seen) == [divmod(i, views) for i in range(n)]  # each image once: no padding duplicate


def test_train_items_change_with_the_epoch_and_eval_items_do_not(tiny_r2n2, tmp_path):
    dm = R2N2DataModule(str(tiny_r2n2), ["car", "chair"], crop_shift=3, background_prob=0.5, num_workers=0,
                        test_background="images", batch_size=2, cache_dir=str(tmp_path / "cache"))
    dm.setup()
    torch.manual_seed(0)  # the training draws also depend on torch.initial_seed()

    def epoch_items(loader, epoch):
        loader.sampler.set_epoch(epoch)  # what Lightning's loops call
        out = {}
        for batch in loader:
            for i, (m, v) in enumerate(zip(batch["model_index"].tolist(), batch["view"].tolist())):
                out[(m, v)] = (batch["image"][i], batch["pose"][i])
        return out

    train = dm.train_dataloader()
    a, b = epoch_items(train, 0), epoch_items(train, 1)
    common = a.keys() & b.keys()
    assert common
    changed = sum(not (torch.equal(a[k][0], b[k][0]) and torch.equal(a[k][1], b[k][1])) for k in common)
    assert changed > len(common) // 2  # a new crop shift and/or background per epoch for (nearly) every item
    again = epoch_items(train, 1)  # and the same ones when an epoch is replayed
    assert all(torch.equal(b[k][0], again[k][0]) and torch.equal(b[k][1], again[k][1]) for k in b)
    test = dm.test_dataloader()
    first = [x["image"] for x in test]
    for epoch in (1, 5):
        dm.datasets["test"].set_epoch(epoch)
        assert all(torch.equal(x, y["image"]) for x, y in zip(first, test))


def test_persistent_workers_see_the_new_epoch(tiny_r2n2, tmp_path):
    dm = R2N2DataModule(str(tiny_r2n2), ["car"], crop_shift=3, background_prob=0.0, num_workers=1,
                        batch_size=1, cache_dir=str(tmp_path / "cache"), views=2)
    dm.setup()
    loader = dm.train_dataloader()
    assert loader.persistent_workers

    def poses(epoch):
        loader.sampler.set_epoch(epoch)
        return {(int(b["model_index"]), int(b["view"])): b["pose"][0] for b in loader}

    p0, p1 = poses(0), poses(1)
    assert p0.keys() == p1.keys() and any(not torch.equal(p0[k], p1[k]) for k in p0)


def test_cached_and_in_memory_modules_give_the_same_batches(tiny_r2n2, tmp_path):
    kw = dict(categories=["car", "chair"], crop_shift=2, background_prob=0.5, num_workers=0, batch_size=3)
    cached = R2N2DataModule(str(tiny_r2n2), cache_dir=str(tmp_path / "cache"), **kw)
    memory = R2N2DataModule(str(tiny_r2n2), cache_dir=None, **kw)
    cached.setup()
    memory.setup()
    assert cached.datasets["train"].index.source is not None and memory.datasets["train"].index.source is None
    for name in ("train_dataloader", "test_dataloader"):
        for x, y in zip(getattr(cached, name)(), getattr(memory, name)()):
            assert all(torch.equal(x[k], y[k]) for k in x)
    assert cached.protocol() == memory.protocol()


def test_splits_all_puts_every_model_everywhere_and_says_so(tiny_r2n2, tmp_path, caplog):
    with caplog.at_level(logging.WARNING, logger="psvh.data.datamodule"):
        dm = _dm(tiny_r2n2, tmp_path, splits="all", views=2)
        dm.setup()
    assert "NOT held out" in caplog.text
    names = {n: dm.datasets[n].index.names for n in ("train", "val", "test")}
    assert len(names["train"]) == 6 and names["train"] == names["val"] == names["test"]
    assert dm.protocol()["splits"] == "all" and dm.protocol()["test_objects"] == 6
    protocol = _dm(tiny_r2n2, tmp_path, views=2)
    protocol.setup()
    assert protocol.protocol()["splits"] == "protocol" and len(protocol.datasets["train"].index) == 2
    assert protocol.split_hash() != dm.split_hash()
    with pytest.raises(ValueError, match="data.splits must be 'protocol' or 'all', got 'some'"):
        _dm(tiny_r2n2, tmp_path, splits="some")


def test_num_workers_auto_and_pin_memory(tiny_r2n2, tmp_path):
    assert resolve_num_workers("auto", 1, cpus=2) == 0 and resolve_num_workers("auto", 1, cpus=4) == 0
    assert resolve_num_workers("auto", 1, cpus=16) == 8 and resolve_num_workers("auto", 4, cpus=16) == 3
    assert resolve_num_workers("auto", 8, cpus=8) == 1
    assert resolve_num_workers(3) == 3 and resolve_num_workers("2") == 2
    with pytest.raises(ValueError, match="data.num_workers must be 'auto' or an int >= 0, got 'many'"):
        resolve_num_workers("many")
    dm = _dm(tiny_r2n2, tmp_path, views=1)
    dm.setup()
    assert not dm.train_dataloader().pin_memory  # no trainer, or a CPU one
    dm.trainer = _fake_trainer(1, 0, CUDAAccelerator())
    assert dm.train_dataloader().pin_memory and dm.val_dataloader().pin_memory
