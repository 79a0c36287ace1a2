"""The object locator: where the object is in a photo, for the automatic crop of ``python -m psvh.predict``.

S-Net learns silhouettes of objects framed as R2N2 frames them, on white or on the training photos; in a photo
where the object covers a tenth of the frame, off-centre, its silhouette is unreliable (README: Predict). The
locator is a second net of S-Net's shape (by default a larger one than the model's, below) trained on photos
built for the purpose (:mod:`psvh.data.scenes`): a training-split rendering pasted at a random scale and place on
a training-pool background photo or a procedural one, mostly over distractors (patches of photo or
texture that are not the object), seen through the windows the crop uses — the
whole photo padded to a white square, and a square around the object at about R2N2's scale. It answers one
question per pixel of the 128² window: is this the object?

``python -m psvh.predict.locator --ckpt MODEL.ckpt [--steps 1200]`` trains it into ``<MODEL dir>/locator/``
(``final.ckpt`` and ``locator.yaml``, the settings and the model it started from; resumable from
``last.ckpt``), where ``python -m psvh.predict --crop auto`` finds it (:func:`locator_path`).
:func:`locate_photo` is the crop's search with it: one look at the padded photo, the largest connected
component of ``p > 0.5`` as the object box, then one more look in the square with R2N2's margin around that
box (:func:`psvh.predict.window_search.search_object_box` with no window grid), whose box GrabCut sharpens
(:mod:`psvh.predict.grabcut`: the net's silhouette there seeds the cut).

The locator's net is, by default, not the model's S-Net but a larger one of the ``model/snet`` config group,
:data:`SNET` (``cpu_deep``: 4× the parameters, 8× the FLOPs, from a seeded random start), because on the crop
benchmark it finds the object far more often (README: crop benchmark); ``--snet model`` starts from the model's
own S-Net and its weights instead, ``--snet NAME`` takes another entry of the group.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

log = logging.getLogger(__name__)

LOCATOR_DIR = "locator"   # beside the model's final.ckpt
STEPS = 1200
BATCH_SIZE = 32
LR = 1e-3
SNET = "cpu_deep"   # the locator's net: a model/snet config entry, or "model" for the model's own S-Net
RECOLOUR = 0.0      # share of training scenes whose object is recoloured to a neutral material


def locator_path(model_ckpt: str | Path) -> Path:
    """Where the locator of the model at ``model_ckpt`` is (or will be) trained: ``<its folder>/locator/final.ckpt``."""
    return Path(model_ckpt).resolve().parent / LOCATOR_DIR / "final.ckpt"


def build_locator(snet_config, state_dict: dict | None = None) -> nn.Module:
    """An S-Net of ``snet_config`` (the ``model.snet`` node), with ``state_dict`` loaded when given."""
    from hydra.utils import instantiate

    net = instantiate(snet_config)
    if state_dict is not None:
        net.load_state_dict(state_dict)
    return net


def snet_config(name: str):
    """The ``model/snet`` config group's entry ``name`` (``conf/model/snet/<name>.yaml``); FileNotFoundError
    listing the entries there when it does not exist."""
    from omegaconf import OmegaConf

    from psvh.compose import CONF_DIR

    path = CONF_DIR / "model" / "snet" / f"{name}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in path.parent.glob("*.yaml"))
        raise FileNotFoundError(f"--snet {name}: no {path} (the model/snet entries are {known})")
    return OmegaConf.load(path)


def train_locator(model_ckpt: str | Path, steps: int = STEPS, batch_size: int = BATCH_SIZE, lr: float = LR,
                  seed: int = 0, out: str | Path | None = None, snet: str = SNET, recolour: float = RECOLOUR) -> Path:
    """Train the locator of the model at ``model_ckpt`` (module docstring) for ``steps`` steps of ``batch_size``
    scenes from that model's own training split and training background pool; returns its ``final.ckpt``
    (reused when present, resumed from ``last.ckpt`` when interrupted). ``snet``: the locator's net, a
    ``model/snet`` config entry (:func:`snet_config`) trained from a seeded random start where it differs from the
    model's own S-Net, or ``"model"``: the model's S-Net, started from its weights. ``recolour``: the share of
    scenes whose object is recoloured to a neutral material (:class:`psvh.data.scenes.LocatorScenes`)."""
    import lightning as L
    from hydra.utils import instantiate
    from lightning.pytorch.callbacks import ModelCheckpoint
    from omegaconf import OmegaConf
    from torch.utils.data import DataLoader

    from psvh.data.backgrounds import load_backgrounds
    from psvh.data.scenes import LocatorScenes
    from psvh.io import atomic_write_text
    from psvh.model import load_model
    from psvh.precision import cpu_precision, cuda_precision
    from psvh.stages.locate import LocateModule

    final = Path(out) / "final.ckpt" if out is not None else locator_path(model_ckpt)
    folder = final.parent
    if final.is_file():
        log.info("locator: reusing %s", final)
        return final
    model, cfg, _ = load_model(model_ckpt)          # the model's own config: its data, its S-Net
    datamodule = instantiate(cfg.data)
    datamodule.setup("fit")
    views = datamodule.datasets["train"].index.rgba
    backgrounds = load_backgrounds(cfg.data.get("backgrounds_dir"), pool="train")
    scenes = LocatorScenes(views, backgrounds, seed=seed, recolour=recolour)  # checks its arguments: before any write
    own = OmegaConf.to_container(cfg.model.snet, resolve=True)
    net_config = own if snet == "model" else OmegaConf.to_container(snet_config(snet), resolve=True)
    start = "the model's S-Net" if net_config == own else "random"
    folder.mkdir(parents=True, exist_ok=True)
    settings = {"model_ckpt": str(Path(model_ckpt).resolve()), "steps": int(steps), "batch_size": int(batch_size),
                "lr": float(lr), "seed": int(seed), "train_views": list(views.shape[:2]),
                "backgrounds": len(backgrounds), "snet": net_config, "start": start, "recolour": float(recolour)}
    atomic_write_text(folder / "locator.yaml", OmegaConf.to_yaml(OmegaConf.create(settings)))
    L.seed_everything(seed, workers=True, verbose=False)
    net = build_locator(net_config, model.snet.state_dict() if start != "random" else None)
    module = LocateModule(net, lr=lr, total_steps=steps)
    loader = DataLoader(scenes, batch_size=batch_size, num_workers=0)
    cuda = torch.cuda.is_available()
    last = folder / "last.ckpt"
    trainer = L.Trainer(max_steps=steps, accelerator="gpu" if cuda else "cpu", devices=1, logger=False,
                        precision=cuda_precision() if cuda else cpu_precision(), enable_model_summary=False,
                        callbacks=[ModelCheckpoint(dirpath=str(folder), filename="last", every_n_train_steps=100,
                                                   save_top_k=-1, enable_version_counter=False)],
                        default_root_dir=str(folder))
    started = time.perf_counter()
    trainer.fit(module, loader, ckpt_path=str(last) if last.is_file() else None)
    if trainer.interrupted:
        raise KeyboardInterrupt(f"locator training interrupted; rerun to resume from {last}")
    trainer.save_checkpoint(final)
    log.info("locator: %d steps in %.1f s → %s", steps, time.perf_counter() - started, final)
    return final


def resolve_locator(given: str | None, model_ckpt: str | Path) -> Path | None:
    """The locator ``--crop auto`` uses: ``given`` (a path; ``none``: no locator, S-Net's window search), else
    the one trained beside ``model_ckpt`` (:func:`locator_path`) when it exists, else None. Raises
    FileNotFoundError, with the command that trains one, for a given path that does not exist."""
    if given == "none":
        return None
    path = Path(given) if given else locator_path(model_ckpt)
    if path.is_file():
        return path
    if given:
        raise FileNotFoundError(f"--locator {path} does not exist (train one: python -m psvh.predict.locator "
                                f"--ckpt {model_ckpt})")
    return None


def load_locator(path: str | Path, device: str | torch.device = "cpu") -> nn.Module:
    """The trained locator net at ``path`` (a :func:`train_locator` ``final.ckpt``) in eval mode on ``device``."""
    from omegaconf import OmegaConf

    path = Path(path)
    settings = OmegaConf.load(path.parent / "locator.yaml")
    state = torch.load(path, map_location="cpu", weights_only=False)["state_dict"]
    net = build_locator(settings.snet, {k.removeprefix("net."): v for k, v in state.items() if k.startswith("net.")})
    return net.eval().to(device)


def locate_photo(net: nn.Module, rgb, device: str | torch.device = "cpu", grabcut: bool = True):
    """The object box of the PIL RGB image ``rgb`` by the locator ``net`` (module docstring): a
    :class:`psvh.predict.window_search.Found` (``box`` None where no pixel of the padded photo is above 0.5).
    With ``grabcut``, the second look's box is GrabCut's cut seeded by the net's silhouette there
    (:func:`psvh.predict.grabcut.grabcut_cut`; README: the box), else the silhouette's own; ``alpha`` is that
    cut as the object's alpha matte (None without GrabCut, or where it cut nothing)."""
    from psvh.predict import window_search
    from psvh.predict.grabcut import grabcut_cut

    def probabilities(windows: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            logits = net(window_search.window_images(rgb, windows).to(device))
            return torch.sigmoid(logits.float())[:, 0].cpu().numpy()

    cuts = []

    def sharpen(square: np.ndarray, silhouette: np.ndarray) -> list[int] | None:
        cuts.append(grabcut_cut(rgb, square, silhouette))
        return None if cuts[-1] is None else cuts[-1].box

    found = window_search.search_object_box(*rgb.size, probabilities, scales=(), sharpen=sharpen if grabcut else None)
    if cuts and cuts[-1] is not None and found.box == cuts[-1].box:
        found.alpha = cuts[-1].alpha(*rgb.size)
    return found


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m psvh.predict.locator", description=__doc__.split("\n\n")[0])
    parser.add_argument("--ckpt", type=Path, help="the model (default: the one python -m psvh.predict uses)")
    parser.add_argument("--steps", type=int, default=STEPS)
    parser.add_argument("--batch-size", type=int, default=BATCH_SIZE)
    parser.add_argument("--lr", type=float, default=LR)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--snet", default=SNET, help="the locator's net: a model/snet config entry (default "
                                                     f"{SNET}), or 'model': the model's own S-Net and its weights")
    parser.add_argument("--recolour", type=float, default=RECOLOUR, help="share of training scenes whose object is "
                        f"recoloured to a neutral grey or white material (default {RECOLOUR})")
    parser.add_argument("--out", type=Path, help="the folder to train into (default: <CKPT dir>/locator)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    from psvh.predict.checkpoint import NO_MODEL, default_checkpoint

    ckpt = args.ckpt or default_checkpoint()
    if ckpt is None:
        print(NO_MODEL, file=sys.stderr)
        return 1
    print(train_locator(ckpt, args.steps, args.batch_size, args.lr, args.seed, args.out, args.snet, args.recolour))
    return 0


if __name__ == "__main__":
    sys.exit(main())
