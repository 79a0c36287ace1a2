"""Stage keys: the hash of exactly the config that determines a stage's weights, naming its checkpoint folder
``paths.stages_dir/<stage>-<key>/``. Equal keys share a checkpoint (a sweep trains ``coarse`` once); any change
that could change the weights changes the key, so a stale checkpoint is never reused. Kept stable across
refactors: ``tests/reference/stage_keys.json``."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from omegaconf import DictConfig, ListConfig, OmegaConf

from psvh.config import upstream_of
from psvh.data.augment import augment_enabled
from psvh.data.version import DEFAULT_VERSION

# What the train loader feeds beyond cfg.data, so a change there never reuses old checkpoints. 2: augmentation
# varies per epoch (EpochShuffleSampler), train and test background photos are disjoint pools.
TRAINING_DATA_VERSION = 2
# Layout of the evaluation results cached beside checkpoints. 2: both means (mean, sample_mean) everywhere.
RESULTS_LAYOUT = 2


def digest(obj) -> str:
    """10 hex digits of the SHA-256 of ``obj`` as sorted JSON."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:10]


def _data_identity(cfg: DictConfig) -> dict:
    """The data settings that change what a stage learns (not loader workers or test-time options)."""
    data = OmegaConf.to_container(cfg.data, resolve=True)
    for k in ("num_workers", "eval_batch_size", "test_background", "test_split", "cache_dir"):
        data.pop(k, None)
    if data.get("splits") == "protocol":  # the default, as before the option existed: keys stay valid
        data.pop("splits")
    for k in ("synsets", "split_file"):  # unset (the default): left out
        if data.get(k) is None:
            data.pop(k, None)
    if data.get("crop_scale") == 0:  # off (the default): as before the option existed
        data.pop("crop_scale")
    generate = data.get("generate") or {}
    for k, default in (("version", DEFAULT_VERSION), ("shapes", None)):  # defaults: keys as before they existed
        if k in generate and generate[k] == default:
            generate.pop(k)
    if "augment" in data and not augment_enabled(data["augment"]):  # all off (the default): as before it existed
        data.pop("augment")
    elif "augment" in data:  # augment fields added later, at their default (off): keys as before they existed
        for k in ("plain_backgrounds", "object_recolour"):
            if data["augment"].get(k) == 0.0:
                data["augment"].pop(k)
    data["training_data_version"] = TRAINING_DATA_VERSION
    data["root"] = str(Path(data["root"]).resolve())
    return data


def _world_size(cfg: DictConfig) -> int | str:
    """Processes that train together (devices × nodes): each takes ``data.batch_size`` per step, so the
    world size changes the weights. Devices chosen at run time (``"auto"``, ``-1``) stay as written."""
    devices, nodes = cfg.trainer.get("devices", 1), int(cfg.trainer.get("num_nodes", 1))
    if isinstance(devices, str) and devices.isdigit():
        devices = int(devices)
    if isinstance(devices, int) and devices > 0:
        return devices * nodes
    if isinstance(devices, (list, tuple, ListConfig)):
        return len(devices) * nodes
    return f"{devices}x{nodes}"


def stage_key(cfg: DictConfig, stage: str) -> str:
    """Hash of everything that determines ``stage``'s weights: data (including what the train loader feeds,
    :data:`TRAINING_DATA_VERSION`), nets, hull, schedule, seed, the Trainer's precision (bf16 and float32 runs
    never share a checkpoint), the world size when it is not 1, and the upstream stage's key."""
    model = OmegaConf.to_container(cfg.model, resolve=True)
    training = OmegaConf.to_container(cfg.training[stage], resolve=True)
    if training.get("ema_decay") is None:  # off (the default): as before the option existed
        training.pop("ema_decay", None)
    if training.get("module", {}).get("vnet_images", 0) is None:  # V-Net on every image: as before it existed
        training["module"].pop("vnet_images")
    parts = {"stage": stage, "seed": cfg.seed, "precision": str(cfg.trainer.precision), "training": training}
    world_size = _world_size(cfg)
    if world_size != 1:
        parts["world_size"] = world_size
    upstream = upstream_of(cfg, stage)
    if upstream is None:  # the first stage: trained from the data
        parts.update(data=_data_identity(cfg), nets={k: model[k] for k in ("vnet", "snet", "pnet")})
    else:
        parts.update(upstream=stage_key(cfg, upstream), rnet=model["rnet"],
                     hull=OmegaConf.to_container(cfg.hull, resolve=True))
    return digest(parts)


def stage_dir(cfg: DictConfig, stage: str) -> Path:
    return Path(cfg.paths.stages_dir).resolve() / f"{stage}-{stage_key(cfg, stage)}"
