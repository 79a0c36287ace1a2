"""``python -m psvh.bench [--device cpu|cuda] [--quick]`` (``make bench``): speed against the machine's limit.

Measured in one process, so every figure is comparable with the matmul reference beside it:

* forward ms/image at batch 24 of the full network (V, S, P, PSVH layer, R) for the ``cpu`` and ``paper``
  presets — eager with NCHW weights, eager channels-last, and ``torch.compile``'d (Inductor, frozen
  weights) — their GFLOPs/image (FlopCounterMode), and achieved GFLOP/s ÷ the GFLOP/s of a large matmul in the
  dtype the network runs in (bf16 under autocast where the CPU has AMX, else float32);
* the PSVH layer's share of a finetune forward+backward step;
* training images/s per stage (``cpu`` preset, real Lightning stages on generated data);
* data generation views/s and data-loader images/s against what training consumes;
* peak RSS;
* with ``--compare 'OVERRIDES A' 'OVERRIDES B' ...`` instead: each arm's training steps per stage, interleaved
  round after round in one process, as ratios to the first arm (:mod:`~psvh.bench.compare`).

``torch.backends.cudnn.benchmark`` is set as training sets it: from the ``benchmark`` field of the composed
trainer config (``trainer=gpu`` on CUDA, ``trainer=cpu`` otherwise), with Lightning's rule for ``null`` (keep
torch's current value; ``deterministic: true`` turns it off). The report and the table say which it was.

Writes ``outputs/bench/latest.json`` (atomically) and prints a table.

Modules: :mod:`~psvh.bench.forward` (matmul limit, forward per preset and layout, PSVH layer share),
:mod:`~psvh.bench.training` (training stages, loader, data generation, the training cudnn.benchmark),
:mod:`~psvh.bench.compare` (interleaved arms) and
:mod:`~psvh.bench.cli` (the command line, the report and its table); their functions are re-exported here.
"""

from psvh.bench.cli import cpu_kind, format_report, main
from psvh.bench.compare import bench_compare, format_compare, interleave, summarise
from psvh.bench.forward import (BATCH, bench_forward, bench_hull_share, build_model, fake_batch, full_forward,
                                matmul_gflops)
from psvh.bench.training import bench_training_and_data, training_cudnn_benchmark

__all__ = ["BATCH", "bench_compare", "bench_forward", "bench_hull_share", "bench_training_and_data", "build_model",
           "cpu_kind", "fake_batch", "format_compare", "format_report", "full_forward", "interleave", "main",
           "matmul_gflops", "summarise", "training_cudnn_benchmark"]
