"""The test epoch as the pipeline runs it (a real ``trainer.test`` on the tiny dataset): results are computed
inside the epoch, one row per image, and one category (the field's usual one-model-per-class setup) works."""

from __future__ import annotations

import pytest
import torch
from hydra.utils import instantiate
from lightning.pytorch.trainer.states import TrainerStatus

from psvh.pipeline import build_module, build_trainer


def _test_epoch(compose_psvh, tiny_overrides, tmp_path, *overrides, spy=None):
    cfg = compose_psvh(*tiny_overrides, *overrides)
    dm = instantiate(cfg.data)
    dm.prepare_data()
    dm.setup()
    module = build_module(cfg, "eval", dm.category_names)
    if spy is not None:
        spy(module)
    trainer = build_trainer(cfg, "eval", tmp_path, quiet=True)
    trainer.test(module, datamodule=dm, verbose=False)
    return module, dm, trainer


def test_results_are_computed_inside_the_test_epoch(compose_psvh, tiny_overrides, tmp_path):
    """Under DDP the metric states must be synced while they are on the rank's device and the process group
    lives: after ``trainer.test`` returns, Lightning's teardown has moved them to the CPU."""
    seen: list = []

    def spy(module):
        ev = module.evaluator
        for metric in (ev.iou_coarse, ev.iou_refined, ev.silhouette_iou, ev.pose_error):
            compute = metric.compute

            def recorded(*args, _compute=compute, **kwargs):
                seen.append(module.trainer.state.status)
                return _compute(*args, **kwargs)

            metric.compute = recorded

    module, dm, trainer = _test_epoch(compose_psvh, tiny_overrides, tmp_path, spy=spy)
    assert trainer.state.status == TrainerStatus.FINISHED
    assert seen and all(s == TrainerStatus.RUNNING for s in seen), seen
    assert module.results is not None and module.results["iou_after"]["0.4"]["mean"] is not None
    assert len(module.per_sample["view"]) == len(dm.datasets["test"])


def test_one_category_gives_per_category_tables(compose_psvh, tiny_overrides, tmp_path):
    """torchmetrics returns 1-element results as 0-d tensors: every per-category entry must still be a
    one-key table, and the means equal that category's value."""
    module, dm, _ = _test_epoch(compose_psvh, tiny_overrides, tmp_path, "data.categories=[chair]")
    results = module.results
    assert dm.category_names == ["chair"]
    for name in ("iou_before", "iou_after"):
        for at in results[name].values():
            assert list(at["per_category"]) == ["chair"]
            assert at["per_category"]["chair"] == pytest.approx(at["mean"], abs=1e-4)
    assert list(results["silhouette_iou"]["per_category"]) == ["chair"]
    pose = results["pose"]
    for key in ("rotation_mean_deg_per_category", "translation_median_pct_per_category", "count"):
        assert list(pose[key]) == ["chair"], key
    assert pose["count"]["chair"] == len(dm.datasets["test"])
    assert isinstance(pose["rotation_median_deg"], float)
    rows = module.per_sample
    assert torch.equal(rows["category"], torch.zeros(len(dm.datasets["test"]), dtype=torch.int64))
