"""The stage LightningModules on one tiny batch of the generated dataset, without a Trainer: what each stage
trains, what R-Net sees, which hull it gets, loss checks and the per-net optimiser."""

from __future__ import annotations

import math
import warnings
from types import SimpleNamespace

import pytest
import torch
from hydra.utils import instantiate

from psvh.hull import visual_hull
from psvh.pipeline import build_module
from psvh.model import rnet_input_maps
from psvh.stages import CoarseStage, FinetuneStage, RefineStage

NETS = ("vnet", "snet", "pnet", "rnet")
TRAINS = {"coarse": {"vnet", "snet", "pnet"}, "refine": {"rnet"}, "finetune": set(NETS)}
CLASSES = {"coarse": CoarseStage, "refine": RefineStage, "finetune": FinetuneStage}


@pytest.fixture(scope="module")
def batch(compose_psvh, tiny_overrides) -> dict:
    """One training item (image, silhouette, voxels, pose, K, ...) of the tiny dataset, backgrounds off."""
    cfg = compose_psvh(*tiny_overrides, "data.background_prob=0")
    dm = instantiate(cfg.data)
    dm.prepare_data()
    dm.setup()
    return {k: v[:1] for k, v in next(iter(dm.train_dataloader())).items()}


@pytest.fixture(scope="module")
def make_module(compose_psvh, tiny_overrides):
    """``make_module(stage, *overrides)``: the stage's LightningModule built as the pipeline builds it."""

    def _make(stage: str, *overrides: str):
        cfg = compose_psvh(*tiny_overrides, *overrides)
        return build_module(cfg, stage, ["car", "chair"])

    return _make


def _snapshot(module) -> dict[str, dict[str, torch.Tensor]]:
    return {n: {k: v.detach().clone() for k, v in getattr(module.model, n).state_dict().items()} for n in NETS}


def _changed(before: dict, module) -> set[str]:
    after = _snapshot(module)
    return {n for n in NETS if any(not torch.equal(before[n][k], after[n][k]) for k in before[n])}


def _optimizer_step(module, batch) -> torch.Tensor:
    """One training step as Lightning runs it: train mode, epoch hook, zero_grad, loss, backward, step."""
    optim = module.configure_optimizers()["optimizer"]
    module.train()
    module.on_train_epoch_start()
    optim.zero_grad()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # self.log without a Trainer
        loss = module.training_step(batch, 0)
    loss.backward()
    optim.step()
    return loss


@pytest.mark.parametrize("stage", ["coarse", "refine", "finetune"])
def test_training_step_trains_only_its_nets(make_module, batch, stage):
    module = make_module(stage)
    assert isinstance(module, CLASSES[stage]) and module.stage_name == stage
    before = _snapshot(module)
    loss = _optimizer_step(module, batch)
    assert loss.dim() == 0 and torch.isfinite(loss) and loss.requires_grad
    assert _changed(before, module) == TRAINS[stage]


def test_refine_keeps_frozen_nets_in_eval_mode(make_module):
    module = make_module("refine")
    module.train()
    module.on_train_epoch_start()
    assert not any(getattr(module.model, n).training for n in ("vnet", "snet", "pnet"))
    assert module.model.rnet.training
    assert not any(p.requires_grad for n in ("vnet", "snet", "pnet") for p in getattr(module.model, n).parameters())


def test_rnet_input_maps_contents():
    torch.manual_seed(0)
    V, H = torch.rand(2, 1, 4, 4, 4), torch.rand(2, 1, 4, 4, 4)
    assert torch.equal(rnet_input_maps(V, H, 1), V)
    assert torch.equal(rnet_input_maps(V, None, 1), V)
    two = rnet_input_maps(V, H, 2)
    assert two.shape == (2, 2, 4, 4, 4) and torch.equal(two[:, :1], V) and torch.equal(two[:, 1:], H)
    four = rnet_input_maps(V, H, 4)
    assert four.shape == (2, 4, 4, 4, 4)
    for c, ref in enumerate((V, H, V * (1 - H), H * (1 - V))):
        torch.testing.assert_close(four[:, c:c + 1], ref, rtol=0, atol=0)
    with pytest.raises(ValueError, match="needs a hull"):
        rnet_input_maps(V, None, 4)
    with pytest.raises(ValueError, match="1, 2 or 4 input maps, got 3"):
        rnet_input_maps(V, H, 3)


@pytest.mark.parametrize(("ablation", "channels"), [("full", 4), ("no_prob_maps", 2), ("no_hull", 1)])
def test_ablation_changes_what_rnet_sees(make_module, batch, ablation, channels):
    module = make_module("refine", f"ablation={ablation}").eval()
    seen = []
    module.model.rnet.register_forward_pre_hook(lambda _, args: seen.append(args[0].detach().clone()))
    with torch.no_grad():
        coarse_logits = module.model.vnet(batch["image"])
        out = module.model.refine({"coarse_logits": coarse_logits}, module.train_hull, batch["K"],
                                  batch["silhouette"], batch["pose"])
    (maps,) = seen
    assert maps.shape == (1, channels, 32, 32, 32)
    V = torch.sigmoid(coarse_logits.float())
    torch.testing.assert_close(maps[:, 0:1], V)
    if channels == 1:
        assert "hull" not in out
        return
    H = visual_hull(batch["silhouette"], batch["pose"], batch["K"])  # refine: the GT hull
    torch.testing.assert_close(out["hull"], H)
    torch.testing.assert_close(maps[:, 1:2], H)
    if channels == 4:
        torch.testing.assert_close(maps[:, 2:3], V * (1 - H))
        torch.testing.assert_close(maps[:, 3:4], H * (1 - V))


def test_make_hull_sources(make_module, batch):
    module = make_module("finetune")
    K = batch["K"]
    fake_sil = torch.rand_like(batch["silhouette"])
    fake_pose = batch["pose"] + torch.tensor([0.05, -0.03, 0.02, 3.0, -2.0, 0.1])
    gt = visual_hull(batch["silhouette"], batch["pose"], K)
    pred = visual_hull(fake_sil, fake_pose, K)
    assert not torch.allclose(gt, pred)
    # gt ignores the predictions it is given; predicted uses exactly them
    model = module.model
    predicted = {"coarse_logits": torch.zeros(1, 1, 32, 32, 32), "silhouette_logits": torch.logit(fake_sil),
                 "pose": fake_pose}
    # gt ignores the predictions it is given; predicted uses exactly them
    torch.testing.assert_close(model.refine(predicted, "gt", K, batch["silhouette"], batch["pose"])["hull"], gt)
    torch.testing.assert_close(model.refine(predicted, "predicted", K, batch["silhouette"], batch["pose"])["hull"],
                               pred, atol=1e-5, rtol=1e-5)
    assert model.make_hull("none", K, fake_sil, fake_pose) is None
    assert make_module("finetune", "ablation=no_hull").model.make_hull("gt", K, batch["silhouette"],
                                                                        batch["pose"]) is None


def test_predicted_hull_comes_from_snet_and_pnet(make_module, batch):
    module = make_module("finetune").eval()
    with torch.no_grad():
        out = module.predict_all(batch, "predicted")
    expected = visual_hull(torch.sigmoid(out["silhouette_logits"].float()), out["pose"].float(), batch["K"])
    torch.testing.assert_close(out["hull"], expected)
    assert not torch.allclose(out["hull"], visual_hull(batch["silhouette"], batch["pose"], batch["K"]))


def test_finetune_gradient_reaches_pnet_through_the_hull(make_module, batch):
    module = make_module("finetune", "training.finetune.module.pose_weight=0",
                         "training.finetune.module.aux_weight=0")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        module.training_step(batch, 0).backward()
    grads = [p.grad for p in module.model.pnet.parameters() if p.grad is not None]
    assert grads and any(g.abs().sum() > 0 for g in grads)  # only the PSVH layer links V+ to the pose


@pytest.mark.parametrize(("stage", "key", "term"),
                         [("coarse", "voxels", "voxel"), ("coarse", "pose", "pose"),
                          ("refine", "voxels", "refined"), ("finetune", "pose", "pose")])
def test_nonfinite_loss_names_stage_step_and_term(make_module, batch, monkeypatch, stage, key, term):
    module = make_module(stage)
    monkeypatch.setattr(type(module), "global_step", property(lambda self: 7))
    bad = dict(batch, **{key: torch.full_like(batch[key], float("nan"))})
    if stage == "finetune":
        bad["silhouette"] = batch["silhouette"]  # predicted hull: only the pose term is NaN
    with pytest.raises(FloatingPointError, match=rf"stage '{stage}': loss term '{term}' is nan at step 7"):
        module.training_step(bad, 0)


@pytest.mark.parametrize("nan_here, nan_elsewhere, message", [
    (False, True, "a loss was not finite on another rank at step 7"),
    (True, False, "loss term 'voxel' is nan at step 7 on rank 1"),
    (False, False, None),
])
def test_nonfinite_loss_stops_every_rank(make_module, batch, monkeypatch, nan_here, nan_elsewhere, message):
    """Under DDP the non-finite count is summed over the ranks (one reduce per step), so a NaN on one rank
    stops all of them instead of leaving the others in the next collective until the NCCL timeout."""
    from types import SimpleNamespace

    module = make_module("coarse")
    reduced = []

    def reduce(tensor, reduce_op):
        reduced.append(reduce_op)
        return tensor + int(nan_elsewhere)  # the other rank's count

    module._trainer = SimpleNamespace(world_size=2, global_rank=1, strategy=SimpleNamespace(reduce=reduce))
    monkeypatch.setattr(type(module), "global_step", property(lambda self: 7))
    step_batch = dict(batch, voxels=torch.full_like(batch["voxels"], float("nan"))) if nan_here else batch
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # self.log with a stand-in trainer
        monkeypatch.setattr(type(module), "log_losses", lambda self, losses: None)
        if message is None:
            assert torch.isfinite(module.training_step(step_batch, 0))
        else:
            with pytest.raises(FloatingPointError, match=message):
                module.training_step(step_batch, 0)
    assert reduced == ["sum"]


def test_per_net_learning_rates_and_milestones(make_module):
    module = make_module("coarse", "training.coarse.module.lr={vnet: 1e-3, snet: 2e-3, pnet: 3e-4}",
                         "training.coarse.module.milestones={vnet: [2], snet: [2, 4], pnet: [3]}")
    optim = module.configure_optimizers()
    opt, sched = optim["optimizer"], optim["lr_scheduler"]["scheduler"]
    assert optim["lr_scheduler"]["interval"] == "step"
    groups = {g["name"]: g for g in opt.param_groups}
    assert set(groups) == {"vnet", "snet", "pnet"}  # R-Net is frozen in coarse: no group
    for name, group in groups.items():
        assert {id(p) for p in group["params"]} == {id(p) for p in getattr(module.model, name).parameters()}

    def lrs():
        return {n: g["lr"] for n, g in groups.items()}

    expected = {0: (1e-3, 2e-3, 3e-4), 1: (1e-3, 2e-3, 3e-4), 2: (1e-4, 2e-4, 3e-4), 3: (1e-4, 2e-4, 3e-5),
                4: (1e-4, 2e-5, 3e-5)}
    for step in range(5):
        assert lrs() == pytest.approx(dict(zip(("vnet", "snet", "pnet"), expected[step]))), step
        opt.step()
        sched.step()


def test_cosine_schedule_decays_every_net_to_gamma_at_max_steps(make_module):
    """schedule=cosine: lr·(γ + (1 − γ)·½(1 + cos(π·step/max_steps))), milestones not read; by hand for 4 steps,
    γ = 0.1: factors 1, 0.1 + 0.45·(1 + √½), 0.55, 0.1 + 0.45·(1 − √½), 0.1, and 0.1 after the end."""
    module = make_module("coarse", "+training.coarse.module.schedule=cosine", "training.coarse.module.gamma=0.1",
                         "training.coarse.module.lr={vnet: 2e-3, snet: 1e-3, pnet: 1e-3}")
    module._trainer = SimpleNamespace(max_steps=4)  # the schedule's length is the stage's max_steps
    optim = module.configure_optimizers()
    opt, sched = optim["optimizer"], optim["lr_scheduler"]["scheduler"]
    root_half = math.sqrt(0.5)
    factors = [1.0, 0.1 + 0.45 * (1 + root_half), 0.55, 0.1 + 0.45 * (1 - root_half), 0.1, 0.1]
    for step, factor in enumerate(factors):
        lrs = {g["name"]: g["lr"] for g in opt.param_groups}
        assert lrs == pytest.approx({"vnet": 2e-3 * factor, "snet": 1e-3 * factor, "pnet": 1e-3 * factor}), step
        opt.step()
        sched.step()


def test_unknown_schedule_is_a_clear_error(make_module):
    with pytest.raises(ValueError, match=r"stage 'coarse': schedule must be one of \('step', 'cosine'\), got 'linear'"):
        make_module("coarse", "+training.coarse.module.schedule=linear")


def test_refine_and_finetune_optimise_their_nets(make_module):
    refine = make_module("refine").configure_optimizers()["optimizer"]
    assert [g["name"] for g in refine.param_groups] == ["rnet"]
    finetune = make_module("finetune", "training.finetune.module.lr.pnet=5e-6")
    groups = {g["name"]: g["lr"] for g in finetune.configure_optimizers()["optimizer"].param_groups}
    assert groups == pytest.approx({"vnet": 1e-4, "snet": 1e-4, "pnet": 5e-6, "rnet": 1e-4})


def test_missing_learning_rate_is_a_clear_error(make_module):
    module = make_module("finetune", "~training.finetune.module.lr.rnet")
    with pytest.raises(ValueError, match=r"no learning rate for \['rnet'\]"):
        module.configure_optimizers()


def test_vnet_images_trains_vnet_on_the_first_images_and_the_others_on_all(make_module, compose_psvh, tiny_overrides):
    """training.coarse.module.vnet_images=1 on a batch of 2: V-Net's gradient is that of its loss on image 0
    alone, S- and P-Net's those of the whole batch (the three losses are separate)."""
    cfg = compose_psvh(*tiny_overrides, "data.background_prob=0")
    dm = instantiate(cfg.data)
    dm.setup()
    batch = next(iter(dm.train_dataloader()))
    assert len(batch["image"]) == 2

    def grads(module, loss_of) -> dict[str, list[torch.Tensor]]:
        module.train()
        module.zero_grad()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # self.log without a Trainer
            loss_of(module).backward()
        return {n: [torch.zeros_like(p) if p.grad is None else p.grad.clone()  # None: unused (another category's head)
                    for p in getattr(module.model, n).parameters()] for n in ("vnet", "snet", "pnet")}

    sliced = grads(make_module("coarse", "training.coarse.module.vnet_images=1"), lambda m: m.training_step(batch, 0))
    whole = grads(make_module("coarse", "training.coarse.module.vnet_images=null"), lambda m: m.training_step(batch, 0))
    from psvh.stages.losses import occupancy_bce

    first = grads(make_module("coarse"), lambda m: occupancy_bce(m.model.vnet(batch["image"][:1]), batch["voxels"][:1]))
    close = lambda a, b: all(torch.allclose(x, y, rtol=1e-5, atol=1e-7) for x, y in zip(a, b))  # noqa: E731
    assert close(sliced["vnet"], first["vnet"]) and not close(sliced["vnet"], whole["vnet"])
    assert close(sliced["snet"], whole["snet"]) and close(sliced["pnet"], whole["pnet"])
    with pytest.raises(ValueError, match="vnet_images"):
        make_module("coarse", "training.coarse.module.vnet_images=0")
    # a count over all ranks: 3 images on 2 ranks is an error that names this key, not the batch size
    module = make_module("coarse", "training.coarse.module.vnet_images=3")
    module._trainer = SimpleNamespace(world_size=2)
    with pytest.raises(ValueError, match=r"training.coarse.module.vnet_images=3 .* not divisible by the 2 ranks"):
        module.training_step(batch, 0)
