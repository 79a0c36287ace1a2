"""``python -m psvh.bench [--device cpu|cuda] [--quick]`` (``make bench``): speed against the machine's limit.

Measured in one process, so every figure is comparable with the matmul reference beside it:

* forward ms/image at batch 24 of the full network (V, S, P, PSVH layer, R) for the ``cpu`` and ``paper``
  presets — eager with NCHW weights, eager channels-last, and ``torch.compile``'d (Inductor, frozen
  weights) — their GFLOPs/image (FlopCounterMode), and achieved GFLOP/s ÷ the GFLOP/s of a large matmul in the
  dtype the network runs in (bf16 under autocast where the CPU has AMX, else float32);
* the PSVH layer's share of a finetune forward+backward step;
* training images/s per stage (``cpu`` preset, real Lightning stages on generated data);
* data generation views/s and data-loader images/s against what training consumes;
* peak RSS.

``torch.backends.cudnn.benchmark`` is set as training sets it: from the ``benchmark`` field of the composed
trainer config (``trainer=gpu`` on CUDA, ``trainer=cpu`` otherwise), with Lightning's rule for ``null`` (keep
torch's current value; ``deterministic: true`` turns it off). The report and the table say which it was.

Writes ``outputs/bench/latest.json`` (atomically) and prints a table.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import sys
import tempfile
import time
from contextlib import nullcontext
from pathlib import Path

import torch
from hydra.utils import instantiate
from torch.utils.flop_counter import FlopCounterMode

from psvh.compose import compose_config
from psvh.io import atomic_write_text
from psvh.precision import cpu_precision

REPO = Path(__file__).resolve().parents[1]
BATCH = 24


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def _timeit(fn, device: torch.device, repeat: int, warmup: int = 1) -> float:
    """Best (minimum) seconds per call over ``repeat`` calls.

    Every figure of the report, the matmul limit included, is a best-of-N, so that ratios compare like with
    like: on a shared machine the slower calls measure other tenants, not the code (timings here vary by
    ~25 % from run to run, and a best-of-N limit beside a median forward made the ratio swing with them).
    """
    for _ in range(warmup):
        fn()
    _sync(device)
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        _sync(device)
        times.append(time.perf_counter() - start)
    return min(times)


def _autocast(device: torch.device, dtype: torch.dtype | None):
    return torch.autocast(device.type, dtype=dtype) if dtype is not None else nullcontext()


def matmul_gflops(device: torch.device, dtype: torch.dtype, n: int = 4096) -> float:
    """GFLOP/s of an n×n×n matmul in ``dtype``: the practical compute limit of this machine."""
    a = torch.randn(n, n, device=device, dtype=dtype)
    b = torch.randn(n, n, device=device, dtype=dtype)
    return 2 * n**3 / _timeit(lambda: a @ b, device, repeat=10 if device.type == "cpu" else 30) / 1e9


def training_cudnn_benchmark(device: torch.device, *overrides: str) -> tuple[bool, str]:
    """The ``torch.backends.cudnn.benchmark`` value a training run on ``device`` uses, and where it comes from.

    Read from the composed trainer config's ``benchmark`` field (``trainer=gpu`` for CUDA, else the default
    trainer) with Lightning's rule: ``null`` keeps torch's current value, and ``deterministic: true`` makes
    ``null`` mean False.
    """
    trainer = "trainer=gpu" if device.type == "cuda" else "trainer=cpu"
    cfg = compose_config(trainer, *overrides)
    value = cfg.trainer.get("benchmark")
    source = f"{trainer} benchmark: {value}"
    if value is None:
        value = False if cfg.trainer.get("deterministic") else bool(torch.backends.cudnn.benchmark)
        source += f" (Lightning keeps torch's value: {value})"
    return bool(value), source


def build_model(preset: str, device: torch.device, channels_last: bool = True):
    """The full model of a preset (:func:`psvh.model.build_model`, untrained: speed does not depend on weights)."""
    from psvh.model import build_model as build

    cfg = compose_config(f"model={preset}")
    return build(cfg.model, cfg.hull, channels_last=channels_last).to(device).eval()


def full_forward(model, batch: dict) -> dict[str, torch.Tensor]:
    """The model on a :func:`fake_batch` with the predicted hull (the finetune and test path)."""
    return model(batch["image"], batch["K"], batch["category"], hull="predicted")


def fake_batch(device: torch.device, batch: int = BATCH) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    K = torch.tensor([[149.84, 0, 64.5], [0, 149.84, 64.5], [0, 0, 1.0]]).expand(batch, 3, 3)
    pose = torch.tensor([0.3, 0.93, 0.5, 0.0, 0.0, 2.0]).expand(batch, 6).clone()
    data = {"image": torch.rand(batch, 3, 128, 128, generator=g),
            "silhouette": (torch.rand(batch, 1, 128, 128, generator=g) > 0.5).float(),
            "voxels": (torch.rand(batch, 1, 32, 32, 32, generator=g) > 0.8).float(),
            "pose": pose, "K": K.contiguous(), "category": torch.zeros(batch, dtype=torch.long)}
    return {k: v.to(device) for k, v in data.items()}


def bench_forward(preset: str, device: torch.device, dtype, limit: float, repeat: int, compile: bool) -> dict:
    """Forward ms/image of the full network at batch 24: eager with NCHW weights (the layout before this
    optimisation, for the ratio), eager channels-last and (``compile``) ``torch.compile``'d channels-last.

    All run under inference mode and autocast. The compiled one uses Inductor with
    weight freezing (constant-folded, pre-packed oneDNN weights, conv + activation fusion); its compile time
    is reported, not timed. ``fraction_of_matmul`` is the best of the modes.
    """
    model = build_model(preset, device)
    batch = fake_batch(device)

    def timed(net) -> float:
        def forward():
            with torch.inference_mode(), _autocast(device, dtype):
                full_forward(net, batch)
        return _timeit(forward, device, repeat)

    with FlopCounterMode(display=False) as counter, torch.inference_mode():
        full_forward(model, batch)
    gflops = counter.get_total_flops() / BATCH / 1e9
    modes = {"eager_nchw": timed(build_model(preset, device, channels_last=False)), "eager": timed(model)}
    result: dict = {"gflops_per_image": round(gflops, 3)}
    if compile:
        import torch._inductor.config as inductor_config

        compiled = torch.compile(model)
        try:
            with inductor_config.patch(freezing=True):
                start = time.perf_counter()
                with torch.inference_mode(), _autocast(device, dtype):
                    full_forward(compiled, batch)
                result["compile_s"] = round(time.perf_counter() - start, 1)
                modes["compiled"] = timed(compiled)
        except Exception as exc:  # no C++ compiler, unsupported op, ...: report it and keep the eager figure
            result["compile_error"] = f"{type(exc).__name__}: {str(exc).splitlines()[0][:200]}"
    for mode, seconds in modes.items():
        achieved = gflops * BATCH / seconds
        result[mode] = {"ms_per_image": round(seconds / BATCH * 1e3, 3), "achieved_gflops_per_s": round(achieved, 1),
                        "fraction_of_matmul": round(achieved / limit, 3)}
    best = min(modes, key=modes.get)
    result.update(best=best, ms_per_image=result[best]["ms_per_image"],
                  fraction_of_matmul=result[best]["fraction_of_matmul"])
    return result


def bench_hull_share(device: torch.device, dtype, repeat: int) -> dict:
    """PSVH forward+backward time ÷ a whole finetune forward+backward step (cpu preset, batch 24)."""
    from psvh.stages.losses import occupancy_bce

    model = build_model("cpu", device).train()
    batch = fake_batch(device)

    def step():
        model.zero_grad(set_to_none=True)
        with _autocast(device, dtype):
            out = full_forward(model, batch)
            loss = occupancy_bce(out["refined_logits"], batch["voxels"]) + occupancy_bce(
                out["silhouette_logits"], batch["silhouette"])
        loss.backward()

    silhouette = torch.rand(BATCH, 1, 128, 128, device=device, requires_grad=True)
    pose = batch["pose"].clone().requires_grad_(True)

    def hull_only():
        model.hull(silhouette, pose, batch["K"]).sum().backward()

    step_s = _timeit(step, device, repeat)
    hull_s = _timeit(hull_only, device, repeat * 2)
    return {"step_ms": round(step_s * 1e3, 2), "hull_fwd_bwd_ms": round(hull_s * 1e3, 2),
            "hull_share_pct": round(100 * hull_s / step_s, 2)}


def bench_training_and_data(device: torch.device, steps: int, limit: float | None = None,
                            overrides: tuple[str, ...] = ()) -> dict:
    """Images/s of each stage's real training loop, its FLOPs per step and their fraction of the matmul
    ``limit`` (GFLOP/s), the training FLOPs of ``make run``, the loader alone, and data generation.
    ``overrides``: config overrides (e.g. another schedule or V-Net) applied to what is measured."""
    import lightning as L

    from psvh.data.generate import generate_dataset
    from psvh.pipeline import build_module

    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "data"
        start = time.perf_counter()
        generate_dataset(root, models_per_category=4, seed=0, workers=2, progress=False)
        out["generation_views_per_s"] = round(16 * 24 / (time.perf_counter() - start), 1)
        overrides = ["+stage=finetune", f"data.root={root}", "data.generate=null", "logger=none", "callbacks=none",
                     "trainer=gpu" if device.type == "cuda" else "trainer=cpu", *overrides]
        cfg = compose_config(*overrides, output_root=f"{tmp}/out")
        dm = instantiate(cfg.data)
        dm.setup()
        loader = dm.train_dataloader()
        batch_size = cfg.data.batch_size
        start, n = time.perf_counter(), 0
        while n < 3 * steps:
            for _ in loader:
                n += 1
                if n >= 3 * steps:
                    break
        out["loader_images_per_s"] = round(n * batch_size / (time.perf_counter() - start), 1)

        class Timer(L.Callback):
            """Wall time of every training step; the FLOPs (forward, backward, optimiser) of step ``count_at``,
            counted by FlopCounterMode on the real step (that step is not timed: counting slows it)."""

            def __init__(self, count_at: int = 1):
                self.times, self.count_at, self.flops, self._counter = [], count_at, 0, None

            def on_train_batch_start(self, trainer, module, batch, batch_idx):
                if batch_idx == self.count_at:
                    self._counter = FlopCounterMode(display=False)
                    self._counter.__enter__()
                self.t = time.perf_counter()

            def on_train_batch_end(self, trainer, module, outputs, batch, batch_idx):
                elapsed = time.perf_counter() - self.t
                if self._counter is not None:
                    self._counter.__exit__(None, None, None)
                    self.flops, self._counter = self._counter.get_total_flops(), None
                else:
                    self.times.append(elapsed)

        make_run_flops = 0.0
        for stage in ("coarse", "refine", "finetune"):
            module = build_module(cfg, stage, dm.category_names)
            timer = Timer()
            trainer = instantiate(cfg.trainer, max_steps=steps + 2, logger=False, callbacks=[timer],
                                  enable_checkpointing=False, enable_progress_bar=False, limit_val_batches=0)
            trainer.fit(module, datamodule=dm)
            step = sorted(timer.times[2:])[len(timer.times[2:]) // 2]
            out[f"train_{stage}_images_per_s"] = round(batch_size / step, 1)
            out[f"train_{stage}_gflops_per_step"] = round(timer.flops / 1e9, 2)
            out[f"train_{stage}_achieved_gflops_per_s"] = round(timer.flops / 1e9 / step, 1)
            if limit:
                out[f"train_{stage}_fraction_of_matmul"] = round(timer.flops / 1e9 / step / limit, 3)
            make_run_flops += timer.flops * int(cfg.training[stage].max_steps)
        # what `make run` trains (same preset, schedule and batch): Σ stages max_steps × FLOPs of one step
        out["make_run_training_tflops"] = round(make_run_flops / 1e12, 1)
        out["make_run_steps"] = {s: int(cfg.training[s].max_steps) for s in ("coarse", "refine", "finetune")}
        fastest = max(out[f"train_{s}_images_per_s"] for s in ("coarse", "refine", "finetune"))
        out["loader_over_training"] = round(out["loader_images_per_s"] / fastest, 2)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m psvh.bench", description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    parser.add_argument("--quick", action="store_true", help="fewer repeats (for a smoke check)")
    parser.add_argument("--no-compile", action="store_true", help="eager forward only (skips torch.compile)")
    parser.add_argument("--out", type=Path, default=Path("outputs/bench/latest.json"))
    parser.add_argument("--training-only", action="store_true",
                        help="only the training stages and data (skips the forward presets and the PSVH layer)")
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
    report: dict = {"device": str(device), "machine": platform.processor() or platform.machine(),
                    "threads": torch.get_num_threads(), "autocast": "bfloat16" if use_bf16 else "float32",
                    "torch": torch.__version__, "batch": BATCH,
                    "cudnn_benchmark": cudnn_benchmark, "cudnn_benchmark_source": cudnn_source}
    if device.type == "cuda":
        report["gpu"] = torch.cuda.get_device_name()
    limit = matmul_gflops(device, torch.bfloat16 if use_bf16 else torch.float32)
    report["matmul_gflops_per_s"] = round(limit, 1)
    if not args.training_only:
        report["forward"] = {p: bench_forward(p, device, dtype, limit, repeat if p == "cpu" else max(2, repeat // 2),
                                              compile=not args.no_compile)
                             for p in ("cpu", "paper")}
        report["psvh_layer"] = bench_hull_share(device, dtype, repeat)
    report["training"] = bench_training_and_data(device, steps=5 if args.quick else 15, limit=limit,
                                                 overrides=tuple(args.overrides))
    report["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    atomic_write_text(args.out, json.dumps(report, indent=2))
    print(format_report(report))
    print(f"→ {args.out}")
    return 0


def cpu_kind(cpuinfo: str | None = None) -> str:
    """One line for the README's two timings: does this CPU train in bf16 (AMX / avx512_bf16) or float32?"""
    from psvh.precision import cpu_precision

    if cpu_precision(cpuinfo) == "bf16-mixed":
        return "this CPU has AMX/avx512_bf16: bf16 autocast (the README's 'with AMX' make run time applies)"
    return "this CPU has no AMX/avx512_bf16: float32 (the README's 'AVX2-only, float32' make run time applies)"


def format_report(r: dict) -> str:
    lines = [f"device {r['device']} ({r.get('gpu', r['machine'])}), {r['threads']} threads, {r['autocast']}",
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
    t = r["training"]
    lines += ["", f"{'training':<10}{'images/s':>10}{'GFLOPs/step':>13}{'GFLOP/s':>10}{'÷ matmul':>10}"]
    for s in ("coarse", "refine", "finetune"):
        lines.append(f"{s:<10}{t[f'train_{s}_images_per_s']:>10.1f}{t[f'train_{s}_gflops_per_step']:>13.1f}"
                     f"{t[f'train_{s}_achieved_gflops_per_s']:>10.0f}{t.get(f'train_{s}_fraction_of_matmul', 0):>10.2f}")
    steps = t["make_run_steps"]
    lines += [f"make run trains {t['make_run_training_tflops']} TFLOPs (forward + backward + optimiser; "
              f"{steps['coarse']}/{steps['refine']}/{steps['finetune']} steps)",
              f"data: generation {t['generation_views_per_s']} views/s; loader {t['loader_images_per_s']} images/s "
              f"= {t['loader_over_training']}× the fastest stage's consumption",
              f"peak RSS {r['peak_rss_mb']:.0f} MB"]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
