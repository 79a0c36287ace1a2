"""Device bugs caught on a CPU: ``torch.device("meta")`` stands in for a GPU.

* A module moved to another device must keep every parameter, buffer and metric state there through the
  epoch hooks (a metric rebuilt in a hook lands on the CPU and fails the next update on a GPU).
* Inside a ``torch.device("meta")`` default-device context, a tensor created without ``device=`` is a meta
  tensor; the first op that mixes it with the CPU module's tensors raises. Training and test steps must
  create every tensor on the device of their inputs.
"""

from __future__ import annotations

import warnings

import pytest
import torch
from hydra.utils import instantiate
from torchmetrics import Metric

from psvh.pipeline import build_module

STAGES = ("coarse", "refine", "finetune")


@pytest.fixture(scope="module")
def batch(compose_psvh, tiny_overrides) -> dict:
    cfg = compose_psvh(*tiny_overrides)  # backgrounds on: their blending runs in the data module, not here
    dm = instantiate(cfg.data)
    dm.prepare_data()
    dm.setup()
    return next(iter(dm.train_dataloader()))


@pytest.fixture(scope="module")
def make_module(compose_psvh, tiny_overrides):
    def _make(stage: str, *overrides: str):
        return build_module(compose_psvh(*tiny_overrides, *overrides), stage, ["car", "chair"])

    return _make


def _off_device(module: torch.nn.Module, device: torch.device) -> list[str]:
    """Names of parameters, buffers and metric states (tensor and list states) not on ``device``."""
    wrong = [f"parameter {n}" for n, p in module.named_parameters() if p.device != device]
    wrong += [f"buffer {n}" for n, b in module.named_buffers() if b.device != device]
    for name, metric in module.named_modules():
        if not isinstance(metric, Metric):
            continue
        if metric.device != device:
            wrong.append(f"metric {name}.device = {metric.device}")
        for state, value in metric.metric_state.items():
            tensors = value if isinstance(value, list) else [value]
            wrong += [f"metric state {name}.{state}" for t in tensors if t.device != device]
    return wrong


@pytest.mark.parametrize("stage", [*STAGES, "eval"])
def test_module_state_follows_the_device_through_the_epoch_hooks(make_module, stage):
    module = make_module(stage)
    meta = torch.device("meta")
    module.to(meta)
    assert _off_device(module, meta) == []
    module.on_test_epoch_start()  # resets the metrics for a test epoch
    module.evaluator.reset()  # what on_validation_epoch_end does after logging
    assert _off_device(module, meta) == [], "a hook put state back on the CPU"


def _in_meta_context(fn):
    """Run ``fn`` with meta as the default device: any tensor created without ``device=`` is meta."""
    with warnings.catch_warnings(), torch.device("meta"):
        warnings.simplefilter("ignore")  # self.log without a Trainer
        return fn()


@pytest.mark.parametrize("stage", STAGES)
def test_training_step_and_backward_create_no_tensor_off_the_input_device(make_module, batch, stage):
    module = make_module(stage).train()

    def step():
        module.on_train_epoch_start()
        loss = module.training_step(batch, 0)
        loss.backward()
        return loss

    loss = _in_meta_context(step)
    assert loss.device.type == "cpu" and torch.isfinite(loss)
    grads = [p.grad for p in module.parameters() if p.grad is not None]
    assert grads and all(g.device.type == "cpu" for g in grads)


@pytest.mark.parametrize("stage", ["coarse", "finetune"])
def test_test_step_creates_no_tensor_off_the_input_device(make_module, batch, stage):
    # F-score@1 % is a host computation by design (marching cubes and point matching in numpy on a copy of the
    # grids, psvh.evaluation.fscore), so it is off here: the rest of the test step must stay on the device
    module = make_module(stage, "fscore=false").eval()
    module.refine_at_test = stage != "coarse"
    module.on_test_epoch_start()
    with torch.no_grad():
        _in_meta_context(lambda: module.test_step(batch, 0))
    assert _off_device(module, torch.device("cpu")) == []
    assert int(module.evaluator.iou_coarse.count.sum()) == len(batch["view"])
    rows = module._per_sample_rows[0]
    assert all(v.device.type == "cpu" and len(v) == len(batch["view"]) for v in rows.values())
