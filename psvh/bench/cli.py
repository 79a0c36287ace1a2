"""The command line of ``python -m psvh.bench`` (see :mod:`psvh.bench`): runs the measurements, writes the
report atomically and prints it as a table."""

from __future__ import annotations

import argparse
import importlib
import json
import platform
import resource
import sys
from pathlib import Path

import torch

from psvh.bench.compare import bench_compare, format_compare
from psvh.bench.forward import BATCH, bench_forward, bench_hull_share, matmul_gflops
from psvh.bench.training import bench_training_and_data, training_cudnn_benchmark
from psvh.io import atomic_write_text
from psvh.precision import cpu_name, cpu_precision


def main(argv: list[str] | None = None) -> int:
    from psvh.allocator import keep_freed_memory

    keep_freed_memory()  # as psvh.run does, so the bench measures what make run runs
    usage = importlib.import_module(__package__).__doc__.split("\n\n")[0]  # the package's docstring
    parser = argparse.ArgumentParser(prog="python -m psvh.bench", description=usage)
    parser.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    parser.add_argument("--quick", action="store_true", help="fewer repeats (for a smoke check)")
    parser.add_argument("--no-compile", action="store_true", help="eager forward only (skips torch.compile)")
    parser.add_argument("--out", type=Path, default=Path("outputs/bench/latest.json"))
    parser.add_argument("--training-only", action="store_true",
                        help="only the training stages and data (skips the forward presets and the PSVH layer)")
    parser.add_argument("--compare", nargs="+", metavar="ARM",
                        help="only: the training steps of these config arms (each a quoted, space-separated override "
                             "string; '' = the default), interleaved in one process (psvh.bench.compare)")
    parser.add_argument("overrides", nargs="*", help="config overrides for the training measurement")
    args = parser.parse_args(argv)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print("error: --device cuda but torch sees no CUDA device", file=sys.stderr)
        return 2
    use_bf16 = device.type == "cuda" or cpu_precision() == "bf16-mixed"
    dtype = torch.bfloat16 if use_bf16 else None
    # as training has it, so that the bench does not overstate training speed (issue 12, item 10)
    cudnn_benchmark, cudnn_source = training_cudnn_benchmark(device)
    torch.backends.cudnn.benchmark = cudnn_benchmark
    repeat = 2 if args.quick else 5
    # machine: the architecture string (as before); cpu: the model name every timing is reported with
    report: dict = {"device": str(device), "machine": platform.processor() or platform.machine(), "cpu": cpu_name(),
                    "threads": torch.get_num_threads(), "autocast": "bfloat16" if use_bf16 else "float32",
                    "torch": torch.__version__, "batch": BATCH,
                    "cudnn_benchmark": cudnn_benchmark, "cudnn_benchmark_source": cudnn_source}
    if device.type == "cuda":
        report["gpu"] = torch.cuda.get_device_name()
    limit = matmul_gflops(device, torch.bfloat16 if use_bf16 else torch.float32)
    report["matmul_gflops_per_s"] = round(limit, 1)
    if args.compare:
        report["compare"] = bench_compare(args.compare, device, rounds=2 if args.quick else 3,
                                          steps=8 if args.quick else 12)
    elif not args.training_only:
        report["forward"] = {p: bench_forward(p, device, dtype, limit, repeat if p == "cpu" else max(2, repeat // 2),
                                              compile=not args.no_compile)
                             for p in ("cpu", "paper")}
        report["psvh_layer"] = bench_hull_share(device, dtype, repeat)
    if not args.compare:
        report["training"] = bench_training_and_data(device, steps=5 if args.quick else 15, limit=limit,
                                                     overrides=tuple(args.overrides))
    report["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    atomic_write_text(args.out, json.dumps(report, indent=2))
    print(format_report(report))
    print(f"→ {args.out}")
    return 0


def cpu_kind(cpuinfo: str | None = None) -> str:
    """One line for the README's two timings: does this CPU train in bf16 (AMX / avx512_bf16) or float32?"""
    if cpu_precision(cpuinfo) == "bf16-mixed":
        return "this CPU has AMX/avx512_bf16: bf16 autocast (the README's 'with AMX' make run time applies)"
    return ("this CPU has no AMX/avx512_bf16: float32 (the README's make run times without bf16 apply: AVX2 or "
            "AVX-512, float32)")


def format_report(r: dict) -> str:
    lines = [f"device {r['device']} ({r.get('gpu', r.get('cpu', r['machine']))}), {r['threads']} threads, "
             f"{r['autocast']}",
             *([cpu_kind()] if r["device"] == "cpu" else []),
             f"matmul 4096³: {r['matmul_gflops_per_s']:.0f} GFLOP/s (the limit below is relative to this)",
             f"cudnn.benchmark {r.get('cudnn_benchmark')}: as in training ({r.get('cudnn_benchmark_source', '?')})"]
    if "forward" in r:
        lines += ["", "mode: eager_nchw = eager, NCHW weights; eager = eager, channels-last (the default); "
                  "compiled = torch.compile, frozen", "",
                  f"{'preset':<8}{'mode':<12}{'ms/img':>10}{'GFLOPs/img':>12}{'GFLOP/s':>10}{'÷ matmul':>10}"]
        for preset, f in r["forward"].items():
            for mode in ("eager_nchw", "eager", "compiled"):
                if mode in f:
                    m = f[mode]
                    lines.append(f"{preset:<8}{mode:<12}{m['ms_per_image']:>10.2f}{f['gflops_per_image']:>12.3f}"
                                 f"{m['achieved_gflops_per_s']:>10.0f}{m['fraction_of_matmul']:>10.2f}")
            if "compile_s" in f:
                lines.append(f"{'':<8}(compile {f['compile_s']:.0f} s, not timed)")
            if "compile_error" in f:
                lines.append(f"{'':<8}compile failed: {f['compile_error']}")
    if "psvh_layer" in r:
        h = r["psvh_layer"]
        lines += ["", f"PSVH layer: {h['hull_fwd_bwd_ms']:.1f} ms of a {h['step_ms']:.0f} ms finetune step "
                  f"({h['hull_share_pct']:.1f} %)"]
    if "compare" in r:
        return "\n".join([*lines, "", format_compare(r["compare"]), f"peak RSS {r['peak_rss_mb']:.0f} MB"])
    t = r["training"]
    lines += ["", f"{'training':<10}{'images/s':>10}{'GFLOPs/step':>13}{'GFLOP/s':>10}{'÷ matmul':>10}"
              f"{'faults/step':>13}{'sys ms/step':>13}"]
    for s in ("coarse", "refine", "finetune"):
        fraction = t.get(f"train_{s}_fraction_of_matmul", 0)
        lines.append(f"{s:<10}{t[f'train_{s}_images_per_s']:>10.1f}{t[f'train_{s}_gflops_per_step']:>13.1f}"
                     f"{t[f'train_{s}_achieved_gflops_per_s']:>10.0f}{fraction:>10.2f}"
                     f"{t.get(f'train_{s}_page_faults_per_step', float('nan')):>13.0f}"
                     f"{t.get(f'train_{s}_system_ms_per_step', float('nan')):>13.1f}")
    steps = t["make_run_steps"]
    lines += [f"make run trains {t['make_run_training_tflops']} TFLOPs (forward + backward + optimiser; "
              f"{steps['coarse']}/{steps['refine']}/{steps['finetune']} steps)",
              f"data: generation {t['generation_views_per_s']} views/s; loader {t['loader_images_per_s']} images/s "
              f"= {t['loader_over_training']}× the fastest stage's consumption",
              f"peak RSS {r['peak_rss_mb']:.0f} MB"]
    return "\n".join(lines)
