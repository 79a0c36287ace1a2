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
