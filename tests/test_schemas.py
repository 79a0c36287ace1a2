"""The typed config (:mod:`psvh.config`): schemas fail at compose time, the chain is read from config, a new
ablation or stage is one YAML file, and the stage keys are those of the tuple-and-flag code it replaced."""

from __future__ import annotations

import io
import json
import logging
import shutil
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

import psvh  # noqa: F401  registers the schemas and the psvh_precision resolver
from psvh.config import (AblationConfig, ConfigError, EvalStageConfig, HullConfig, HullSampling, HullSource,
                         PoseGrad, StageConfig, StageTrainingConfig, is_trained, seed_offset, stage_chain,
                         trained_nets, upstream_of)

CONF = Path(__file__).resolve().parents[1] / "conf"
OLD_CHAIN = ("coarse", "refine", "finetune")  # the tuple psvh.pipeline held before the chain moved into config
ABLATIONS = sorted(p.stem for p in (CONF / "ablation").glob("*.yaml"))
PATHS = ("paths.output_root=/o", "paths.output_dir=/o/r", "paths.cache_dir=/psvh-cache")


def _compose(*overrides: str, conf: Path = CONF):
    with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
        return compose(config_name="config", overrides=[*PATHS, *overrides])


def _compose_error(*overrides: str, conf: Path = CONF) -> str:
    """Hydra's message for a composition that must fail, with the OmegaConf error it wraps."""
    with pytest.raises(ConfigCompositionException) as info:
        _compose(*overrides, conf=conf)
    return f"{info.value}\n{info.value.__cause__}"


@pytest.fixture
def conf_copy(tmp_path) -> Path:
    """A throw-away copy of conf/ to add files to (the package's own code is untouched)."""
    return Path(shutil.copytree(CONF, tmp_path / "conf"))


def _old_stage_chain(name: str, finetune: bool) -> list[str]:
    """psvh.pipeline.stage_chain as it was, with the tuple and the ``ablation.finetune`` flag: the reference."""
    chain = list(OLD_CHAIN) if name == "eval" else list(OLD_CHAIN[: OLD_CHAIN.index(name) + 1])
    if not finetune and "finetune" in chain:
        chain.remove("finetune")
    return chain


# ------------------------------------------------------------------ schemas: compose-time failures
@pytest.mark.parametrize(("overrides", "message"), [
    (["ablation.refine_hul=gt"], "Key 'refine_hul' not in 'AblationConfig'"),
    (["+stage=eval", "stage.ckpts=x.ckpt"], "Key 'ckpts' not in 'EvalStageConfig'"),
    (["+stage=refine", "stage.follow=coarse"], "Key 'follow' not in 'StageConfig'"),
    (["hull.samples=8"], "Key 'samples' not in 'HullConfig'"),
    (["training.coarse.max_step=3"], "Key 'max_step' not in 'StageTrainingConfig'"),
], ids=["ablation", "eval-stage", "stage", "hull", "training"])
def test_unknown_field_in_an_override_fails_at_compose(overrides, message):
    assert message in _compose_error(*overrides)


@pytest.mark.parametrize(("override", "message"), [
    ("ablation.rnet_inputs=four", "Value 'four' of type 'str' could not be converted to Integer"),
    ("ablation.test_hull=maybe", "Invalid value 'maybe', expected one of [gt, predicted, none]"),
    ("ablation.refine_hull=GT", "Invalid value 'GT', expected one of [gt, predicted, none]"),
    ("hull.sampling=nearst", "Invalid value 'nearst', expected one of [bilinear, nearest]"),
    ("hull.pose_grad=numeric", "Invalid value 'numeric', expected one of [autograd, paper]"),
    ("hull.resolution=high", "Value 'high' of type 'str' could not be converted to Integer"),
    ("training.refine.max_steps=many", "Value 'many' of type 'str' could not be converted to Integer"),
])
def test_mistyped_value_fails_at_compose(override, message):
    error = _compose_error(override)
    assert message in error and override.split("=")[0] in error


@pytest.mark.parametrize(("path", "typo", "message"), [
    ("ablation/throwaway.yaml", "refine_hul: gt", "Key 'refine_hul' not in 'AblationConfig'"),
    ("hull/default.yaml", "resolutoin: 32", "Key 'resolutoin' not in 'HullConfig'"),
    ("stage/refine.yaml", "follow: coarse", "Key 'follow' not in 'StageConfig'"),
    ("experiment/throwaway.yaml", "training: {coarse: {max_step: 3}}", "Key 'max_step' not in 'StageTrainingConfig'"),
], ids=["ablation", "hull", "stage", "training"])
def test_unknown_field_in_a_yaml_file_fails_at_compose(conf_copy, path, typo, message):
    """The schemas' main use: a misspelt key in a file would otherwise be added silently beside the real one."""
    target = conf_copy / path
    if target.is_file():
        text = target.read_text() + typo + "\n"
    elif path.startswith("ablation/"):
        text = (CONF / "ablation" / "full.yaml").read_text().replace("name: full", "name: throwaway") + typo + "\n"
    else:
        text = f"# @package _global_\n{typo}\n"
    target.write_text(text)
    overrides = {"ablation": ["ablation=throwaway"], "experiment": ["experiment=throwaway"],
                 "stage": ["+stage=refine"]}.get(path.split("/")[0], [])
    assert message in _compose_error(*overrides, conf=conf_copy)


def test_a_required_field_left_out_is_reported_as_missing(conf_copy):
    """A field without a default (``???``) that a new ablation forgets is what ``psvh.run`` reports as a
    "required setting missing" before anything trains."""
    text = (CONF / "ablation" / "full.yaml").read_text().replace("name: full", "name: throwaway")
    (conf_copy / "ablation" / "throwaway.yaml").write_text(text.replace("test_hull: predicted\n", ""))
    cfg = _compose("+stage=finetune", "ablation=throwaway", conf=conf_copy)
    assert OmegaConf.missing_keys(cfg) == {"ablation.test_hull"}


@pytest.mark.parametrize(("group", "schema"), [("ablation", AblationConfig), ("stage", StageConfig),
                                               ("hull", HullConfig)])
def test_every_option_of_a_typed_group_composes_with_its_schema(group, schema):
    for option in sorted(p.stem for p in (CONF / group).glob("*.yaml")):
        cfg = _compose(f"+stage={option}" if group == "stage" else f"{group}={option}",
                       *(["+stage=finetune"] if group != "stage" else []))
        want = EvalStageConfig if (group, option) == ("stage", "eval") else schema
        assert OmegaConf.get_type(cfg[group]) is want, f"{group}/{option}.yaml does not name its schema"
        assert not OmegaConf.missing_keys(cfg), OmegaConf.missing_keys(cfg)


@pytest.mark.parametrize("training", sorted(p.stem for p in (CONF / "training").glob("*.yaml")))
def test_training_stage_entries_are_typed_and_name_the_nets_their_stage_trains(training):
    cfg = _compose(f"training={training}")
    assert list(cfg.stages) == list(OLD_CHAIN)
    for stage in cfg.stages:
        assert OmegaConf.get_type(cfg.training[stage]) is StageTrainingConfig
        assert OmegaConf.get_type(cfg.stages[stage]) is StageConfig
        # a stage's `trains` is what its module has learning rates for
        assert set(cfg.stages[stage].trains) == set(cfg.training[stage].module.lr), stage


def test_schema_options_stay_out_of_the_groups_users_choose_from():
    """Schemas live in their own ``schema`` group: ``+stage=schema`` is no stage, and Hydra's list of options
    for a misspelt choice shows only the YAML files."""
    assert "Could not find 'stage/schema'" in _compose_error("+stage=schema")


def test_choices_are_their_strings():
    """What the stage keys and the code written for plain strings rely on: an Enum choice compares, hashes,
    formats and serialises (JSON, YAML) as its value; checkpoints store the config as the pipeline converts it
    (``enum_to_str``), plain strings that ``torch.load(weights_only=True)`` reads."""
    import torch

    for choice in (*HullSource, *HullSampling, *PoseGrad):
        assert choice == choice.value and hash(choice) == hash(choice.value)
        assert str(choice) == f"{choice}" == choice.value and json.dumps(choice) == json.dumps(choice.value)
    assert {"gt": 1}[HullSource.gt] == 1
    assert OmegaConf.to_yaml(_compose().ablation).count("test_hull: predicted") == 1
    stored = OmegaConf.to_container(_compose(), resolve=True, enum_to_str=True)  # as psvh.pipeline.build_module
    assert type(stored["ablation"]["test_hull"]) is str and type(stored["hull"]["sampling"]) is str
    buffer = io.BytesIO()
    torch.save({"config": stored}, buffer)
    buffer.seek(0)
    assert torch.load(buffer, weights_only=True)["config"]["ablation"]["test_hull"] == "predicted"


# ------------------------------------------------------------------ the chain, from config
@pytest.mark.parametrize("stage", [*OLD_CHAIN, "eval"])
@pytest.mark.parametrize("ablation", ABLATIONS)
def test_stage_chain_is_the_old_tuple_and_flag_one(stage, ablation):
    cfg = _compose(f"+stage={stage}", f"ablation={ablation}")
    assert stage_chain(cfg) == _old_stage_chain(stage, finetune=ablation != "no_finetune")


@pytest.mark.parametrize("overrides", [(), ("+stage=eval",), ("+stage=refine",)], ids=["no-stage", "eval", "refine"])
def test_upstreams_seed_offsets_and_trained_nets_match_the_old_tuple(overrides):
    """Also without ``+stage`` (tests and tools build stage modules from a stage-less config)."""
    cfg = _compose(*overrides)
    for i, stage in enumerate(OLD_CHAIN):
        assert upstream_of(cfg, stage) == (OLD_CHAIN[i - 1] if i else None)
        assert seed_offset(cfg, stage) == i and is_trained(cfg, stage)
    assert trained_nets(cfg, "coarse") == ("vnet", "snet", "pnet")  # the old TRAINED_NETS
    assert set(trained_nets(cfg, "refine")) == set(trained_nets(cfg, "finetune")) == {"vnet", "snet", "pnet", "rnet"}
    if overrides == ("+stage=eval",):
        assert upstream_of(cfg, "eval") == "finetune" and seed_offset(cfg, "eval") == 0 and not is_trained(cfg, "eval")


def test_a_config_stored_before_the_stage_files_defines_no_stages():
    """A checkpoint's stored config from before (``stage: {name: finetune}``, no ``stages``) defines nothing,
    so its readers fall back instead of reading a chain that is not there."""
    from psvh.config import stage_definitions

    assert stage_definitions(OmegaConf.create({"stage": {"name": "finetune"}, "ablation": {"finetune": True}})) == {}
    assert list(stage_definitions(_compose("+stage=eval"))) == [*OLD_CHAIN, "eval"]


def test_no_finetune_says_where_its_chain_ends_and_the_log_says_so(caplog):
    assert _compose("ablation=no_finetune").ablation.last_stage == "refine"
    assert "last_stage: refine" in (CONF / "ablation" / "no_finetune.yaml").read_text()
    with caplog.at_level(logging.INFO, logger="psvh"):
        assert stage_chain(_compose("+stage=finetune", "ablation=no_finetune")) == ["coarse", "refine"]
    assert "ablation no_finetune ends the chain with refine (last_stage): finetune is not trained" in caplog.text
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="psvh"):
        stage_chain(_compose("+stage=finetune", "ablation=full"))
    assert "ends the chain" not in caplog.text


def test_a_misspelt_last_stage_or_a_loop_is_refused_with_a_sentence():
    with pytest.raises(ConfigError, match=r"no stage 'refin' is defined \(defined: coarse, refine, finetune"):
        stage_chain(_compose("+stage=finetune", "ablation.last_stage=refin"))
    with pytest.raises(ConfigError, match="stages follow each other in a loop: refine follows coarse follows refine"):
        stage_chain(_compose("+stage=finetune", "stages.coarse.follows=refine"))
    with pytest.raises(ConfigError, match="no stage 'polish' is defined"):
        stage_chain(_compose("+stage=eval", "stage.follows=polish"))


# ------------------------------------------------------------------ a new ablation, a new stage: one file each
def test_a_new_ablation_is_one_yaml_file(conf_copy):
    (conf_copy / "ablation" / "throwaway.yaml").write_text(
        "# R-Net on [V, H] with the GT hull throughout, no end-to-end stage\n"
        "defaults: [/schema@_here_: ablation, _self_]\n"
        "name: throwaway\nrnet_inputs: 2\nrefine_hull: gt\nfinetune_hull: gt\ntest_hull: gt\nlast_stage: refine\n")
    from psvh.pipeline import stage_key

    cfg = _compose("+stage=finetune", "ablation=throwaway", conf=conf_copy)
    assert stage_chain(cfg) == ["coarse", "refine"] and cfg.model.rnet.in_channels == 2
    assert cfg.training.finetune.module.train_hull == "gt"
    same_refine = _compose("+stage=finetune", "ablation=no_prob_maps")  # R-Net on [V, H], GT hull in refine
    for stage in ("coarse", "refine"):  # the same refine config: its checkpoint is shared
        assert stage_key(cfg, stage) == stage_key(same_refine, stage)
    assert stage_key(cfg, "finetune") != stage_key(same_refine, "finetune")  # the finetune hull differs


NEW_STAGE = """\
# @package _global_
# A throw-away fourth stage: R-Net alone again, on the predicted hull, after finetune. Its own schedule is here,
# so this file (and a LightningModule, here RefineStage's) is all a new stage needs.
defaults:
  - /schema@stage: stage
  - /schema@training.polish: stage_training
  - _self_
stage:
  name: polish
  follows: finetune
  trains: [rnet]
training:
  polish:
    max_steps: 2
    val_check_interval: 2
    module:
      _target_: psvh.stages.RefineStage
      lr: {rnet: 1.0e-5}
      milestones: {rnet: [1]}
      train_hull: ${ablation.finetune_hull}
"""


def test_a_new_stage_is_one_yaml_file(conf_copy):
    (conf_copy / "stage" / "polish.yaml").write_text(NEW_STAGE)
    from psvh.pipeline import stage_key

    cfg = _compose("+stage=polish", conf=conf_copy)
    assert OmegaConf.get_type(cfg.stage) is StageConfig
    assert OmegaConf.get_type(cfg.training.polish) is StageTrainingConfig
    assert stage_chain(cfg) == ["coarse", "refine", "finetune", "polish"]
    assert upstream_of(cfg, "polish") == "finetune" and seed_offset(cfg, "polish") == 3
    assert trained_nets(cfg, "polish") == trained_nets(cfg, "finetune")
    # the stages before it keep their keys (so their checkpoints are reused); its own key is new
    before = _compose("+stage=finetune")
    assert all(stage_key(cfg, s) == stage_key(before, s) for s in OLD_CHAIN)
    assert stage_key(cfg, "polish") not in {stage_key(before, s) for s in OLD_CHAIN}
    assert stage_chain(_compose("+stage=polish", "ablation=no_finetune", conf=conf_copy)) == ["coarse", "refine"]
    # and the pipeline builds it: its module, seeded and keyed, optimising what the file says it trains
    from psvh.pipeline import build_module

    module = build_module(cfg, "polish", ["car"])
    assert module.stage_key == stage_key(cfg, "polish")
    assert [g["name"] for g in module.configure_optimizers()["optimizer"].param_groups] == list(cfg.stage.trains)
