"""The pipeline behind ``python -m psvh.run``: stage chain, config-keyed checkpoints, resume, evaluation.

Each stage's checkpoint lives in ``paths.stages_dir/<stage>-<key>/`` where ``key`` hashes exactly the config
that produced it (:mod:`psvh.stage_keys`: data, nets, hull, schedule, seed, and the upstream stage's key); the
chain itself is read from the stage files (:mod:`psvh.config`). A sweep over ablations
therefore trains ``coarse`` once, and ``refine`` once per distinct R-Net input. A stage folder holds
``last.ckpt`` (every ``training.checkpoint_every_n_steps``; resumed from when present), ``final.ckpt`` (the
stage is done) and ``config.yaml``; every checkpoint also carries the resolved config.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import lightning as L
import torch
from hydra.utils import instantiate
from lightning.pytorch.callbacks import EMAWeightAveraging, ModelCheckpoint
from lightning.pytorch.plugins.io import TorchCheckpointIO
from omegaconf import DictConfig, OmegaConf

from psvh.coordination import is_leader as is_rank_zero  # the one process that writes files
from psvh.coordination import stage_lock
from psvh.io import atomic_open
from psvh.io import atomic_write_text as _atomic_write_text
from psvh.config import ConfigError, is_trained, seed_offset, stage_chain, stage_definitions
from psvh.evaluation.baseline_runner import baseline_metrics
from psvh.evaluation.evaluator import per_sample_csv
from psvh.evaluation.thresholds import val_chosen
from psvh.model import CheckpointError, build_model, load_model, load_trained_nets, nets_trained_by, read_checkpoint
from psvh.stage_keys import RESULTS_LAYOUT, digest, stage_dir, stage_key  # noqa: F401  (re-exported)

log = logging.getLogger("psvh")


def atomic_write_text(path, text: str) -> None:
    """Atomic write on global rank 0 only: DDP ranks run the same pipeline but never write."""
    if is_rank_zero():
        _atomic_write_text(path, text)


class AtomicCheckpointIO(TorchCheckpointIO):
    """torch.save to a temp file, fsync, rename: a kill never leaves a truncated checkpoint behind."""

    def save_checkpoint(self, checkpoint, path, storage_options=None):
        with atomic_open(path) as fh:
            torch.save(checkpoint, fh)

    def load_checkpoint(self, path, map_location=None, weights_only=None):
        """Always onto the CPU (as Lightning's default does): each rank's optimizer state then follows its
        own parameters' device when loaded, instead of landing on the device it was saved from."""
        return super().load_checkpoint(path, map_location="cpu", weights_only=weights_only)


# ------------------------------------------------------------------------------------------- building
def build_module(cfg: DictConfig, stage: str, categories: list[str], refine: bool = True) -> L.LightningModule:
    """A stage's LightningModule around a freshly initialised (seeded) :func:`psvh.model.build_model`;
    ``stage="eval"``: the evaluation module (``refine``: evaluate V⁺, else V, S and the pose only)."""
    L.seed_everything(cfg.seed + seed_offset(cfg, stage), workers=True, verbose=False)
    common = dict(model=build_model(cfg.model, cfg.hull), categories=categories, test_hull=cfg.ablation.test_hull,
                  run_config=OmegaConf.to_container(cfg, resolve=True, enum_to_str=True),  # plain data to pickle
                  stage_key=stage_key(cfg, stage) if is_trained(cfg, stage) else None, fscore=fscore_enabled(cfg))
    if not is_trained(cfg, stage):
        from psvh.stages import ReconstructionModule

        return ReconstructionModule(**common, refine=refine)
    common.update(stage_name=stage, trains=list(stage_definitions(cfg)[stage].trains))
    # partial: the model and the stored config are passed as they are (instantiate would recurse into them)
    return instantiate(cfg.training[stage].module, _partial_=True)(**common)


def load_weights(module: L.LightningModule, path: Path, cfg: DictConfig) -> None:
    """Load a psvh checkpoint's trained nets into ``module.model``; a checkpoint of another preset or R-Net
    input fails with a sentence naming both."""
    try:
        ckpt = read_checkpoint(path)
    except CheckpointError as exc:
        raise ConfigError(str(exc)) from exc
    saved = ckpt.get("psvh", {}).get("config", {})
    # a coarse checkpoint's R-Net is untrained (and may have another input width): take only what it trained
    trained = nets_trained_by(cfg, ckpt.get("psvh", {}).get("stage"))
    want_preset, want_inputs = cfg.model.preset, int(cfg.ablation.rnet_inputs)
    have_preset = saved.get("model", {}).get("preset")
    have_inputs = saved.get("ablation", {}).get("rnet_inputs")
    if have_preset is not None and have_preset != want_preset:
        raise ConfigError(f"{path} was trained with model={have_preset}, but this run asks for model={want_preset}; "
                          f"add model={have_preset} or evaluate a {want_preset} checkpoint")
    if have_inputs is not None and have_inputs != want_inputs and "rnet" in trained:
        raise ConfigError(f"{path} has an R-Net with {have_inputs} input maps (ablation="
                          f"{saved['ablation']['name']}), but ablation={cfg.ablation.name} needs {want_inputs}; "
                          f"add ablation={saved['ablation']['name']}")
    try:
        load_trained_nets(module.model, ckpt["state_dict"], trained, where=path)
    except CheckpointError as exc:
        raise ConfigError(str(exc)) from exc


def build_trainer(cfg: DictConfig, stage: str, root: Path, max_steps: int | None = None,
                  val_check_interval: int | None = None, extra_callbacks: list | None = None,
                  quiet: bool = False) -> L.Trainer:
    """The configured Trainer for one stage (``quiet``: no loggers, callbacks or progress bar)."""
    callbacks = [] if quiet else [instantiate(c) for c in cfg.callbacks.values()]
    callbacks += list(extra_callbacks or [])
    loggers = [instantiate(c, version=stage) for c in cfg.logger.values()] if cfg.logger and not quiet else False
    kwargs = {"enable_progress_bar": False} if quiet else {}
    if max_steps is not None:
        kwargs.update(max_steps=max_steps, max_epochs=-1, val_check_interval=val_check_interval,
                      check_val_every_n_epoch=None)
    return instantiate(cfg.trainer, default_root_dir=str(root), callbacks=callbacks, logger=loggers,
                       plugins=[AtomicCheckpointIO()], **kwargs)


# ------------------------------------------------------------------------------------------- stages
def run_stage(cfg: DictConfig, stage: str, datamodule, upstream: Path | None) -> Path:
    """Train ``stage`` unless its final checkpoint exists; resume from ``last.ckpt`` if interrupted."""
    folder = stage_dir(cfg, stage)
    with stage_lock(folder):
        return _run_stage_locked(cfg, stage, datamodule, upstream, folder)


def _run_stage_locked(cfg: DictConfig, stage: str, datamodule, upstream: Path | None, folder: Path) -> Path:
    final = folder / "final.ckpt"
    if final.is_file():
        log.info("%s: reusing %s (same config)", stage, final)
        return final
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write_text(folder / "config.yaml", OmegaConf.to_yaml(cfg, resolve=True))
    module = build_module(cfg, stage, datamodule.category_names)
    if upstream is not None:
        load_weights(module, upstream, cfg)
    last = folder / "last.ckpt"
    resume = last if last.is_file() else None
    log.info("%s: %s %s", stage, "resuming from" if resume else "training into", resume or folder)
    every = int(cfg.training.checkpoint_every_n_steps)
    checkpoint = ModelCheckpoint(dirpath=str(folder), filename="last", every_n_train_steps=every, save_top_k=-1,
                                 save_last=False, enable_version_counter=False, save_on_train_epoch_end=False)
    s = cfg.training[stage]
    decay = ema_decay(cfg, stage)
    averaging = [] if decay is None else [EMAWeightAveraging(decay=decay)]
    trainer = build_trainer(cfg, stage, Path(cfg.paths.output_dir), int(s.max_steps),
                            min(int(s.val_check_interval), int(s.max_steps)), [*averaging, checkpoint])
    started = time.perf_counter()
    trainer.fit(module, datamodule=datamodule, ckpt_path=str(resume) if resume else None)
    if trainer.interrupted:
        raise KeyboardInterrupt(f"{stage} interrupted; rerun the same command to resume from {last}")
    trainer.save_checkpoint(final)
    log.info("%s: done in %.1f s → %s", stage, time.perf_counter() - started, final)
    return final


def evaluate(cfg: DictConfig, stage: str, checkpoint: Path, datamodule, quiet: bool = False) -> dict:
    """Test-split metrics of ``checkpoint`` evaluated as ``stage`` (R-Net used unless it is the coarse one)."""
    module = build_module(cfg, "eval", datamodule.category_names, refine="rnet" in nets_trained_by(cfg, stage))
    load_weights(module, checkpoint, cfg)
    trainer = build_trainer(cfg, "eval", Path(cfg.paths.output_dir), quiet=quiet)
    trainer.test(module, datamodule=datamodule, verbose=False)
    if module.results is None:
        raise RuntimeError("the test epoch produced no results: ReconstructionModule.on_test_epoch_end did not run")
    return dict(module.results, per_sample=module.per_sample)


def fscore_enabled(cfg: DictConfig) -> bool:
    """``cfg.fscore`` (conf/config.yaml; default on): F-score@1 % beside every IoU in the evaluations."""
    return bool(cfg.get("fscore", True))


def _fscore_key() -> dict:
    """What the F-score blocks of a cached evaluation depend on, for the cache keys."""
    from psvh.evaluation.fscore import FSCORE_DISTANCE, FSCORE_NUM_POINTS, FSCORE_SEED

    return {"num_points": FSCORE_NUM_POINTS, "distance": FSCORE_DISTANCE, "seed": FSCORE_SEED}


def coarse_reference(cfg: DictConfig, checkpoint: Path, datamodule) -> dict:
    """Stage-1 V on the test split ("Before refine"), cached beside the coarse checkpoint per protocol:
    ``{"iou", "pose", "silhouette_iou"}`` and, when measured, ``"fscore"`` (blocks as the test's)."""
    protocol = datamodule.protocol()
    key = {"protocol": protocol, "layout": RESULTS_LAYOUT}
    if fscore_enabled(cfg):  # (without F-score, the key and file name are those of before it existed)
        key["fscore"] = _fscore_key()
    cache = checkpoint.parent / f"test-{digest(key)}.json"
    if cache.is_file():
        return json.loads(cache.read_text())
    results = evaluate(cfg, "coarse", checkpoint, datamodule, quiet=True)
    summary = {"iou": results["iou_before"], "pose": results["pose"], "silhouette_iou": results["silhouette_iou"]}
    if "fscore_before" in results:
        summary["fscore"] = results["fscore_before"]
    atomic_write_text(cache, json.dumps(summary, indent=2))
    return summary


def wait_for_dataset(datamodule, timeout_s: float = 3600.0) -> None:
    if datamodule.generate is None:
        return
    deadline = time.monotonic() + timeout_s
    while not (datamodule.root / "split.json").is_file():  # the generator writes split.json last
        if time.monotonic() > deadline:
            raise ConfigError(f"{datamodule.root}: rank 0 did not finish generating the dataset in {timeout_s} s")
        time.sleep(2.0)


def prepared_datamodule(data_cfg: DictConfig):
    """The data module of ``data_cfg``, generated (rank 0; the other ranks wait) and set up."""
    datamodule = instantiate(data_cfg)
    if is_rank_zero():
        datamodule.prepare_data()
    else:  # ranks started together (torchrun, srun): wait for rank 0 to finish generating the data
        wait_for_dataset(datamodule)
    datamodule.setup()
    return datamodule


def evaluation_datamodule(cfg: DictConfig, datamodule, **fields):
    """The data evaluated on: ``datamodule`` itself, or ``cfg.test_data``'s fields (then ``fields``, e.g.
    ``test_split="val"``) merged over ``cfg.data`` (stage keys hash ``data`` only, so the chain trained on
    ``data`` is found and reused). Test data with its own ``root`` is read, never generated into, unless
    ``test_data.generate`` says otherwise."""
    if not cfg.get("test_data") and set(fields) <= {"test_split"}:  # the same data: its datasets, nothing read again
        return datamodule.with_test_split(fields["test_split"]) if fields else datamodule
    overrides = {**(cfg.get("test_data") or {}), **fields}
    merged = OmegaConf.merge(OmegaConf.to_container(cfg.data, resolve=True), overrides)
    if "root" in overrides and "generate" not in overrides:
        merged.generate = None
    if merged.root is None:
        raise ConfigError("test_data sets no root: add +test_data.root=/path/to/R2N2")
    log.info("evaluating on %s (%s split), trained on %s", merged.root, merged.test_split, cfg.data.root)
    return prepared_datamodule(merged)


def ema_decay(cfg: DictConfig, stage: str) -> float | None:
    """``training.<stage>.ema_decay`` checked: a decay in [0, 1), or None (no weight averaging)."""
    value = cfg.training[stage].get("ema_decay")
    if value is None:
        return None
    if not 0.0 <= float(value) < 1.0:
        raise ConfigError(f"training.{stage}.ema_decay={value}: expected a decay in [0, 1) (e.g. 0.995), "
                          "or null for no weight averaging")
    return float(value)


def run_pipeline(cfg: DictConfig) -> dict:
    """``+stage=X``: train the missing stages of X's chain, then evaluate the last one → metrics.json."""
    started = time.perf_counter()
    missing = sorted(OmegaConf.missing_keys(cfg))  # `???` in the config: settings only the user can give
    if missing:
        hint = (" (data.root: the folder holding ShapeNetRendering/ and ShapeNetVox32/, or use data=synthetic)"
                if "data.root" in missing else "")
        raise ConfigError(f"required setting(s) missing: {', '.join(missing)}; add them on the command line, e.g. "
                          f"{missing[0]}=...{hint}")
    out_dir = Path(cfg.paths.output_dir)
    if is_rank_zero():
        out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / "config.yaml", OmegaConf.to_yaml(cfg, resolve=True))
    chain = stage_chain(cfg)
    for stage in chain:  # settings of later stages checked before the first trains
        ema_decay(cfg, stage)
    datamodule = prepared_datamodule(cfg.data)
    checkpoints: dict[str, Path] = {}
    upstream = None
    if cfg.stage.name == "eval" and cfg.stage.get("ckpt"):  # a given checkpoint: evaluated, nothing trained
        target = Path(cfg.stage.ckpt)
        if not target.is_file():
            raise ConfigError(f"stage.ckpt={target} does not exist; give the path of a .ckpt file")
        saved_stage = torch.load(target, map_location="cpu", weights_only=False).get("psvh", {}).get("stage")
        last_stage = saved_stage or cfg.stage.follows  # eval follows the last stage of the chain
        checkpoints[last_stage] = target
        if cfg.stage.get("coarse_ckpt"):
            checkpoints.setdefault("coarse", Path(cfg.stage.coarse_ckpt))
    else:
        for stage in chain:
            upstream = checkpoints[stage] = run_stage(cfg, stage, datamodule, upstream)
        last_stage = chain[-1]
    metrics: dict = {"stage": cfg.stage.name, "evaluated_stage": last_stage, "ablation": cfg.ablation.name,
                     "model": cfg.model.preset, "seed": cfg.seed,
                     "checkpoints": {k: str(v) for k, v in checkpoints.items()}}
    if cfg.evaluate:
        test_datamodule = evaluation_datamodule(cfg, datamodule)
        metrics["test"] = cached_evaluation(cfg, last_stage, checkpoints[last_stage], test_datamodule, out_dir)
        if "coarse" in checkpoints:
            metrics["before_refine"] = coarse_reference(cfg, checkpoints["coarse"], test_datamodule)
        metrics["protocol"] = test_datamodule.protocol()
        wants_val = test_datamodule.test_split == "test" and (cfg.choose_thresholds_on_val or cfg.baselines)
        val = evaluation_datamodule(cfg, datamodule, test_split="val") if wants_val else None
        if cfg.choose_thresholds_on_val and val is not None:
            metrics["val_chosen"] = thresholds_chosen_on_val(cfg, last_stage, checkpoints, metrics, val)
        if cfg.baselines:  # Table 1's baseline rows on the same test images (psvh.evaluation.baselines)
            metrics["baselines"] = baseline_metrics(test_datamodule, val, load_model(checkpoints["coarse"]).model,
                                                    load_model(checkpoints[last_stage]).model,
                                                    fscore=fscore_enabled(cfg))
    # metrics.json holds only what the model measured (identical across identical runs); timing goes beside it
    atomic_write_text(out_dir / "metrics.json", json.dumps(metrics, indent=2))
    atomic_write_text(out_dir / "timing.json", json.dumps({"wall_time_s": round(time.perf_counter() - started, 1)}))
    log.info("metrics → %s", out_dir / "metrics.json")
    return metrics


def thresholds_chosen_on_val(cfg: DictConfig, stage: str, checkpoints: dict, metrics: dict, val) -> dict:
    """Each IoU's and F-score's threshold chosen on the ``val`` data module's val split
    (:mod:`psvh.evaluation.thresholds`; each metric by its own val mean), with the test block at it:
    ``{"iou_after": {"threshold", "val_mean", "test"}, "iou_before": ..., "fscore_after": ..., "fscore_before": ...}``
    (V⁺, stage-1 V; F-score where measured)."""
    sources = {}  # name → (val blocks, test blocks)
    if "iou_after" in metrics["test"]:
        val_after = cached_evaluation(cfg, stage, checkpoints[stage], val)
        sources |= {name: (val_after.get(name), metrics["test"].get(name)) for name in ("iou_after", "fscore_after")}
    if "before_refine" in metrics:
        val_before = coarse_reference(cfg, checkpoints["coarse"], val)
        sources |= {name: (val_before.get(block), metrics["before_refine"].get(block))
                    for name, block in (("iou_before", "iou"), ("fscore_before", "fscore"))}
    return {name: val_chosen(val_blocks, test_blocks) for name, (val_blocks, test_blocks) in sources.items()
            if val_blocks is not None and test_blocks is not None}


def cached_evaluation(cfg: DictConfig, stage: str, checkpoint: Path, datamodule, out_dir: Path | None = None) -> dict:
    """Test metrics of a checkpoint, cached beside it per (protocol, test hull): a rerun sweep skips
    finished jobs. Writes per_sample.csv into ``out_dir`` (None: nowhere)."""
    parts = {"protocol": datamodule.protocol(), "test_hull": cfg.ablation.test_hull, "stage": stage,
             "layout": RESULTS_LAYOUT, "hull": OmegaConf.to_container(cfg.hull, resolve=True)}
    if fscore_enabled(cfg):  # (without F-score, the key is the one of before it existed)
        parts["fscore"] = _fscore_key()
    key = digest(parts)
    cache, rows = checkpoint.parent / f"eval-{key}.json", checkpoint.parent / f"eval-{key}.csv"
    if cache.is_file() and rows.is_file() and cache.stat().st_mtime >= checkpoint.stat().st_mtime:
        log.info("evaluation of %s reused from %s", checkpoint, cache)
        if out_dir is not None:
            atomic_write_text(out_dir / "per_sample.csv", rows.read_text())
        return json.loads(cache.read_text())
    results = evaluate(cfg, stage, checkpoint, datamodule)
    if not is_rank_zero():
        results.pop("per_sample")
        return results
    index = datamodule.datasets["test"].index
    atomic_write_text(rows, per_sample_csv(results.pop("per_sample"), lambda m, v: float(index.meta[m, v, 0])))
    if out_dir is not None:
        atomic_write_text(out_dir / "per_sample.csv", rows.read_text())
    atomic_write_text(cache, json.dumps(results, indent=2))
    return results
