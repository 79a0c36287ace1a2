"""``psvh.predict.locator``: the automatic crop with an object locator finds a small, off-centre object within
4 px (with a locator that sees perfectly), and a locator trains, saves, resumes and loads."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from torch import nn

from psvh.predict.locator import build_locator, load_locator, locate_photo, locator_path, train_locator
from psvh.stages.locate import locator_loss


class DarkIsObject(nn.Module):
    """An oracle locator for photos of a black object on white: logits of 'the pixel is dark'."""

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return (0.5 - image.mean(dim=1, keepdim=True)) * 40.0


def photo_with(box, size=(400, 300)) -> Image.Image:
    canvas = np.full((size[1], size[0], 3), 255, np.uint8)
    canvas[box[1]:box[3], box[0]:box[2]] = 0
    return Image.fromarray(canvas)


@pytest.mark.parametrize("box", [[12, 20, 70, 95], [300, 200, 390, 290], [150, 40, 260, 120]])
def test_oracle_locator_box_within_4px_of_the_object(box):
    found = locate_photo(DarkIsObject(), photo_with(box))
    assert found.box is not None and found.windows == 2                # the padded photo, then the margin square
    assert max(abs(a - b) for a, b in zip(found.box, box)) <= 4


def test_nothing_found_on_an_empty_photo():
    assert locate_photo(DarkIsObject(), Image.new("RGB", (200, 120), (255, 255, 255))).box is None


def test_crop_photos_with_a_locator_crops_around_its_box(model):
    from psvh.predict.images import Photo
    from psvh.predict.reconstruct import crop_photos

    box = [250, 30, 330, 110]
    photo = Photo(path=Path("photo.png"), rgb=photo_with(box), alpha=None)
    (prep,) = crop_photos(model, [photo], crop="auto", locator=DarkIsObject())
    assert prep.crop_method == "locator"
    assert max(abs(a - b) for a, b in zip(prep.object_box, box)) <= 4


def test_locator_loss_by_hand():
    logits, target = torch.zeros(1, 1, 4, 4), torch.zeros(1, 1, 4, 4)
    target[..., :2, :2] = 1                                           # 4 of 16 pixels
    # BCE at p = ½ is ln 2 everywhere; Dice: overlap 4·½ = 2, Σp = 8, Σt = 4 → 1 − (2·2 + 1)/(8 + 4 + 1)
    assert math.isclose(float(locator_loss(logits, target)), math.log(2) + 1 - 5 / 13, rel_tol=1e-6)
    sure = torch.where(target > 0, 20.0, -20.0)
    assert float(locator_loss(sure, target)) < 1e-3


def test_train_save_reuse_and_load(tmp_path, tiny_overrides, compose_psvh):
    from omegaconf import OmegaConf

    from psvh.model import build_model

    cfg = compose_psvh("+stage=finetune", *tiny_overrides, output_root=tmp_path)
    model = build_model(cfg.model, cfg.hull)
    ckpt = tmp_path / "finetune-x" / "final.ckpt"
    ckpt.parent.mkdir()
    torch.save({"state_dict": {f"model.{k}": v for k, v in model.state_dict().items()},
                "psvh": {"stage": "finetune", "config": OmegaConf.to_container(cfg, resolve=True)}}, ckpt)
    with pytest.raises(ValueError, match="recolour"):                 # refused before anything is written
        train_locator(ckpt, steps=2, batch_size=2, snet="model", recolour=1.5)
    assert not locator_path(ckpt).parent.exists()
    final = train_locator(ckpt, steps=2, batch_size=2, snet="model")
    assert final == locator_path(ckpt) == tmp_path / "finetune-x" / "locator" / "final.ckpt"
    settings = OmegaConf.load(final.parent / "locator.yaml")
    assert settings.steps == 2 and settings.model_ckpt == str(ckpt.resolve()) and settings.train_views[0] == 2
    assert settings.start == "the model's S-Net"
    mtime = final.stat().st_mtime_ns
    again = train_locator(ckpt, steps=2, batch_size=2, snet="model")
    assert again == final and final.stat().st_mtime_ns == mtime                                      # reused
    net = load_locator(final)
    assert not net.training and net(torch.rand(1, 3, 128, 128)).shape == (1, 1, 128, 128)
    # started from the model's S-Net: 2 Adam steps at lr 1e-3 move no weight by more than ~2e-3, where a fresh
    # initialisation would differ everywhere
    trained = dict(net.named_parameters())
    assert all((p - trained[n]).abs().max() < 0.01 for n, p in model.snet.named_parameters())

    # the default net, from the model/snet group: its own architecture, from a random start, restored from its
    # settings
    deep = train_locator(ckpt, steps=1, batch_size=2, out=tmp_path / "deep")
    settings = OmegaConf.load(deep.parent / "locator.yaml")
    assert settings.start == "random" and settings.snet.encoder.stem_channels == 32
    size = lambda module: sum(p.numel() for p in module.parameters())    # noqa: E731
    assert size(load_locator(deep)) == size(build_locator(settings.snet)) > size(net)
    with pytest.raises(FileNotFoundError, match="cpu_deep"):
        train_locator(ckpt, steps=1, batch_size=2, out=tmp_path / "nope", snet="no_such_net")


def test_resolve_locator_given_beside_the_model_or_none(tmp_path):
    from psvh.predict.locator import resolve_locator

    ckpt = tmp_path / "finetune-x" / "final.ckpt"
    assert resolve_locator(None, ckpt) is None                          # none trained: S-Net's search
    beside = locator_path(ckpt)
    beside.parent.mkdir(parents=True)
    beside.touch()
    assert resolve_locator(None, ckpt) == beside and resolve_locator("none", ckpt) is None
    other = tmp_path / "other.ckpt"
    with pytest.raises(FileNotFoundError, match="python -m psvh.predict.locator"):
        resolve_locator(str(other), ckpt)
    other.touch()
    assert resolve_locator(str(other), ckpt) == other


def test_the_automatic_crop_mattes_the_photo_on_white(model):
    """A dark object on a light textured photo, found by the oracle locator: with the matte at 1 the network
    input is white wherever the object is not (GrabCut's cut becomes the photo's alpha), and the object keeps its
    colour; at the default fade (0.5) the texture is there halfway to white; ``matte=0`` keeps the texture as it
    is; the pose record says which; a fade outside [0, 1] is refused."""
    from psvh.predict.images import MATTE_FADE, Photo
    from psvh.predict.reconstruct import crop_photos
    from psvh.predict.writers import pose_record
    from psvh.predict.prediction import Prediction

    box = [250, 60, 330, 140]
    rng = np.random.default_rng(0)
    canvas = rng.integers(170, 256, (300, 400, 3)).astype(np.uint8)     # light noise: never "dark"
    canvas[box[1]:box[3], box[0]:box[2]] = 0
    photo = Photo(path=Path("photo.png"), rgb=Image.fromarray(canvas), alpha=None)
    matted, plain = (crop_photos(model, [photo], crop="auto", locator=DarkIsObject(), matte=m)[0]
                     for m in (1.0, 0.0))
    faded = crop_photos(model, [photo], crop="auto", locator=DarkIsObject())[0]
    assert matted.matte == 1.0 and plain.matte == 0.0 and faded.matte == MATTE_FADE == 0.5
    assert matted.crop_box == plain.crop_box == faded.crop_box
    x0, y0, x1, y1 = matted.crop_box
    scale = 128 / (x1 - x0)
    inner = [round((v - o) * scale) for v, o in zip(box, (x0, y0, x0, y0))]       # the object on the 128² input
    outside = np.ones((128, 128), bool)
    outside[max(0, inner[1] - 2):inner[3] + 2, max(0, inner[0] - 2):inner[2] + 2] = False
    image, noisy = matted.image.numpy(), plain.image.numpy()
    assert (image[:, outside] == 1.0).all()                            # white off the object
    assert noisy[:, outside].std() > 0.05                              # the texture, without the matte
    assert image[:, inner[1] + 2:inner[3] - 2, inner[0] + 2:inner[2] - 2].max() < 0.05   # the object as it is
    half = faded.image.numpy()[:, outside]                             # halfway (within 8-bit rounding twice)
    np.testing.assert_allclose(half, (noisy[:, outside] + 1.0) / 2, atol=1.5 / 255)
    assert faded.image.numpy()[:, inner[1] + 2:inner[3] - 2, inner[0] + 2:inner[2] - 2].max() < 0.05
    with pytest.raises(ValueError, match="fade"):
        crop_photos(model, [photo], crop="auto", locator=DarkIsObject(), matte=2.0)
    record = pose_record(Prediction(Path("photo.png"), matted, np.zeros((4, 4, 4), np.float32),
                                    np.zeros((128, 128), np.float32), np.zeros(6, np.float32), np.eye(3), np.zeros(3)),
                         0.4)
    assert record["matte"] == 1.0 and record["crop_method"] == "locator"
    np.testing.assert_array_equal(matted.preview, plain.preview)       # the recording shows the photo as given
