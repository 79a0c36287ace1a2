"""Every Hydra config group composes, resolves and (where cheap) instantiates; bad choices fail loudly."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "conf"

EXPECTED_CHOICES = {
    "data": {"synthetic", "r2n2"}, "model": {"cpu", "paper"}, "hull": {"default"},
    "ablation": {"full", "no_hull", "gt_hull", "no_prob_maps", "no_finetune"}, "training": {"default", "paper"},
    "trainer": {"cpu", "gpu", "ddp"}, "logger": {"csv", "tensorboard", "none"},
    "callbacks": {"default", "none", "rerun"}, "experiment": {"smoke", "augment", "probe", "short", "sim_to_real", "vnet16"},
    "stage": {"coarse", "refine", "finetune", "eval"}, "paths": {"default"},
}
RNET_INPUTS = {"full": 4, "no_hull": 1, "gt_hull": 4, "no_prob_maps": 2, "no_finetune": 4}


def _choices(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


ALL_CHOICES = [(g, c) for g in sorted(EXPECTED_CHOICES) for c in _choices(g)]


def _override(group: str, choice: str) -> list[str]:
    out = [f"+stage={choice}" if group == "stage" else f"{group}={choice}"]
    if group == "data" and choice == "r2n2":
        out.append("data.root=/nonexistent/r2n2")
    return out


def test_groups_hold_the_documented_choices():
    assert {g: set(_choices(g)) for g in EXPECTED_CHOICES} == EXPECTED_CHOICES


@pytest.mark.parametrize(("group", "choice"), ALL_CHOICES, ids=[f"{g}={c}" for g, c in ALL_CHOICES])
def test_every_choice_composes_and_resolves(compose_psvh, group, choice):
    cfg = compose_psvh(*_override(group, choice))
    OmegaConf.resolve(cfg)  # every interpolation (incl. the psvh_precision resolver) resolves
    assert not OmegaConf.missing_keys(cfg), OmegaConf.missing_keys(cfg)
    if group == "stage":
        assert cfg.stage.name == choice
    if group == "ablation":
        assert cfg.ablation.name == choice
    if group == "model":
        assert cfg.model.preset == choice
    assert cfg.trainer.precision in ("32-true", "bf16-mixed")


def test_r2n2_needs_a_root(compose_psvh):
    """``data=r2n2`` without ``data.root`` stops with one sentence naming the setting."""
    from psvh.pipeline import ConfigError, run_pipeline

    cfg = compose_psvh("data=r2n2")
    assert cfg.data.generate.enabled is False and OmegaConf.is_missing(cfg.data, "root")
    with pytest.raises(ConfigError, match="missing: data.root; add them on the command line"):
        run_pipeline(cfg)


def test_smoke_experiment_on_a_real_tree_never_generates_into_it(compose_psvh, tmp_path):
    """experiment=smoke sizes the generated dataset; on data=r2n2 that must not switch generation on."""
    cfg = compose_psvh("data=r2n2", f"data.root={tmp_path}", "experiment=smoke")
    assert instantiate(cfg.data).generate is None
    assert instantiate(compose_psvh("experiment=smoke").data).generate["models_per_category"] == 5


def test_batch_size_is_the_step_batch_over_all_ranks(compose_psvh):
    """training.batch_size (paper: 24) is one optimiser step's batch; each of N ranks loads 1/N of it, so
    learning rates and milestones keep their meaning under DDP."""
    assert compose_psvh("training=paper").data.batch_size == 24
    assert compose_psvh().data.batch_size == 32 and compose_psvh("experiment=smoke").data.batch_size == 8
    dm = instantiate(compose_psvh("training=paper").data)
    assert [dm.rank_batch_size(n) for n in (1, 2, 4)] == [24, 12, 6]
    with pytest.raises(ValueError, match="not divisible by the 5 ranks"):
        dm.rank_batch_size(5)


def test_smoke_experiment_overrides_only_what_it_names(compose_psvh):
    base, smoke = compose_psvh(), compose_psvh("experiment=smoke")
    assert smoke.data.generate.models_per_category == 5 and smoke.training.coarse.max_steps == 12
    assert smoke.training.coarse.module == base.training.coarse.module  # schedule shape untouched
    assert smoke.model == base.model and smoke.hull == base.hull


@pytest.mark.parametrize("ablation", sorted(RNET_INPUTS))
def test_ablation_sets_rnet_in_channels(compose_psvh, ablation):
    cfg = compose_psvh(f"ablation={ablation}")
    assert cfg.model.rnet.in_channels == RNET_INPUTS[ablation]
    rnet = instantiate(cfg.model.rnet)
    assert rnet.in_channels == RNET_INPUTS[ablation]
    assert cfg.training.refine.module.train_hull == cfg.ablation.refine_hull
    assert cfg.training.finetune.module.train_hull == cfg.ablation.finetune_hull


def test_cpu_nets_and_hull_instantiate(compose_psvh):
    from psvh.hull import VisualHull
    from psvh.nets import PNet, RNet, SNet, VNet

    cfg = compose_psvh("model=cpu")
    nets = {n: instantiate(cfg.model[n]) for n in ("vnet", "snet", "pnet", "rnet")}
    for name, cls in zip(nets, (VNet, SNet, PNet, RNet)):
        assert isinstance(nets[name], cls)
    hull = instantiate(cfg.hull)
    assert isinstance(hull, VisualHull) and hull.resolution == 32
    image = torch.rand(1, 3, 128, 128)
    with torch.no_grad():
        assert nets["vnet"](image).shape == (1, 1, 32, 32, 32)
        assert nets["snet"](image).shape == (1, 1, 128, 128)
        assert nets["pnet"](image).shape == (1, 6)


NET_FILES = [(net, p.stem) for net in ("vnet", "snet", "pnet", "rnet")
             for p in sorted((CONF / "model" / net).glob("*.yaml"))]


@pytest.mark.parametrize("net,choice", NET_FILES, ids=[f"{n}={c}" for n, c in NET_FILES])
def test_every_net_file_composes_beside_the_cpu_preset_and_builds(compose_psvh, net, choice):
    """Each file of conf/model/<net>/ swaps that one net (model/<net>=<file>) and builds on the meta device."""
    from psvh.nets import PNet, RNet, SNet, VNet

    cfg = compose_psvh("model=cpu", f"model/{net}={choice}")
    with torch.device("meta"):
        built = instantiate(cfg.model[net])
    assert isinstance(built, {"vnet": VNet, "snet": SNet, "pnet": PNet, "rnet": RNet}[net])
    if net == "snet":
        with torch.device("meta"):
            assert built(torch.zeros(2, 3, 128, 128)).shape == (2, 1, 128, 128)


def test_paper_nets_instantiate_on_meta_device(compose_psvh):
    cfg = compose_psvh("model=paper")
    with torch.device("meta"):
        nets = {n: instantiate(cfg.model[n]) for n in ("vnet", "snet", "pnet", "rnet")}
    assert nets["rnet"].in_channels == 4
    assert sum(p.numel() for p in nets["vnet"].parameters()) > sum(
        p.numel() for p in instantiate(compose_psvh().model.vnet).parameters())


@pytest.mark.parametrize("training", ["default", "paper"])
def test_training_modules_instantiate_with_per_net_lrs(compose_psvh, training):
    from psvh.pipeline import build_module

    cfg = compose_psvh(f"training={training}")
    for stage in ("coarse", "refine", "finetune"):
        module = build_module(cfg, stage, ["car"])
        optim = module.configure_optimizers()
        groups = {g["name"]: g["lr"] for g in optim["optimizer"].param_groups}
        assert groups == pytest.approx(dict(cfg.training[stage].module.lr))
        assert optim["lr_scheduler"]["interval"] == "step"
    if training == "paper":
        assert cfg.training.coarse.module.lr.pnet == pytest.approx(1e-5)
        assert list(cfg.training.coarse.module.milestones.vnet) == [20000, 60000]


@pytest.mark.parametrize("callbacks", ["default", "rerun", "none"])
def test_callbacks_instantiate(compose_psvh, callbacks):
    from psvh.callbacks import RerunLogger

    cfg = compose_psvh(f"callbacks={callbacks}")
    built = {k: instantiate(v) for k, v in cfg.callbacks.items()}
    expected = {"default": {"progress_bar", "lr_monitor", "rerun"}, "rerun": {"rerun"}, "none": set()}[callbacks]
    assert set(built) == expected
    if "rerun" in built:
        assert isinstance(built["rerun"], RerunLogger) and built["rerun"].filename == "recording.rrd"


@pytest.mark.parametrize("logger", ["csv", "tensorboard", "none"])
def test_loggers_instantiate(compose_psvh, tmp_path, logger):
    from lightning.pytorch.loggers import CSVLogger

    cfg = compose_psvh(f"logger={logger}", output_dir=tmp_path)
    expected = {"csv": {"csv"}, "tensorboard": {"csv", "tensorboard"}, "none": set()}[logger]
    assert set(cfg.logger) == expected
    for name, node in cfg.logger.items():
        assert node.save_dir == str(tmp_path)
        if name == "tensorboard":
            try:
                import tensorboard  # noqa: F401
            except ImportError:
                continue  # optional extra psvh[tensorboard]; composition is still checked above
        built = instantiate(node, version="coarse")
        assert Path(built.save_dir) == tmp_path
        if name == "csv":
            assert isinstance(built, CSVLogger)


def test_trainers_compose(compose_psvh, tmp_path):
    cpu = compose_psvh("trainer=cpu")
    trainer = instantiate(cpu.trainer, logger=False, enable_checkpointing=False, default_root_dir=str(tmp_path))
    assert trainer.num_devices == 1
    gpu, ddp = compose_psvh("trainer=gpu").trainer, compose_psvh("trainer=ddp").trainer
    assert gpu.accelerator == "gpu" and gpu.benchmark and not cpu.trainer.benchmark
    assert (ddp.strategy, ddp.devices, ddp.accelerator) == ("ddp", 2, "auto")
    # a GPU node's DDP run takes the GPU settings, not the 2-core CPU's 8 validation batches
    assert ddp.limit_val_batches == gpu.limit_val_batches != cpu.trainer.limit_val_batches


@pytest.mark.parametrize("bf16_gpu", [True, False])
def test_gpu_and_ddp_precision_follow_the_gpu_not_the_host_cpu(compose_psvh, monkeypatch, bf16_gpu):
    import torch

    import psvh.precision

    monkeypatch.setattr(psvh.precision, "cpu_precision", lambda: "32-true")  # a host CPU without AMX
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: bf16_gpu)
    want = "bf16-mixed" if bf16_gpu else "16-mixed"
    assert compose_psvh("trainer=gpu").trainer.precision == want
    assert compose_psvh("trainer=ddp").trainer.precision == want  # accelerator auto, a GPU visible
    assert compose_psvh("trainer=ddp", "trainer.accelerator=cpu").trainer.precision == "32-true"  # gloo
    assert compose_psvh("trainer=cpu").trainer.precision == "32-true"


@pytest.mark.parametrize("flags, want", [("fpu avx2 avx512f", "32-true"), ("avx512f amx_bf16 amx_tile", "bf16-mixed"),
                                         ("avx512_bf16 avx512f", "bf16-mixed")])
def test_cpu_precision_from_cpu_flags(flags, want):
    from psvh.precision import cpu_precision

    assert cpu_precision(f"processor\t: 0\nflags\t\t: {flags}\n") == want


@pytest.mark.parametrize("data", ["synthetic", "r2n2"])
def test_datamodule_instantiates_without_setup(compose_psvh, data):
    from psvh.data.datamodule import R2N2DataModule

    cfg = compose_psvh(*_override("data", data))
    dm = instantiate(cfg.data)
    assert isinstance(dm, R2N2DataModule)
    assert dm.category_names == ["car", "airplane", "chair", "couch"]
    assert (dm.generate is None) == (data == "r2n2")
    if data == "synthetic":
        assert dm.generate == {"models_per_category": 100, "seed": 0, "workers": 2, "version": 1, "shapes": None}
        assert dm.root.name == "synthetic-n100-seed0"


# ------------------------------------------------------------------ the command line
def _run_cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PSVH_OUTPUT_ROOT": str(cwd), "HYDRA_FULL_ERROR": "0"}
    env.pop("PSVH_CACHE_DIR", None)
    return subprocess.run([sys.executable, "-m", "psvh.run", *args, f"paths.output_root={cwd}"], cwd=REPO,
                          env=env, capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize(("override", "group"), [("+stage=finetun", "stage"), ("ablation=nope", "ablation")])
def test_unknown_choice_lists_the_options(tmp_path, override, group):
    args = [override] if group == "stage" else [override, "+stage=eval"]
    proc = _run_cli(*args, cwd=tmp_path)
    assert proc.returncode != 0
    assert f"Available options in '{group}'" in proc.stderr
    for option in EXPECTED_CHOICES[group]:
        assert f"\t{option}\n" in proc.stderr, proc.stderr


@pytest.mark.slow
def test_missing_stage_exits_2_with_a_hint(tmp_path):
    proc = _run_cli(cwd=tmp_path)
    assert proc.returncode == 2
    out = proc.stdout + proc.stderr
    assert "no stage chosen" in out and "+stage=finetune" in out
    assert not (tmp_path / "stages").exists()  # nothing was trained


@pytest.mark.parametrize("launcher,target", [("local_parallel", "JoblibLauncher"), ("slurm", "SlurmLauncher"),
                                             ("slurm_local", "LocalLauncher")])
def test_sweep_launchers_compose(launcher, target):
    from hydra import compose, initialize_config_dir

    import psvh.run  # noqa: F401  (registers the config resolvers)

    conf = Path(__file__).resolve().parents[1] / "conf"
    with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
        cfg = compose("config", overrides=["+stage=finetune", f"hydra/launcher={launcher}"], return_hydra_config=True)
    assert cfg.hydra.launcher._target_.endswith(target)


def test_cpu_name_reads_the_model_name_line():
    from psvh.precision import cpu_name

    cpuinfo = "processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel name\t: AMD EPYC 7B13\nflags\t\t: avx2\n"
    assert cpu_name(cpuinfo) == "AMD EPYC 7B13"
    assert cpu_name("processor\t: 0\n")  # no model name line: the platform's name, never empty


def test_default_v_net_decodes_to_8_cells_and_vnet16_restores_the_16_cell_one(compose_psvh):
    """The cpu preset's V-Net stops at 8³ (issue #15): 64 logits per 8³ cell, a 512-d latent code, stage-1 lr 2e-3.
    experiment=vnet16 (the default before it) changes V-Net's decoder, latent size and stage-1 lr and nothing
    else; both build and give 32³ logits."""
    base, v16 = compose_psvh(), compose_psvh("experiment=vnet16")
    assert base.model.vnet.subvoxel == 4 and list(base.model.vnet.decoder_channels) == [128, 64]
    assert base.model.vnet.feature_dim == 512 and base.training.coarse.module.lr.vnet == 2.0e-3
    assert v16.model.vnet.subvoxel is True and list(v16.model.vnet.decoder_channels) == [128, 64, 64]
    assert v16.model.vnet.feature_dim == 256 and v16.training.coarse.module.lr.vnet == 1.0e-3
    assert v16.model.vnet.encoder == base.model.vnet.encoder
    for key in ("snet", "pnet", "rnet"):
        assert v16.model[key] == base.model[key]
    assert v16.training.coarse.module.lr.snet == base.training.coarse.module.lr.snet
    assert v16.training.refine == base.training.refine and v16.training.finetune == base.training.finetune
    assert v16.data == base.data and v16.hull == base.hull
    with torch.no_grad():
        for cfg in (base, v16):
            assert instantiate(cfg.model.vnet)(torch.rand(1, 3, 128, 128)).shape == (1, 1, 32, 32, 32)
