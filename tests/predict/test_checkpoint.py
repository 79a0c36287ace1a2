"""``psvh.predict.checkpoint``: the default model is chosen by the config stored in each checkpoint."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
import torch

from psvh.predict.checkpoint import default_checkpoint


def _fake(root: Path, folder: str, ablation: str | None, mtime: float) -> Path:
    """``root/stages/<folder>/final.ckpt`` with no weights and a stored config naming ``ablation`` (none: no
    config); its folder's config.yaml says ``name: full`` whatever is stored, which must not count."""
    path = root / "stages" / folder / "final.ckpt"
    path.parent.mkdir(parents=True)
    config = None if ablation is None else {"ablation": {"name": ablation}}
    torch.save({"state_dict": {}, "psvh": {"stage": folder.split("-")[0], "config": config}}, path)
    (path.parent / "config.yaml").write_text("ablation:\n  name: full\n")
    os.utime(path, (mtime, mtime))
    return path


def test_default_checkpoint_prefers_newest_finetune(tmp_path, checkpoint):
    stages = tmp_path / "stages"
    for i, name in enumerate(("refine-a", "finetune-old", "finetune-new")):
        (stages / name).mkdir(parents=True)
        shutil.copy(checkpoint, stages / name / "final.ckpt")
        os.utime(stages / name / "final.ckpt", (1e9 + i, 1e9 + i))
    assert default_checkpoint(tmp_path) == stages / "finetune-new" / "final.ckpt"
    shutil.rmtree(stages / "finetune-old")
    shutil.rmtree(stages / "finetune-new")
    assert default_checkpoint(tmp_path) == stages / "refine-a" / "final.ckpt"


def test_full_model_chosen_by_stored_config_not_folder_text(tmp_path):
    full = _fake(tmp_path, "finetune-a", "full", 1e9)
    _fake(tmp_path, "finetune-b", "no_hull", 1e9 + 1)         # newer, but an ablation
    _fake(tmp_path, "refine-c", "full", 1e9 + 2)              # newer, but an earlier stage
    assert default_checkpoint(tmp_path) == full


def test_without_a_full_model_the_newest_finetune_is_chosen(tmp_path):
    _fake(tmp_path, "finetune-a", "no_hull", 1e9)
    newest = _fake(tmp_path, "finetune-b", "gt_hull", 1e9 + 1)
    assert default_checkpoint(tmp_path) == newest


def test_unreadable_checkpoints_are_skipped_with_a_warning_naming_them(tmp_path):
    full = _fake(tmp_path, "finetune-a", "full", 1e9)
    broken = _fake(tmp_path, "finetune-b", "full", 1e9 + 1)
    broken.write_bytes(b"not a checkpoint")
    os.utime(broken, (1e9 + 1, 1e9 + 1))
    bare = _fake(tmp_path, "finetune-c", None, 1e9 + 2)       # readable, but stores no config
    with pytest.warns(UserWarning, match=r"skipping .*finetune-b/final.ckpt: .*cannot read checkpoint"):
        with pytest.warns(UserWarning, match=r"skipping .*finetune-c/final.ckpt: .*no stored psvh config"):
            assert default_checkpoint(tmp_path) == full
    full.unlink()
    bare.unlink()
    refine = _fake(tmp_path, "refine-a", "full", 1e9)         # no finetune can be read: the refine one
    with pytest.warns(UserWarning, match="finetune-b"):
        assert default_checkpoint(tmp_path) == refine


def test_no_stages_folder_gives_none(tmp_path):
    assert default_checkpoint(tmp_path) is None
