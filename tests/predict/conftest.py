"""Shared fixtures of the ``psvh.predict`` tests: an untrained finetune checkpoint, its model, image files, an
oracle silhouette."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image


@pytest.fixture(scope="session")
def checkpoint(tmp_path_factory) -> Path:
    """An untrained cpu-preset finetune checkpoint whose R-Net's last bias is +4: V⁺ is non-empty."""
    from omegaconf import OmegaConf

    from psvh.compose import compose_config
    from psvh.model import build_model, load_model

    tmp = tmp_path_factory.mktemp("ckpt")
    cfg = compose_config("+stage=finetune", output_root=tmp)
    torch.manual_seed(0)
    model = build_model(cfg.model, cfg.hull)
    with torch.no_grad():
        model.rnet.out.bias.fill_(4.0)
    path = tmp / "final.ckpt"
    state = {f"model.{k}": v for k, v in model.state_dict().items()}  # as a stage's LightningModule holds it
    torch.save({"state_dict": state,
                "psvh": {"stage": "finetune", "config": OmegaConf.to_container(cfg, resolve=True)}}, path)
    assert load_model(path).model.rnet.out.bias.eq(4.0).all()
    return path


@pytest.fixture(scope="session")
def model(checkpoint):
    from psvh.model import load_model

    return load_model(checkpoint).model


@pytest.fixture
def save_image():
    """``save_image(array, path, mode=None, **save_kwargs) -> path``: an array written as an image file."""

    def save(array: np.ndarray, path: Path, mode: str | None = None, **kw) -> Path:
        (Image.fromarray(array, mode) if mode else Image.fromarray(array)).save(path, **kw)
        return path

    return save


@pytest.fixture
def oracle_silhouettes():
    """``oracle_silhouettes(mask) -> silhouettes_of``: what a perfect S-Net sees of ``mask`` (H, W) bool in each
    window of the search: ``silhouettes_of(windows (M, 4)) -> (M, 128, 128)`` float in [0, 1], the mask cut out and
    resized as the image is (:func:`psvh.predict.window_search.window_images`: bicubic; 0 outside the image)."""
    from psvh.predict.window_search import window_images

    def for_mask(mask: np.ndarray):
        image = Image.fromarray(np.repeat(np.where(mask, 0, 255).astype(np.uint8)[..., None], 3, axis=2))

        def silhouettes_of(windows: np.ndarray) -> np.ndarray:
            return np.clip(1.0 - window_images(image, windows)[:, 0].numpy(), 0.0, 1.0)

        return silhouettes_of

    return for_mask
