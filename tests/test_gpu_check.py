"""psvh.gpu_check: the parts that run on a CPU (hull comparison, report, GPU-hours arithmetic, metric
comparison, running without rerun-sdk). The CUDA comparison itself skips where no GPU is; the whole check is
``make gpu-check`` on a GPU machine."""

from __future__ import annotations

import importlib.util
import json
import sys

import pytest
import torch

from psvh.gpu_check import (REPO, Context, Skip, compare_hull, compare_metrics, format_report, hull_comparisons,
                            hull_inputs, hull_run, main, run_check, schedule_gpu_hours, write_report)

NO_CUDA = "CUDA-only: needs a GPU (python -m psvh.gpu_check runs this on one)"


def test_hull_float32_matches_float64_on_cpu():
    rows = hull_comparisons("cpu", dtypes=(torch.float32,), reference_dtype=torch.float64,
                            cases=[("bilinear", "autograd", 1), ("nearest", "paper", 1)])  # both of each
    assert len(rows) == 4  # 2 cases × 2 poses (in front of the camera, partly behind it)
    for row in rows:
        assert row["ok"], row
        assert row["hull"]["rel_max"] < 1e-4 and row["grad_pose"]["rel_max"] < 1e-3


def test_hull_inputs_cover_the_clamped_path():
    from psvh.geometry import pose_to_rt, unit_grid_centers, world_to_camera

    for near, behind in ((False, False), (True, True)):
        x = hull_inputs(near)
        R, t = pose_to_rt(x["pose"], x["K"])
        depth = world_to_camera(unit_grid_centers(32, dtype=torch.float64), R, t)[..., 2]
        assert bool((depth <= 1e-2).any()) == behind


def test_compare_hull_flags_a_wrong_gradient():
    x = hull_inputs(False)
    ref = hull_run(x, "cpu", torch.float64, "bilinear", "paper", 1)
    assert compare_hull(ref, ref, torch.float64, discontinuous=False)["ok"]
    bad = dict(ref, grad_pose=ref["grad_pose"] * torch.tensor([1, 1, 1, 1, 1, 1.01], dtype=torch.float64))
    result = compare_hull(bad, ref, torch.float32, discontinuous=False)
    assert not result["ok"] and not result["grad_pose"]["ok"] and result["hull"]["ok"]


@pytest.mark.skipif(not torch.cuda.is_available(), reason=NO_CUDA)
def test_hull_cuda_matches_cpu():
    rows = hull_comparisons(torch.device("cuda"))
    assert all(r["ok"] for r in rows), [r for r in rows if not r["ok"]]


def test_schedule_gpu_hours_hand_computed():
    # 80000 × 0.1 s + 80000 × 0.05 s + 40000 × 0.2 s = 8000 + 4000 + 8000 s = 20000 s = 5.556 h
    hours = schedule_gpu_hours({"coarse": 0.1, "refine": 0.05, "finetune": 0.2},
                               {"coarse": 80000, "refine": 80000, "finetune": 40000})
    assert hours == {"per_stage_h": {"coarse": 2.222, "refine": 1.111, "finetune": 2.222}, "total_h": 5.556}
    with pytest.raises(ValueError, match=r"no step time measured for stage\(s\) \['refine'\]"):
        schedule_gpu_hours({"coarse": 0.1, "finetune": 0.2}, {"coarse": 1, "refine": 1, "finetune": 1})


def test_paper_schedule_is_what_the_check_reads():
    from psvh.compose import compose_config

    cfg = compose_config("+stage=finetune", "training=paper")
    assert [int(cfg.training[s].max_steps) for s in ("coarse", "refine", "finetune")] == [80000, 80000, 40000]


def test_compare_metrics():
    a = {"iou_after": {"0.4": {"mean": 0.5, "per_category": {"car": 0.4}}}, "n": 10, "name": "x"}
    b = json.loads(json.dumps(a))
    b["iou_after"]["0.4"]["mean"] = 0.5004
    same = compare_metrics(a, b, atol=1e-3)
    assert same["equal"] and same["compared"] == 3 and same["worst"] == "iou_after/0.4/mean"
    assert not compare_metrics(a, b, atol=1e-4)["equal"]
    del b["n"]
    assert compare_metrics(a, b, atol=1e-3)["only_in_one"] == ["n"]


def test_report_records_pass_fail_skip(tmp_path):
    ctx = Context(torch.device("cpu"), True, tmp_path)

    def skipped(ctx):
        raise Skip("needs a GPU")

    checks = [run_check("good", lambda ctx: {"wall_s": 1.5}, ctx), run_check("bad", lambda ctx: 1 / 0, ctx),
              run_check("later", skipped, ctx)]
    assert [c["status"] for c in checks] == ["pass", "fail", "skip"]
    assert "ZeroDivisionError" in checks[1]["error"] and checks[1]["traceback"]
    report = {"device": "cpu", "gpu": None, "cpu": "test cpu", "torch": torch.__version__, "wall_s": 2.0,
              "checks": checks, "summary": {"pass": 1, "fail": 1, "skip": 1}}
    write_report(report, tmp_path / "report.json")
    assert json.loads((tmp_path / "report.json").read_text())["checks"][2]["note"] == "needs a GPU"
    text = format_report(report)
    assert "wall_s 1.5" in text and "needs a GPU" in text and "1 passed, 1 failed, 1 skipped" in text


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the no-GPU refusal")
def test_cuda_without_a_gpu_is_refused(tmp_path, capsys):
    assert main(["--device", "cuda", "--out", str(tmp_path)]) == 2
    assert "sees no CUDA device" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["gpu_check", "predict", "bench", "pipeline"])
def test_module_imports_without_rerun(name, monkeypatch):
    """A fresh copy of the module (a package: its ``__init__``, which imports its modules afresh) is executed
    with ``import rerun`` failing and psvh.callbacks (which imports rerun at module level) forgotten, so an eager
    rerun import anywhere in its chain raises here."""
    monkeypatch.setitem(sys.modules, "rerun", None)  # `import rerun` raises ModuleNotFoundError
    for forget in ("psvh.callbacks", f"psvh.{name}"):
        for cached in [m for m in sys.modules if m == forget or m.startswith(forget + ".")]:
            monkeypatch.delitem(sys.modules, cached)
    path = REPO / "psvh" / f"{name}.py"
    path = path if path.is_file() else REPO / "psvh" / name / "__init__.py"
    spec = importlib.util.spec_from_file_location(f"_no_rerun_{name}", path)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, module)
    spec.loader.exec_module(module)


def test_predict_writes_reconstructions_without_rerun(tmp_path, monkeypatch):
    from PIL import Image

    from psvh.bench import build_model
    from psvh.predict import predict_images

    monkeypatch.setitem(sys.modules, "rerun", None)  # `import rerun` raises ModuleNotFoundError
    Image.new("RGB", (96, 80), (200, 30, 30)).save(tmp_path / "red.png")
    model = build_model("cpu", torch.device("cpu"))
    with pytest.warns(UserWarning, match="rerun-sdk is not installed"):
        result = predict_images([tmp_path / "red.png"], model, tmp_path / "out", device="cpu")
    assert result["rrd"] is None and list(result["written"]) == ["red"]
    assert (tmp_path / "out" / "red_pose.json").is_file() and not (tmp_path / "out" / "predictions.rrd").exists()


def test_format_report_prints_the_readme_figures():
    paper = {"batch": 32, "precision": "bf16-mixed", "step_ms": {"coarse": 100.0, "refine": 50.0, "finetune": 200.0},
             "max_memory_allocated_gib": {"coarse": 9.5, "refine": 3.0, "finetune": 12.25},
             "paper_max_steps": {"coarse": 80000, "refine": 80000, "finetune": 40000},
             **schedule_gpu_hours({"coarse": 0.1, "refine": 0.05, "finetune": 0.2},
                                  {"coarse": 80000, "refine": 80000, "finetune": 40000}),
             "schedule_batch": 24, "how": "Σ max_steps × step time"}
    paper["schedule_gpu_hours"] = paper.pop("total_h")
    paper["schedule_gpu_hours_at_schedule_batch"] = round(paper["schedule_gpu_hours"] * 24 / 32, 3)
    report = {"device": "cuda", "gpu": "NVIDIA H100 80GB HBM3", "cpu": "x", "torch": "2.11", "wall_s": 200.0,
              "checks": [{"name": "paper_step", "status": "pass", "seconds": 30.0, "figures": paper}],
              "summary": {"pass": 1, "fail": 0, "skip": 0}}
    text = format_report(report)
    assert "NVIDIA H100 80GB HBM3" in text and "finetune 200.0" in text and "finetune 12.25" in text
    assert "5.556 GPU-hours at batch 32" in text and "≈ 4.167 scaled to its batch 24" in text
