"""The command line of :mod:`psvh.gpu_check`: the named checks in order, report.json rewritten after each, the
table at the end; exit 1 when a check failed, 2 when ``--device cuda`` sees no GPU."""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import platform
import shutil
import sys
import time
from pathlib import Path

import torch

from psvh.gpu_check.hull import check_hull_devices
from psvh.gpu_check.paper_step import check_paper_step
from psvh.gpu_check.runner import Context, format_report, run_check, write_report
from psvh.gpu_check.runs import check_bench, check_ddp_eval, check_predict, check_smoke_chain
from psvh.precision import cpu_name

CHECKS = {"smoke_chain": check_smoke_chain, "ddp_eval": check_ddp_eval, "hull_devices": check_hull_devices,
          "paper_step": check_paper_step, "predict": check_predict, "bench": check_bench}


def main(argv: list[str] | None = None) -> int:
    usage = importlib.import_module(__package__).__doc__.split("\n\n")[0]  # the package's docstring
    parser = argparse.ArgumentParser(prog="python -m psvh.gpu_check", description=usage)
    parser.add_argument("--device", default="cuda", choices=("cuda", "cpu"))
    parser.add_argument("--quick", action="store_true", help="the dry-run sizes (implied by --device cpu)")
    parser.add_argument("--out", type=Path, default=Path("outputs/gpu_check"), help="report.json and logs go here")
    parser.add_argument("--only", nargs="+", choices=list(CHECKS), help="run these checks only")
    parser.add_argument("--metric-atol", type=float, default=1e-3, help="ddp_eval: max |Δ| of any test metric")
    parser.add_argument("--budget-s", type=float, default=240.0,
                        help="time target of the whole check; bench skips torch.compile when too little is left")
    args = parser.parse_args(argv)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print("error: --device cuda but this torch sees no CUDA device (torch "
              f"{torch.__version__}); run it where a GPU is, or use --device cpu for a dry run", file=sys.stderr)
        return 2
    out = args.out.resolve()
    ctx = Context(device, args.quick or device.type == "cpu", out, args.metric_atol, args.budget_s)
    for owned in (ctx.root / "stages", ctx.root / "runs", out / "ddp_eval"):  # fresh training, never a reused stage
        shutil.rmtree(owned, ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    report: dict = {"device": str(device), "gpu": torch.cuda.get_device_name() if device.type == "cuda" else None,
                    "cpu": cpu_name(), "torch": torch.__version__, "python": platform.python_version(),
                    "optional_modules": {m: importlib.util.find_spec(m) is not None
                                         for m in ("rerun", "trimesh", "embreex", "rtree")},
                    "checks": []}
    for name in args.only or CHECKS:
        report["checks"].append(run_check(name, CHECKS[name], ctx))
        report["wall_s"] = round(time.perf_counter() - started, 1)
        report["summary"] = {s: sum(c["status"] == s for c in report["checks"]) for s in ("pass", "fail", "skip")}
        write_report(report, out / "report.json")  # after every check: a killed run keeps what it measured
    print(format_report(report))
    print(f"→ {out / 'report.json'}")
    return 1 if report["summary"]["fail"] else 0
