"""psvh.evaluation.thresholds: the threshold is chosen from val numbers alone and the test block is read at it."""

from __future__ import annotations

import pytest

from psvh.evaluation.thresholds import choose_threshold, val_chosen


def blocks(means: dict[str, float | None]) -> dict[str, dict]:
    return {t: {"per_category": {"car": m}, "mean": m, "sample_mean": m} for t, m in means.items()}


def test_the_best_val_mean_wins():
    assert choose_threshold(blocks({"0.2": 0.50, "0.3": 0.61, "0.4": 0.60, "0.5": 0.55})) == "0.3"


def test_ties_go_to_the_papers_threshold_then_the_lowest():
    assert choose_threshold(blocks({"0.2": 0.6, "0.3": 0.6, "0.4": 0.6, "0.5": 0.5})) == "0.4"
    assert choose_threshold(blocks({"0.2": 0.5, "0.3": 0.6, "0.4": 0.5, "0.5": 0.6})) == "0.3"


def test_categories_without_samples_and_an_empty_val_split():
    assert choose_threshold(blocks({"0.2": None, "0.3": 0.4})) == "0.3"
    with pytest.raises(ValueError, match="empty val split"):
        choose_threshold(blocks({"0.4": None}))


def test_the_choice_never_reads_test_numbers():
    val = blocks({"0.2": 0.5, "0.3": 0.7, "0.4": 0.6, "0.5": 0.4})
    test_a = blocks({"0.2": 0.9, "0.3": 0.1, "0.4": 0.2, "0.5": 0.3})   # test's own best would be 0.2
    test_b = blocks({"0.2": 0.0, "0.3": 0.0, "0.4": 0.0, "0.5": 1.0})   # ... or 0.5
    a, b = val_chosen(val, test_a), val_chosen(val, test_b)
    assert a["threshold"] == b["threshold"] == 0.3 and a["val_mean"] == b["val_mean"] == 0.7
    assert a["test"] == test_a["0.3"] and b["test"] == test_b["0.3"]


def test_fscore_thresholds_are_chosen_on_val_by_their_own_mean(monkeypatch):
    """psvh.pipeline.thresholds_chosen_on_val: the val evaluations (the only data it evaluates) decide every
    threshold; F-score picks its own (0.5 here), not IoU's (0.3), and two different test results get the same
    choice, each reported at it."""
    from psvh import pipeline

    val_split = object()
    val_after = {"iou_after": blocks({"0.2": 0.5, "0.3": 0.7, "0.4": 0.6, "0.5": 0.4}),
                 "fscore_after": blocks({"0.2": 0.1, "0.3": 0.2, "0.4": 0.3, "0.5": 0.35})}
    val_before = {"iou": blocks({"0.2": 0.6, "0.3": 0.5, "0.4": 0.4, "0.5": 0.3}),
                  "fscore": blocks({"0.2": 0.2, "0.3": 0.4, "0.4": 0.3, "0.5": 0.1})}

    def cached_evaluation(cfg, stage, checkpoint, datamodule, out_dir=None):
        assert datamodule is val_split
        return val_after

    def coarse_reference(cfg, checkpoint, datamodule):
        assert datamodule is val_split
        return val_before

    monkeypatch.setattr(pipeline, "cached_evaluation", cached_evaluation)
    monkeypatch.setattr(pipeline, "coarse_reference", coarse_reference)
    checkpoints = {"finetune": "f.ckpt", "coarse": "c.ckpt"}
    chosen = []
    for best_on_test in ("0.2", "0.4"):  # the test split's own best threshold, every metric
        test = blocks({t: 0.9 if t == best_on_test else 0.1 for t in ("0.2", "0.3", "0.4", "0.5")})
        metrics = {"test": {"iou_after": test, "fscore_after": test}, "before_refine": {"iou": test, "fscore": test}}
        out = pipeline.thresholds_chosen_on_val(None, "finetune", checkpoints, metrics, val_split)
        assert {k: v["test"] for k, v in out.items()} == {
            "iou_after": test["0.3"], "fscore_after": test["0.5"], "iou_before": test["0.2"],
            "fscore_before": test["0.3"]}
        chosen.append({k: (v["threshold"], v["val_mean"]) for k, v in out.items()})
    assert chosen[0] == chosen[1] == {"iou_after": (0.3, 0.7), "fscore_after": (0.5, 0.35),
                                      "iou_before": (0.2, 0.6), "fscore_before": (0.3, 0.4)}


def test_without_fscore_blocks_only_iou_is_chosen(monkeypatch):
    from psvh import pipeline

    val = {"iou_after": blocks({"0.3": 0.7, "0.4": 0.6})}
    monkeypatch.setattr(pipeline, "cached_evaluation", lambda *args, **kwargs: val)
    metrics = {"test": {"iou_after": blocks({"0.3": 0.1, "0.4": 0.2})}}
    assert set(pipeline.thresholds_chosen_on_val(None, "finetune", {"finetune": "f"}, metrics, None)) == {"iou_after"}
