"""Checks 1, 2, 5 and 6 of :mod:`psvh.gpu_check`, each a ``python -m psvh.…`` subprocess: the smoke chain,
its DDP evaluation (compared with :func:`compare_metrics`), prediction on demo images, and the bench."""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

from psvh.gpu_check.runner import DEMO_INPUTS, SMOKE, Context, Skip, require_trimesh, run_subprocess

def _numbers(tree, prefix: str = "") -> dict[str, float]:
    """Flatten the numeric leaves of a metrics tree to {"a/b/c": value}."""
    if isinstance(tree, dict):
        return {k: v for key, sub in tree.items() for k, v in _numbers(sub, f"{prefix}{key}/").items()}
    if isinstance(tree, (int, float)) and not isinstance(tree, bool):
        return {prefix.rstrip("/"): float(tree)}
    return {}


def compare_metrics(a: dict, b: dict, atol: float) -> dict:
    """Largest absolute difference over the numeric leaves two metric trees share, and the keys only one has."""
    na, nb = _numbers(a), _numbers(b)
    common = sorted(set(na) & set(nb))
    diffs = {k: abs(na[k] - nb[k]) for k in common}
    worst = max(diffs, key=diffs.get) if diffs else None
    return {"compared": len(common), "max_abs_diff": round(diffs[worst], 8) if worst else None, "worst": worst,
            "only_in_one": sorted(set(na) ^ set(nb))[:10], "atol": atol,
            "equal": bool(common) and diffs[worst] <= atol and not set(na) ^ set(nb)}


def _run_folder_precision(run: Path) -> str | None:
    import yaml

    try:
        return str(yaml.safe_load((run / "config.yaml").read_text())["trainer"]["precision"])
    except (OSError, KeyError, TypeError):
        return None


def check_smoke_chain(ctx: Context) -> dict:
    require_trimesh()
    run = ctx.root / "runs" / "smoke"
    wall, _ = run_subprocess(["-m", "psvh.run", "+stage=finetune", *SMOKE, ctx.trainer, f"hydra.run.dir={run}"],
                             ctx, "smoke_chain.log", timeout_s=600 if ctx.device.type == "cpu" else 180)
    metrics = json.loads((run / "metrics.json").read_text())
    ctx.found.update(smoke_metrics=metrics, smoke_ckpt=metrics["checkpoints"]["finetune"])
    iou = metrics["test"]["iou_after"]["0.4"]["mean"]
    return {"wall_s": round(wall, 1), "iou": iou, "precision": _run_folder_precision(run),
            "checkpoint": metrics["checkpoints"]["finetune"]}


def check_ddp_eval(ctx: Context) -> dict:
    if "smoke_ckpt" not in ctx.found:
        raise Skip("needs smoke_chain's finetune checkpoint")
    ckpt = ctx.out / "ddp_eval" / "final.ckpt"  # a copy: no evaluation cache beside it
    ckpt.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(ctx.found["smoke_ckpt"], ckpt)
    run = ctx.root / "runs" / "ddp_eval"
    wall, output = run_subprocess(["-m", "psvh.run", "+stage=eval", *SMOKE, "trainer=ddp", "trainer.devices=1",
                                   f"stage.ckpt={ckpt}", f"hydra.run.dir={run}"], ctx, "ddp_eval.log",
                                  timeout_s=300 if ctx.device.type == "cpu" else 120)
    metrics = json.loads((run / "metrics.json").read_text())
    backend = next((w.split("=")[1].strip(" ,") for w in output.split() if w.startswith("distributed_backend=")),
                   None)
    same = compare_metrics(metrics["test"], ctx.found["smoke_metrics"]["test"], ctx.metric_atol)
    precisions = {"ddp": _run_folder_precision(run), "single": _run_folder_precision(ctx.root / "runs" / "smoke")}
    figures = {"wall_s": round(wall, 1), "backend": backend, "precision": precisions, **same}
    expected = "nccl" if ctx.device.type == "cuda" else "gloo"
    if backend != expected:
        raise RuntimeError(f"DDP used backend {backend!r}, expected {expected!r}: {figures}")
    if not same["equal"]:
        raise RuntimeError(f"DDP metrics differ from the single-device ones: {same} (precisions {precisions})")
    return figures

def _predict_inputs(ctx: Context, count: int = 4) -> tuple[list[Path], str]:
    if DEMO_INPUTS.is_dir() and any(DEMO_INPUTS.glob("*.png")):
        return sorted(DEMO_INPUTS.glob("*.png"))[:count * 2], str(DEMO_INPUTS)
    from psvh.compose import compose_config

    root = Path(compose_config(*SMOKE, output_root=ctx.root).data.root)
    found = sorted(root.glob("ShapeNetRendering/*/*/rendering/00.png"))[:count]
    if not found:
        raise Skip(f"no demo inputs ({DEMO_INPUTS} absent) and no renderings under {root}")
    return found, f"renderings of the smoke dataset ({root})"


def check_predict(ctx: Context) -> dict:
    require_trimesh()
    if "smoke_ckpt" not in ctx.found:
        raise Skip("needs smoke_chain's finetune checkpoint")
    images, source = _predict_inputs(ctx)
    out = ctx.out / "predictions"
    shutil.rmtree(out, ignore_errors=True)
    wall, output = run_subprocess(["-m", "psvh.predict", *map(str, images), "--ckpt", ctx.found["smoke_ckpt"],
                                   "--out", str(out), "--device", ctx.device.type], ctx, "predict.log",
                                  timeout_s=300 if ctx.device.type == "cpu" else 90)
    poses = sorted(out.glob("*_pose.json"))
    if len(poses) != len(images):
        raise RuntimeError(f"{len(poses)} reconstructions for {len(images)} images: {output[-400:]}")
    figures = {"wall_s": round(wall, 1), "images": len(images), "source": source,
               "rrd": (out / "predictions.rrd").is_file(),
               "objs_with_faces": sum(1 for p in out.glob("*.obj") if not p.read_text().startswith("# psvh: empty"))}
    if importlib.util.find_spec("rerun") is None:
        figures["note"] = "rerun-sdk absent: no predictions.rrd"
    return figures


BENCH_COMPILE_S = 150.0  # what `bench --quick` needs with torch.compile of both presets (a guess: not yet timed)


def check_bench(ctx: Context) -> dict:
    """``python -m psvh.bench --device cuda --quick``; without torch.compile (``--no-compile``) when less than
    :data:`BENCH_COMPILE_S` of the time budget is left, and always on a CPU (compiling on 2 cores takes minutes)."""
    require_trimesh()  # its training part generates data
    out = ctx.out / "bench.json"
    left = ctx.left_s()
    compile_ = ctx.device.type == "cuda" and left >= BENCH_COMPILE_S
    extra = [] if compile_ else ["--no-compile"]
    wall, _ = run_subprocess(["-m", "psvh.bench", "--device", ctx.device.type, "--quick", "--out", str(out), *extra],
                             ctx, "bench.log", timeout_s=900 if ctx.device.type == "cpu" else max(left, 120.0))
    r = json.loads(out.read_text())
    note = None if compile_ else (
        "--no-compile: on a CPU" if ctx.device.type == "cpu" else
        f"--no-compile: {left:.0f} s of the {ctx.budget_s:.0f} s budget left (< {BENCH_COMPILE_S:.0f} s)")
    return {"wall_s": round(wall, 1), "args": ["--quick", *extra], "note": note,
            "cudnn_benchmark": r.get("cudnn_benchmark"),
            "matmul_gflops_per_s": r["matmul_gflops_per_s"],
            "forward_ms_per_image": {p: f["ms_per_image"] for p, f in r["forward"].items()},
            "forward_best_mode": {p: f["best"] for p, f in r["forward"].items()},
            "hull_share_pct": r["psvh_layer"]["hull_share_pct"], "training": r["training"]}
