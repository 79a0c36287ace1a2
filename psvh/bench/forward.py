"""The forward-pass measurements of ``python -m psvh.bench`` (see :mod:`psvh.bench`): the matmul limit, the full
network's forward per preset and weight layout, and the PSVH layer's share of a finetune step.

Every timing is a best-of-N on a fixed, generated batch (:func:`fake_batch`, ``BATCH`` images).
"""

from __future__ import annotations

import time
from contextlib import nullcontext

import torch
from torch.utils.flop_counter import FlopCounterMode

from psvh.compose import compose_config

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
