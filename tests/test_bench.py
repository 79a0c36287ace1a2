"""psvh.bench: the forward measurement runs both weight layouts and reports consistent figures; the table
prints every measured row. Timings themselves are not asserted (they are benchmarks, not tests)."""

from __future__ import annotations

import torch

from psvh.bench import (bench_forward, build_model, fake_batch, format_report, full_forward,
                        training_cudnn_benchmark)


def test_channels_last_model_gives_the_same_outputs():
    torch.manual_seed(0)
    a = build_model("cpu", torch.device("cpu"), channels_last=False)
    b = build_model("cpu", torch.device("cpu"), channels_last=True)
    b.load_state_dict(a.state_dict())
    conv = next(m for m in b.vnet.modules() if isinstance(m, torch.nn.Conv2d))
    assert conv.weight.is_contiguous(memory_format=torch.channels_last)
    batch = fake_batch(torch.device("cpu"), batch=2)
    with torch.inference_mode():
        out_a, out_b = full_forward(a, batch), full_forward(b, batch)
    for key in ("coarse_logits", "silhouette_logits", "pose", "refined_logits"):
        torch.testing.assert_close(out_a[key], out_b[key], rtol=1e-4, atol=1e-4)


def test_forward_report_is_consistent():
    r = bench_forward("cpu", torch.device("cpu"), None, limit=1000.0, repeat=1, compile=False)
    assert set(r) >= {"eager_nchw", "eager", "gflops_per_image", "best", "ms_per_image", "fraction_of_matmul"}
    # the full forward counts what the four nets count one by one (python -m psvh.nets.summary), the hull adding little
    from psvh.nets.summary import load_preset, measure_preset
    nets = sum(gflops for _, gflops in measure_preset(load_preset("cpu")).values())
    assert nets <= r["gflops_per_image"] < 1.05 * nets
    for mode in ("eager_nchw", "eager"):
        m = r[mode]
        expected = r["gflops_per_image"] * 1000.0 / m["ms_per_image"] / 1000.0
        assert abs(m["fraction_of_matmul"] - expected) < 0.002 + 0.01 * expected
    assert r["ms_per_image"] == min(r["eager_nchw"]["ms_per_image"], r["eager"]["ms_per_image"])


def test_format_report_prints_every_row():
    forward = {"gflops_per_image": 0.654, "best": "compiled", "ms_per_image": 3.0, "fraction_of_matmul": 0.12,
               "compile_s": 14.0,
               **{m: {"ms_per_image": ms, "achieved_gflops_per_s": 100.0, "fraction_of_matmul": 0.1}
                  for m, ms in (("eager_nchw", 6.0), ("eager", 3.5), ("compiled", 3.0))}}
    report = {"device": "cpu", "machine": "x86_64", "threads": 2, "autocast": "bfloat16",
              "cudnn_benchmark": False, "cudnn_benchmark_source": "trainer=cpu benchmark: False",
              "matmul_gflops_per_s": 1700.0, "forward": {"cpu": forward, "paper": forward},
              "psvh_layer": {"step_ms": 400.0, "hull_fwd_bwd_ms": 14.0, "hull_share_pct": 3.5},
              "training": {"train_coarse_images_per_s": 110, "train_refine_images_per_s": 150,
                           "train_finetune_images_per_s": 65, "generation_views_per_s": 200,
                           "loader_images_per_s": 1600, "loader_over_training": 10.7,
                           **{f"train_{s}_{k}": v for s in ("coarse", "refine", "finetune")
                              for k, v in (("gflops_per_step", 120.0), ("achieved_gflops_per_s", 900.0),
                                           ("fraction_of_matmul", 0.53), ("page_faults_per_step", 4321),
                                           ("system_ms_per_step", 12.5))},
                           "make_run_training_tflops": 155.2, "make_run_steps": {"coarse": 1000, "refine": 300,
                                                                                 "finetune": 150}},
              "peak_rss_mb": 1700.0}
    text = format_report(report)
    assert text.count("eager_nchw") >= 3 and text.count("compiled") >= 3  # legend + both presets
    assert "3.5 %" in text and "compile 14 s" in text and "10.7×" in text
    assert "cudnn.benchmark False: as in training (trainer=cpu benchmark: False)" in text
    assert text.count("     0.53") == 3 and "make run trains 155.2 TFLOPs" in text and "1000/300/150 steps" in text
    assert text.count("         4321         12.5") == 3  # faults and system time per step (psvh.allocator)
    assert "AMX" in text  # which of the README's two make-run times applies to this CPU
    assert text.splitlines()[0].startswith("device cpu (x86_64), 2 threads")  # a report from before the cpu key
    assert format_report({**report, "cpu": "AMD EPYC 7B13"}).splitlines()[0].startswith("device cpu (AMD EPYC 7B13)")


def test_cpu_kind_names_the_precision():
    from psvh.bench import cpu_kind

    assert "float32" in cpu_kind("flags : avx2 avx512f") and "bf16" in cpu_kind("flags : amx_bf16 avx512f")


def test_cudnn_benchmark_is_the_training_setting():
    """The bench takes cudnn.benchmark from the trainer config training composes (issue 12, item 10), not a
    value of its own: it follows an override, and Lightning's rule for null."""
    from psvh.compose import compose_config

    for device, trainer in ((torch.device("cuda"), "trainer=gpu"), (torch.device("cpu"), "trainer=cpu")):
        configured = compose_config(trainer).trainer.get("benchmark")
        value, source = training_cudnn_benchmark(device)
        assert source.startswith(trainer)
        if configured is not None:
            assert value is bool(configured)
    cuda = torch.device("cuda")
    assert training_cudnn_benchmark(cuda, "++trainer.benchmark=false")[0] is False
    assert training_cudnn_benchmark(cuda, "++trainer.benchmark=true")[0] is True
    value, source = training_cudnn_benchmark(cuda, "++trainer.benchmark=null", "++trainer.deterministic=true")
    assert value is False and "Lightning keeps" in source


def test_compare_interleaves_arms_within_each_round_and_stage():
    """Every round visits each stage, and within it every arm in turn, so a slow spell of the machine falls on
    all arms alike; the summary's medians, ratios and make-run times are the hand-computed ones."""
    from psvh.bench import format_compare, interleave, summarise

    calls = []
    step = {(0, "coarse"): 0.5, (1, "coarse"): 0.4, (0, "refine"): 1.0, (1, "refine"): 1.0,
            (0, "finetune"): 2.0, (1, "finetune"): 1.0}

    def measure(arm, stage):
        calls.append((arm, stage))
        slow = 2.0 if len(calls) == 1 else 1.0  # one slow sitting: the median over rounds drops it
        return [step[(arm, stage)] * slow, step[(arm, stage)]]

    times = interleave(2, 2, measure)
    one_round = [(0, "coarse"), (1, "coarse"), (0, "refine"), (1, "refine"), (0, "finetune"), (1, "finetune")]
    assert calls == one_round * 2
    rows = summarise(times, ["default", "B"], [{"coarse": 100, "refine": 10, "finetune": 10}] * 2)
    assert rows[0]["coarse_ms"] == 500.0 and rows[1]["coarse_ratio"] == 0.8 and rows[1]["finetune_ratio"] == 0.5
    # Σ median step × max_steps: 0.5·100 + 1·10 + 2·10 = 80 s; 0.4·100 + 10 + 10 = 60 s
    assert rows[0]["make_run_training_s"] == 80.0 and rows[1]["make_run_training_s"] == 60.0
    assert rows[1]["make_run_ratio"] == 0.75
    text = format_compare({"rounds": 2, "steps": 4, "arms": rows})
    assert "60 s (0.75)" in text and "400 ms (0.80)" in text


def test_compare_gives_an_arm_that_changes_the_data_its_own_data_module(tiny_r2n2, tiny_overrides):
    """A batch-size or augmentation arm is timed on its own loader; arms with the same data share one."""
    from psvh.bench.compare import arm_datamodules
    from psvh.compose import compose_config

    base = [o for o in tiny_overrides if not o.startswith("data.batch_size")]
    arms = [compose_config("+stage=finetune", *base, *extra) for extra in
            ([], ["model.rnet.channels=[24,64,128]"], ["training.batch_size=4"])]
    modules = arm_datamodules(arms)
    assert modules[0] is modules[1] and modules[2] is not modules[0]
    assert (modules[0].batch_size, modules[2].batch_size) == (32, 4)
