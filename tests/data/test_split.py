"""psvh.data.split: the one 3D-R2N2 split rule, shared by the generator's split.json and the data module."""

from pathlib import Path

import pytest

from psvh.data import generate
from psvh.data.datamodule import protocol_split
from psvh.data.r2n2 import ModelRecord
from psvh.data.split import split_ids


def _records(ids_per_synset):
    return [ModelRecord(synset=s, model=m, rendering_dir=Path(s, m, "rendering"), voxel_path=Path(s, m, "model.binvox"))
            for s, ids in ids_per_synset.items() for m in ids]


@pytest.mark.parametrize("n", range(1, 26))
def test_generator_and_datamodule_split_alike(n):
    ids = {"02958343": [f"{i:03d}" for i in range(n)][::-1], "03001627": [f"c{i:03d}" for i in range(n)]}
    written = generate.split_ids(ids)  # what generate_dataset writes into split.json
    assert protocol_split(_records(ids)) == written
    for s in ids:
        parts = written["train"][s] + written["val"][s] + written["test"][s]
        assert parts == sorted(ids[s])
        if n >= 2:
            assert len(written["train"][s]) >= 1 and len(written["test"][s]) >= 1


def test_split_floors_like_3d_r2n2():
    s = split_ids({"a": [f"{i:02d}" for i in range(20)]})
    assert [len(s[k]["a"]) for k in ("train", "val", "test")] == [15, 1, 4]  # train + val = floor(0.8 * 20) = 16; rounding gave 14/2/4
