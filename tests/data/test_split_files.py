"""Split files of the field (psvh.data.split_files) as the data module reads them: a Pix2Vox ShapeNet.json,
precedence of ROOT/split.json, the source and counts in protocol(), a file without val."""

from __future__ import annotations

import json
import logging
import shutil

import pytest

from psvh.data.datamodule import R2N2DataModule
from psvh.data.r2n2 import R2N2Error
from psvh.data.split_files import read_pix2vox

CAR, CHAIR = "02958343", "03001627"


@pytest.fixture
def bare_tree(tiny_r2n2, tmp_path):
    """A copy of the tiny tree (car + chair, 3 models each) without split.json, and its model ids."""
    root = tmp_path / "tree"
    shutil.copytree(tiny_r2n2, root)
    split = json.loads((root / "split.json").read_text())
    (root / "split.json").unlink()
    ids = {s: sorted(m for part in ("train", "val", "test") for m in split[part].get(s, [])) for s in (CAR, CHAIR)}
    return root, ids


def _pix2vox(ids, with_val=True, extra_missing=None):
    entries = []
    for synset, name in ((CAR, "car"), (CHAIR, "chair")):
        a, b, c = ids[synset]
        entry = {"taxonomy_id": synset, "taxonomy_name": name, "baseline": {"1-view": 0.5},
                 "train": [c] if with_val else [c, a], "test": [a] if with_val else [b]}
        if with_val:
            entry["val"] = [b]
        entries.append(entry)
    if extra_missing:
        entries[0]["test"].append(extra_missing)
    return entries


def _dm(root, **kwargs):
    return R2N2DataModule(str(root), ["car", "chair"], background_prob=0.0, num_workers=0, cache_dir=None,
                          **kwargs)


def test_pix2vox_file_in_root_is_read_and_a_missing_model_is_counted(bare_tree, caplog):
    root, ids = bare_tree
    (root / "ShapeNet.json").write_text(json.dumps(_pix2vox(ids, extra_missing="not_on_disk_0001")))
    dm = _dm(root)
    with caplog.at_level(logging.WARNING):
        dm.setup()
    assert dm.split["test"][CAR] == [ids[CAR][0], "not_on_disk_0001"]  # kept as listed: the hash names the file
    assert dm.split["train"][CHAIR] == [ids[CHAIR][2]] and dm.split["val"][CHAIR] == [ids[CHAIR][1]]
    p = dm.protocol()
    assert p["split_source"] == "pix2vox:ShapeNet.json"
    assert (p["split_listed_missing"], p["split_unlisted_on_disk"], p["split_val_carved"]) == (1, 0, False)
    assert p["test_objects"] == 2  # the listed models present: one car, one chair
    assert "1 listed model(s) are not in the tree" in caplog.text


def test_split_file_option_is_read_and_other_synsets_of_the_file_ignored(bare_tree, tmp_path):
    root, ids = bare_tree
    entries = _pix2vox(ids) + [{"taxonomy_id": "04379243", "taxonomy_name": "table", "train": ["t"], "val": [],
                                "test": []}]
    elsewhere = tmp_path / "splits" / "Pix2Vox.json"
    elsewhere.parent.mkdir()
    elsewhere.write_text(json.dumps(entries))
    dm = _dm(root, split_file=str(elsewhere))
    dm.setup()
    p = dm.protocol()
    assert p["split_source"] == "pix2vox:Pix2Vox.json"
    assert (p["split_listed_missing"], p["split_unlisted_on_disk"]) == (0, 0)


def test_unlisted_model_on_disk_is_counted(bare_tree, caplog):
    root, ids = bare_tree
    entries = _pix2vox(ids)
    entries[0]["train"] = [ids[CAR][2], ids[CAR][1]]
    entries[0]["val"] = []  # car b moves to train; chair b is in no list
    entries[1]["val"] = [ids[CHAIR][2]]
    entries[1]["train"] = []
    entries[1]["train"] = [ids[CHAIR][2]]
    entries[1]["val"] = []
    (root / "ShapeNet.json").write_text(json.dumps(entries))
    dm = _dm(root)
    with caplog.at_level(logging.WARNING), pytest.raises(R2N2Error, match="split 'val' has no models"):
        dm.setup()  # an empty val is an error, as before; the unlisted model was counted first
    assert dm.split_counts["split_unlisted_on_disk"] == 1
    assert "1 model(s) in the tree are in no split" in caplog.text


def test_split_json_takes_precedence_and_ignored_option_warns(tiny_r2n2, tmp_path, caplog):
    fake = tmp_path / "ShapeNet.json"
    fake.write_text("[]")
    dm = _dm(tiny_r2n2, split_file=str(fake))
    with caplog.at_level(logging.WARNING):
        dm.setup()
    assert dm.protocol()["split_source"] == "split.json"
    assert dm.protocol()["split_listed_missing"] == 0
    assert "is ignored" in caplog.text


def test_protocol_rule_without_any_file(bare_tree):
    root, _ = bare_tree
    dm = _dm(root)
    dm.setup()
    assert dm.protocol()["split_source"] == "protocol"


def test_file_without_val_carves_val_from_train(bare_tree, caplog):
    root, ids = bare_tree
    (root / "ShapeNet.json").write_text(json.dumps(_pix2vox(ids, with_val=False)))
    dm = _dm(root)
    with caplog.at_level(logging.WARNING):
        dm.setup()
    a, b, c = ids[CAR]
    assert dm.split["val"][CAR] == [c] and dm.split["train"][CAR] == [a] and dm.split["test"][CAR] == [b]
    assert dm.protocol()["split_val_carved"] is True
    assert "no 'val' list" in caplog.text


def test_missing_split_file_option_is_an_error(bare_tree, tmp_path):
    root, _ = bare_tree
    with pytest.raises(R2N2Error, match="no such file"):
        _dm(root, split_file=str(tmp_path / "nope.json")).setup()


@pytest.mark.parametrize("content, match", [
    ({"train": {}}, "expected a Pix2Vox ShapeNet.json"),
    ([{"taxonomy_id": CHAIR, "train": [], "test": []}], r"no entry for synset\(s\) \['02958343'\]"),
    ([{"taxonomy_id": CAR, "train": ["x"], "val": [], "test": ["x"]}], "in both train and test"),
    ([{"taxonomy_id": CAR, "val": [], "test": ["x"]}], r"has no list \['train'\]"),
])
def test_bad_pix2vox_files_name_the_problem(tmp_path, content, match):
    path = tmp_path / "ShapeNet.json"
    path.write_text(json.dumps(content))
    with pytest.raises(R2N2Error, match=match):
        read_pix2vox(path, [CAR])
