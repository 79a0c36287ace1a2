"""Typed config for the groups whose fields drive code, and the stage chain read from it.

**Schemas.** ``ablation``, ``stage``, ``hull`` and each stage's entry in ``training`` are Hydra structured
configs: the dataclasses below, stored in Hydra's ConfigStore under the ``schema`` group (:func:`register`, run
by ``import psvh``). Each YAML file of those groups starts with ``defaults: [/schema@_here_: <name>, _self_]``
(``training/default.yaml`` types its stage entries with ``/schema@<stage>: stage_training``), so a misspelt
field in a YAML file or an override, or a value of the wrong type (``ablation.rnet_inputs=four``,
``ablation.test_hull=maybe``), stops the composition with Hydra's message naming the key. The schemas' fields
are exactly those of the YAML files, and every field is required (``???``) unless a default is given here, so
the composed ``training``, ``model`` and ``hull`` nodes, and with them the stage keys, are what they were before
the schemas. OmegaConf runs no ``__post_init__``: choices are Enums; other ranges are checked by the code that
uses them, named per field.

**The chain.** Each stage's file ``conf/stage/<name>.yaml`` names the stage it follows (``follows``) and the nets
it trains (``trains``). ``training/default.yaml`` (which ``training=paper`` extends) composes the files of the
stages it schedules into the top-level ``stages`` node (``/stage@_global_.stages.<name>: <name>``), so every
configuration knows the whole graph, with or without ``+stage=<name>``; the chosen stage's own file is
``cfg.stage``. :func:`stage_chain` walks ``follows`` back from the chosen stage; an ablation may end the chain
early (``last_stage``, as ``no_finetune`` does). Neither ``stages`` nor ``stage`` enters a stage key: the
upstream stage enters through its own key.

* A new ablation is one file, ``conf/ablation/<name>.yaml``.
* A new stage is its LightningModule plus one file ``conf/stage/<name>.yaml`` holding, under
  ``# @package _global_``, its ``stage:`` definition and its schedule ``training.<name>:`` (see
  ``tests/test_schemas.py``); ``+stage=<name>`` then trains every stage it follows, then it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Dict, List, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig

log = logging.getLogger("psvh")


class ConfigError(RuntimeError):
    """A configuration problem with a one-sentence explanation and fix (printed without a stack trace)."""


class _Choice(str, Enum):
    """A config choice that is also its string: compares, hashes, formats and serialises to JSON as its value,
    so code written for the plain strings (``source == "gt"``) and the stage keys are unchanged. Members are
    named as their values: an Enum hashes by name, and dict lookups by the plain string rely on it."""

    def __str__(self) -> str:
        return self.value


class HullSource(_Choice):
    """Where the visual hull H comes from: GT silhouette and pose, S-Net + P-Net's predictions, or no hull
    (R-Net sees V only)."""

    gt = "gt"
    predicted = "predicted"
    none = "none"


class HullSampling(_Choice):
    """How the PSVH layer reads the silhouette at a projected voxel (:func:`psvh.hull.visual_hull`)."""

    bilinear = "bilinear"
    nearest = "nearest"


class PoseGrad(_Choice):
    """The PSVH layer's pose gradient: autograd's, or the paper's spatial-gradient kernels."""

    autograd = "autograd"
    paper = "paper"


# ------------------------------------------------------------------------------------------- schemas
@dataclass
class AblationConfig:
    """``conf/ablation/<name>.yaml``: one row of the paper's Table 1."""

    name: str = MISSING
    """Written into metrics.json and the run folder's name."""
    rnet_inputs: int = MISSING
    """R-Net's input maps (``model.rnet.in_channels``): 1 = [V], 2 = [V, H], 4 = [V, H, V(1-H), H(1-V)];
    other widths are refused by :func:`psvh.stages.module.rnet_input_maps`."""
    refine_hull: HullSource = MISSING
    """The hull R-Net trains on in ``refine`` (``training.refine.module.train_hull``)."""
    finetune_hull: HullSource = MISSING
    """The hull in end-to-end ``finetune`` (``training.finetune.module.train_hull``)."""
    test_hull: HullSource = MISSING
    """The hull at validation and test time."""
    last_stage: Optional[str] = None
    """The stage that ends this ablation's chain (``null``: the chosen stage does); later stages are not
    trained, and ``+stage=<later>`` evaluates ``last_stage`` instead."""


@dataclass
class StageConfig:
    """``conf/stage/<name>.yaml``: one step of the training chain."""

    name: str = MISSING
    """Selects ``training.<name>`` (schedule and LightningModule) and the checkpoint folder
    ``stages/<name>-<key>/``."""
    follows: Optional[str] = None
    """The stage whose final checkpoint this one starts from (``null``: fresh nets)."""
    trains: List[str] = field(default_factory=list)
    """The nets this stage optimises, of ``vnet``, ``snet``, ``pnet``, ``rnet`` (its module's ``lr`` keys);
    empty for a stage that only evaluates."""


@dataclass
class EvalStageConfig(StageConfig):
    """``conf/stage/eval.yaml``: evaluate the chain's last stage, or a given checkpoint."""

    ckpt: Optional[str] = None
    """A checkpoint to evaluate; ``null``: the last stage of this config's chain (trained if missing)."""
    coarse_ckpt: Optional[str] = None
    """With ``ckpt``: the stage-1 checkpoint whose V is reported as "before refine"."""


@dataclass
class StageTrainingConfig:
    """``training.<stage>``: one stage's schedule and LightningModule (hashed into its stage key)."""

    max_steps: int = MISSING
    """Optimiser steps of the stage."""
    val_check_interval: int = MISSING
    """Steps between validations (capped at ``max_steps``)."""
    module: Dict[str, Any] = MISSING
    """The stage's LightningModule: ``_target_`` plus its keyword arguments (``lr`` and ``milestones`` per
    net, ...), checked by the class when it is built."""
    ema_decay: Optional[float] = None
    """An exponential moving average of the weights, updated after every optimiser step with this decay
    (Lightning's ``EMAWeightAveraging``: ``avg ← decay·avg + (1 − decay)·w``); validation and the stage's
    checkpoint use the averaged weights, and a resumed stage resumes both. ``null``: off (then left out of
    the stage key, so keys stay as before the option existed)."""


@dataclass
class HullConfig:
    """``conf/hull/<name>.yaml``: the PSVH layer, :class:`psvh.hull.VisualHull` (hashed into every stage key
    after ``coarse``)."""

    _target_: str = MISSING
    """The layer's class."""
    resolution: int = MISSING
    """Voxels per side of H (32: R2N2's grids)."""
    sampling: HullSampling = MISSING
    """``bilinear`` (differentiable) or ``nearest`` (the authors' demo code)."""
    samples_per_voxel: int = MISSING
    """1, 8 or 27 points per voxel, max-pooled (checked by ``VisualHull.__init__``)."""
    pose_grad: PoseGrad = MISSING
    """``autograd`` or ``paper`` (spatial-gradient kernels, paper §PSVH layer)."""


SCHEMAS = {"ablation": AblationConfig, "stage": StageConfig, "eval_stage": EvalStageConfig,
           "stage_training": StageTrainingConfig, "hull": HullConfig}


def register() -> None:
    """Store the schemas as ``schema/<name>`` in Hydra's ConfigStore (the YAML files' defaults name them).
    Checkpoints store the config with the choices as plain strings (``enum_to_str``), never these Enums."""
    cs = ConfigStore.instance()
    for name, node in SCHEMAS.items():
        cs.store(group="schema", name=name, node=node)


# ------------------------------------------------------------------------------------------- the chain
def stage_definitions(cfg: DictConfig) -> dict[str, DictConfig]:
    """Every stage this config defines, by name: the ``stages`` node and the chosen ``stage``. Empty for a
    config stored before the stage files said what each stage follows and trains (its ``stage`` holds only a
    name), so readers of old checkpoints can tell and fall back."""
    stages = dict(cfg.get("stages") or {})
    if cfg.get("stage") is not None:
        stages[cfg.stage.name] = cfg.stage
    return {name: node for name, node in stages.items() if "trains" in node}


def _definition(cfg: DictConfig, stage: str) -> DictConfig:
    stages = stage_definitions(cfg)
    if stage not in stages:
        raise ConfigError(f"no stage '{stage}' is defined (defined: {', '.join(stages) or 'none'}); add "
                          f"conf/stage/{stage}.yaml, or fix the `follows` / `last_stage` that names it")
    return stages[stage]


def upstream_of(cfg: DictConfig, stage: str) -> str | None:
    """The stage whose final checkpoint ``stage`` starts from (its ``follows``), None for the first."""
    return _definition(cfg, stage).follows


def lineage(cfg: DictConfig, stage: str) -> list[str]:
    """``stage`` and every stage it follows, first stage first (``finetune`` → coarse, refine, finetune)."""
    line = [stage]
    while (upstream := upstream_of(cfg, line[-1])) is not None:
        if upstream in line:
            loop = " follows ".join([*line[line.index(upstream):], upstream])
            raise ConfigError(f"stages follow each other in a loop: {loop}; fix their `follows`")
        line.append(upstream)
    return line[::-1]


def is_trained(cfg: DictConfig, stage: str) -> bool:
    """Whether ``stage`` trains nets (and so has a schedule, a seed offset and a stage key)."""
    return stage in stage_definitions(cfg) and bool(_definition(cfg, stage).trains)


def stage_chain(cfg: DictConfig) -> list[str]:
    """Stages that produce the model for ``+stage=<name>`` under this ablation: the chosen stage's lineage
    without the stages that train nothing (``eval``), ended at ``ablation.last_stage`` if that is in it."""
    name = cfg.stage.name
    chain = [s for s in lineage(cfg, name) if is_trained(cfg, s)]
    last = cfg.ablation.get("last_stage")
    if last is not None:
        _definition(cfg, last)  # a misspelt stage name fails here
        if last in chain and last != chain[-1]:
            if name in chain:
                log.info("ablation %s ends the chain with %s (last_stage): %s is not trained",
                         cfg.ablation.name, last, ", ".join(chain[chain.index(last) + 1:]))
            chain = chain[: chain.index(last) + 1]
    return chain


def seed_offset(cfg: DictConfig, stage: str) -> int:
    """Added to ``cfg.seed`` when ``stage``'s nets are initialised: the number of stages it follows (coarse 0,
    refine 1, finetune 2); 0 for a stage that trains nothing."""
    return len(lineage(cfg, stage)) - 1 if is_trained(cfg, stage) else 0


def trained_nets(cfg: DictConfig, stage: str) -> tuple[str, ...]:
    """Nets whose weights a final checkpoint of ``stage`` holds trained: what it and every stage it follows
    train (coarse → vnet, snet, pnet; refine and finetune → all four)."""
    nets: list[str] = []
    for s in lineage(cfg, stage):
        nets += [n for n in _definition(cfg, s).trains if n not in nets]
    return tuple(nets)
