"""psvh.evaluation.fscore_bench runs and reports every figure, on the smallest input."""

from __future__ import annotations

from psvh.evaluation import fscore_bench


def test_bench_reports_every_figure(capsys):
    out = fscore_bench.main(["--models", "1", "--views", "2", "--repeats", "1"])
    assert out["grids"] == 2 and out["cpu"]
    for key in ("grid_ms_gt_shared", "grid_ms_gt_own", "image_ms_evaluator_without", "image_ms_evaluator_with"):
        assert out[key] > 0
    assert "ms per grid" in capsys.readouterr().out
