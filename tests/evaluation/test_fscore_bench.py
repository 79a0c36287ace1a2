"""psvh.evaluation.fscore_bench runs and reports every figure, on the smallest input."""

from __future__ import annotations

from psvh.evaluation import fscore_bench


def test_bench_reports_every_figure(capsys):
    out = fscore_bench.main(["--models", "1", "--views", "2", "--repeats", "1", "--workers", "2"])
    assert out["grids"] == 2 and out["cpu"] and out["workers"] == 2
    for key in ("grid_ms_gt_shared", "grid_ms_gt_own", "image_ms_evaluator_without", "image_ms_evaluator_with",
                "grid_wall_ms_in_process", "grid_wall_ms_workers"):
        assert out[key] > 0
    printed = capsys.readouterr().out
    assert "ms per grid" in printed and "in 2 worker processes" in printed
