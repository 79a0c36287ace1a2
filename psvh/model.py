"""The whole reconstruction model as one plain ``nn.Module``: V-Net, S-Net, P-Net, the PSVH layer and R-Net.

Built from config in exactly one place (:func:`build_model`) and restored from any psvh checkpoint's own stored
config in one call (:func:`load_model`). Training stages (:mod:`psvh.stages`), evaluation, ``psvh.predict``,
``psvh.bench`` and ``psvh.nets.summary`` all use it; LightningModules only add what trains.

Outputs (:meth:`PSVHModel.forward`), for B images of 128² and the 32³ grid (frames: :mod:`psvh.geometry`):

- ``coarse_logits`` (B, 1, 32, 32, 32): V-Net's occupancy logits (V = sigmoid);
- ``silhouette_logits`` (B, 1, 128, 128): S-Net's silhouette logits (S = sigmoid);
- ``pose`` (B, 6): P-Net's ``[θ1, θ2, θ3 (turns), t_u, t_v (px), t_Z (grid units)]``; ``angle_logits``
  (B, 3, bins) when P-Net classifies angles into bins;
- ``hull`` (B, 1, 32, 32, 32): H, float32 probabilities, when the R-Net reads one;
- ``refined_logits`` (B, 1, 32, 32, 32): R-Net's V⁺ logits, when refining.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import NamedTuple

import torch
from torch import Tensor, nn

from psvh.config import HullSource
from psvh.hull import VisualHull
from psvh.nets.blocks import channels_last_

NETS = ("vnet", "snet", "pnet", "rnet")
# nets a stage's checkpoint holds trained, for configs stored before the stages declared it (`trains`)
_TRAINED_BEFORE_STAGE_FILES = {"coarse": ("vnet", "snet", "pnet")}


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be read or does not fit the model, with the file and the fix named."""


def rnet_input_maps(coarse: Tensor, hull: Tensor | None, channels: int) -> Tensor:
    """R-Net input (B, C, D, D, D) from V and H (probabilities): C=1 → [V]; 2 → [V, H];
    4 → [V, H, V⊙(1−H), H⊙(1−V)] (paper §Refinement network)."""
    if channels == 1:
        return coarse
    if hull is None:
        raise ValueError(f"an R-Net with {channels} input maps needs a hull; use ablation=no_hull for V only")
    if channels == 2:
        return torch.cat([coarse, hull], dim=1)
    if channels == 4:
        return torch.cat([coarse, hull, coarse * (1 - hull), hull * (1 - coarse)], dim=1)
    raise ValueError(f"R-Net takes 1, 2 or 4 input maps, got {channels}")


class PSVHModel(nn.Module):
    """V-Net, S-Net, P-Net, the PSVH layer and R-Net (paper Fig. 2).

    Args:
        vnet, snet, pnet, rnet: the sub-networks (:mod:`psvh.nets`).
        hull: the PSVH layer (:class:`psvh.hull.VisualHull`).
        channels_last: keep conv weights channels-last (:func:`psvh.nets.blocks.channels_last_`), the fast
            layout for oneDNN/cuDNN; it changes no value beyond float rounding.
    """

    def __init__(self, vnet: nn.Module, snet: nn.Module, pnet: nn.Module, rnet: nn.Module, hull: VisualHull,
                 channels_last: bool = True):
        super().__init__()
        self.vnet, self.snet, self.pnet, self.rnet, self.hull = vnet, snet, pnet, rnet, hull
        self.channels_last = channels_last
        if channels_last:
            for net in (vnet, snet, pnet, rnet):
                channels_last_(net)

    @property
    def rnet_channels(self) -> int:
        """R-Net's input maps: 1 (V), 2 (V, H) or 4 (V, H and the two probability maps)."""
        return int(self.rnet.in_channels)

    def make_hull(self, source: HullSource, K: Tensor, silhouette: Tensor | None = None,
                  pose: Tensor | None = None) -> Tensor | None:
        """H (B, 1, 32³) from ``silhouette`` (B, 1, H, W) probabilities and ``pose`` (B, 6) — GT ones for
        ``source="gt"``, S-Net's and P-Net's for ``"predicted"`` — and intrinsics ``K`` (B, 3, 3); None for
        ``"none"`` or an R-Net without a hull input. Float32: the layer runs outside autocast (pose precision
        decides the hull, and bf16 has 8 bits of mantissa)."""
        if source == "none" or self.rnet_channels == 1:
            return None
        if silhouette is None or pose is None:
            raise ValueError(f"a {source} hull needs a silhouette and a pose")
        return self.hull(silhouette.float(), pose.float(), K.float())

    def coarse(self, image: Tensor, category: Tensor | None = None, vnet_images: int | None = None) -> dict[str, Tensor]:
        """V-, S- and P-Net on ``image`` (B, 3, 128, 128); ``category`` (B,) picks P-Net's head (one head: None).
        ``vnet_images``: V-Net on the first this-many images only (``coarse_logits`` then has that batch; stage 1's
        ``training.coarse.module.vnet_images``); None: all."""
        if self.channels_last:  # once for the three nets: each conv would reorder it forward and again backward
            image = image.contiguous(memory_format=torch.channels_last)
        pose, angle_logits = self.pnet.forward_with_logits(image, category)
        v_image = image if vnet_images is None else image[:vnet_images]
        out = {"coarse_logits": self.vnet(v_image), "silhouette_logits": self.snet(image), "pose": pose}
        if angle_logits is not None:
            out["angle_logits"] = angle_logits
        return out

    def refine(self, out: Mapping[str, Tensor], hull_source: HullSource, K: Tensor,
               silhouette_gt: Tensor | None = None, pose_gt: Tensor | None = None) -> dict[str, Tensor]:
        """R-Net on ``out["coarse_logits"]`` and the hull of ``hull_source`` → ``refined_logits`` (and ``hull``).
        A predicted hull reads ``out["silhouette_logits"]`` and ``out["pose"]``; a GT one ``silhouette_gt``
        (B, 1, H, W) and ``pose_gt`` (B, 6)."""
        coarse_logits = out["coarse_logits"]
        if hull_source == "gt":
            silhouette, pose = silhouette_gt, pose_gt
        else:
            silhouette = torch.sigmoid(out["silhouette_logits"].float()) if "silhouette_logits" in out else None
            pose = out.get("pose")
        hull = self.make_hull(hull_source, K, silhouette, pose)
        coarse = torch.sigmoid(coarse_logits.float())
        maps = rnet_input_maps(coarse, hull, self.rnet_channels)
        result = {"refined_logits": self.rnet(maps.to(coarse_logits.dtype), coarse_logits)}
        if hull is not None:
            result["hull"] = hull
        return result

    def forward(self, image: Tensor, K: Tensor, category: Tensor | None = None, hull: HullSource = "predicted",
                refine: bool = True, silhouette_gt: Tensor | None = None,
                pose_gt: Tensor | None = None) -> dict[str, Tensor]:
        """The whole pipeline on ``image`` (B, 3, 128, 128) with intrinsics ``K`` (B, 3, 3): the outputs listed
        in the module docstring. ``refine=False`` stops after V-, S- and P-Net."""
        out = self.coarse(image, category)
        if refine:
            out.update(self.refine(out, hull, K, silhouette_gt, pose_gt))
        return out


def build_model(model_cfg, hull_cfg, channels_last: bool = True) -> PSVHModel:
    """The model of a composed config's ``model`` and ``hull`` nodes, freshly initialised. The nets are built in
    the order V, S, P, R, then the hull: seed first for reproducible weights (the pipeline does)."""
    from hydra.utils import instantiate

    nets = {name: instantiate(model_cfg[name]) for name in NETS}
    return PSVHModel(**nets, hull=instantiate(hull_cfg), channels_last=channels_last)


def _model_state(state_dict: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """A checkpoint's state dict with the keys :class:`PSVHModel` uses (``vnet.…``): LightningModules hold the
    model as ``model`` (``model.vnet.…``); checkpoints written before the model was one module have no prefix."""
    prefixed = any(k.startswith("model.") for k in state_dict)
    return {k.removeprefix("model."): v for k, v in state_dict.items() if not prefixed or k.startswith("model.")}


def load_trained_nets(model: PSVHModel, state_dict: Mapping[str, Tensor], trained: Iterable[str] = NETS,
                      where: str | Path = "checkpoint") -> None:
    """Load the nets named in ``trained`` from ``state_dict`` (either key layout) into ``model``; any missing or
    unexpected key of those nets is a :class:`CheckpointError` naming ``where``."""
    trained = tuple(trained)
    state = {k: v for k, v in _model_state(state_dict).items() if k.split(".")[0] in trained}
    missing, unexpected = model.load_state_dict(state, strict=False)
    missing = [k for k in missing if k.split(".")[0] in trained]
    if missing or unexpected:
        raise CheckpointError(f"{where} does not fit this model (missing {missing[:3]}, unexpected "
                              f"{unexpected[:3]}); it was trained with another model config")


def nets_trained_by(cfg, stage: str | None) -> tuple[str, ...]:
    """The nets whose weights a final checkpoint of ``stage`` holds trained (:func:`psvh.config.trained_nets`:
    what it and the stages it follows train); the others are untrained and may even have another shape, such as
    the coarse stage's R-Net. A stage ``cfg`` does not define (a config stored by an older psvh): coarse → V, S
    and P, any other → all four."""
    from psvh.config import stage_definitions, trained_nets

    if stage is not None and stage in stage_definitions(cfg):
        return trained_nets(cfg, stage)
    return _TRAINED_BEFORE_STAGE_FILES.get(stage, NETS)


def read_checkpoint(path: str | Path) -> dict:
    """A psvh checkpoint's contents (on the CPU): ``state_dict`` and ``psvh`` = {stage, key, config}."""
    path = Path(path)
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:
        raise CheckpointError(f"{path}: cannot read checkpoint ({exc}); delete it to retrain that stage, or pass "
                              "a final.ckpt written by psvh.run") from exc
    if not isinstance(ckpt, dict) or "state_dict" not in ckpt:
        raise CheckpointError(f"{path}: not a Lightning checkpoint; pass a final.ckpt written by psvh.run")
    return ckpt


class LoadedModel(NamedTuple):
    model: PSVHModel   # in eval mode, on the CPU
    config: object     # the resolved config that trained it (an omegaconf DictConfig)
    stage: str         # the stage that wrote the checkpoint (``coarse``: its R-Net is untrained)


def load_model(path: str | Path) -> LoadedModel:
    """Rebuild the trained model of any psvh checkpoint from the config stored inside it (no Hydra run needed)."""
    from omegaconf import OmegaConf

    ckpt = read_checkpoint(path)
    stored = ckpt.get("psvh") or {}
    if not stored.get("config"):
        raise CheckpointError(f"{path}: no stored psvh config; pass a final.ckpt written by psvh.run")
    cfg = OmegaConf.create(stored["config"])
    stage = stored.get("stage") or "finetune"
    model = build_model(cfg.model, cfg.hull)
    load_trained_nets(model, ckpt["state_dict"], nets_trained_by(cfg, stage), where=path)
    return LoadedModel(model.eval(), cfg, stage)
