"""Training-image augmentation (psvh.data.augment): each op against a hand-computed reference, the draws per
seed, all-off = identity, and in the data module: training images only, targets untouched, stage keys."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from psvh.data.augment import (ImageAugment, add_noise, adjust_brightness, adjust_contrast, adjust_gamma,
                               adjust_saturation, as_augment, augment_enabled, gaussian_blur, hue_matrix,
                               jitter_colour, jpeg_roundtrip, recolour_object, rotate_hue)

SIM_TO_REAL = dict(brightness=0.3, contrast=0.3, saturation=0.5, hue=0.05, gamma=0.3, blur_prob=0.3,
                   noise_std=0.03, jpeg_prob=0.3, procedural_backgrounds=0.5)


def _image(seed: int = 0, size: int = 32) -> np.ndarray:
    """A random float32 (3, size, size) RGB image."""
    return np.random.default_rng(seed).random((3, size, size), dtype=np.float32)


def _luma64(image: np.ndarray) -> np.ndarray:
    x = image.astype(np.float64)
    return 0.299 * x[0] + 0.587 * x[1] + 0.114 * x[2]


# ------------------------------------------------------------------ the ops, one by one
def test_brightness_is_a_pixel_multiply_clipped_at_one():
    image = _image()
    assert np.array_equal(adjust_brightness(image, 0.5), image * np.float32(0.5))
    assert np.array_equal(adjust_brightness(image, 2.0), np.minimum(image * np.float32(2.0), 1.0))
    assert adjust_brightness(image, 0.5).dtype == np.float32


def test_contrast_blends_towards_the_mean_grey():
    image = _image(1)
    mean = _luma64(image).mean()
    np.testing.assert_allclose(adjust_contrast(image, 0.0), np.full(image.shape, mean), atol=1e-6)
    np.testing.assert_allclose(adjust_contrast(image, 0.6), np.clip(0.6 * image + 0.4 * mean, 0, 1), atol=1e-6)
    np.testing.assert_allclose(adjust_contrast(image, 1.0), image, atol=1e-6)


def test_saturation_blends_each_pixel_towards_its_grey():
    image = _image(2)
    luma = _luma64(image)[None]
    np.testing.assert_allclose(adjust_saturation(image, 0.0), np.repeat(luma, 3, axis=0), atol=1e-6)
    np.testing.assert_allclose(adjust_saturation(image, 1.5), np.clip(1.5 * image - 0.5 * luma, 0, 1), atol=1e-6)


def test_hue_third_turn_cycles_red_green_blue_and_keeps_greys():
    image = _image(3)
    # 120° about the grey axis permutes the channels exactly: R' = B, G' = R, B' = G
    np.testing.assert_allclose(rotate_hue(image, 1 / 3), np.roll(image, 1, axis=0), atol=1e-6)
    red = np.zeros((3, 1, 1), np.float32)
    red[0] = 1
    np.testing.assert_allclose(rotate_hue(red, 1 / 3)[:, 0, 0], [0, 1, 0], atol=1e-6)
    greys = np.repeat(np.linspace(0, 1, 7, dtype=np.float32)[None, :, None], 3, axis=0)
    np.testing.assert_allclose(rotate_hue(greys, 0.123), greys, atol=1e-6)
    R = hue_matrix(0.07).astype(np.float64)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)  # a rotation
    np.testing.assert_allclose(rotate_hue(image, 1.0), image, atol=1e-5)


def test_jitter_colour_is_the_four_ops_in_turn_where_nothing_clips():
    image = 0.3 + 0.4 * _image(6)  # mid-range: small factors clip nothing
    b, c, s, h = 1.1, 0.8, 1.2, 0.04
    expected = rotate_hue(adjust_saturation(adjust_contrast(adjust_brightness(image, b), c), s), h)
    assert 0 < expected.min() and expected.max() < 1
    np.testing.assert_allclose(jitter_colour(image, b, c, s, h), expected, atol=2e-6)
    assert np.array_equal(jitter_colour(image), image)
    # and it clips once: white times 1.5 is white, black stays black
    extremes = np.stack([np.ones((2, 2)), np.zeros((2, 2)), np.ones((2, 2))]).astype(np.float32)
    assert jitter_colour(extremes, 1.5).max() == 1 and jitter_colour(extremes, 1.5)[1].max() == 0


def test_gamma_on_known_values():
    values = np.array([0.0, 0.25, 0.5, 1.0], np.float32).reshape(1, 1, 4).repeat(3, axis=0)
    np.testing.assert_allclose(adjust_gamma(values, 0.5)[:, 0], [[0.0, 0.5, math.sqrt(0.5), 1.0]] * 3, atol=1e-6)
    np.testing.assert_allclose(adjust_gamma(values, 2.0)[:, 0], [[0.0, 0.0625, 0.25, 1.0]] * 3, atol=1e-6)


def test_blur_keeps_a_constant_image_and_matches_the_kernel_on_an_impulse():
    constant = np.full((3, 20, 24), 0.37, np.float32)
    np.testing.assert_allclose(gaussian_blur(constant, 1.3), constant, atol=1e-6)
    impulse = np.zeros((3, 21, 21), np.float32)
    impulse[0, 10, 10] = 1.0
    sigma, radius = 1.0, 3  # radius round(3 sigma)
    w = np.array([math.exp(-i * i / (2 * sigma * sigma)) for i in range(-radius, radius + 1)])
    w /= w.sum()
    expected = np.zeros((21, 21))
    expected[10 - radius:11 + radius, 10 - radius:11 + radius] = np.outer(w, w)
    blurred = gaussian_blur(impulse, sigma)
    np.testing.assert_allclose(blurred[0], expected, atol=1e-6)
    assert not blurred[1:].any()  # channels are not mixed


def test_noise_std_measured_over_a_large_image():
    image = np.full((3, 512, 512), 0.5, np.float32)
    noisy = add_noise(image, 0.05, np.random.default_rng(0))
    residual = noisy.astype(np.float64) - 0.5
    assert abs(residual.std() - 0.05) < 0.05 * 0.01 and abs(residual.mean()) < 1e-3
    within = [np.mean(np.abs(residual) < k * 0.05) for k in (1, 2, 3)]  # Gaussian: 68.27 %, 95.45 %, 99.73 %
    np.testing.assert_allclose(within, [0.6827, 0.9545, 0.9973], atol=3e-3)
    assert abs(np.corrcoef(residual[0].ravel(), residual[1].ravel())[0, 1]) < 0.01  # independent per channel
    assert np.array_equal(noisy, add_noise(image, 0.05, np.random.default_rng(0)))


def test_jpeg_changes_pixels_but_keeps_the_mean():
    y, x = np.mgrid[0:64, 0:64] / 64.0
    image = np.stack([0.5 + 0.4 * np.sin(9 * x), 0.5 + 0.4 * np.cos(7 * y), (x + y) / 2]).astype(np.float32)
    image[:, 20:40, 20:40] = np.array([0.9, 0.1, 0.1], np.float32)[:, None, None]  # sharp edges: ringing
    low, high = jpeg_roundtrip(image, 10), jpeg_roundtrip(image, 90)
    assert low.shape == image.shape and low.dtype == np.float32
    assert not np.allclose(low, image, atol=1 / 255)
    assert abs(low.mean() - image.mean()) < 0.01
    assert np.abs(low - image).mean() > np.abs(high - image).mean()  # lower quality, larger error


# ------------------------------------------------------------------ ImageAugment: draws, identity, checks
def test_all_off_is_the_identity_and_draws_nothing():
    off = ImageAugment()
    assert not off.enabled and as_augment(off) is None and as_augment({"_target_": "x"}) is None
    assert not augment_enabled(None) and augment_enabled({"noise_std": 0.01})
    rng = np.random.default_rng(5)
    image = _image()
    assert np.array_equal(off(image, rng), image)
    assert rng.random() == np.random.default_rng(5).random()


def test_parameters_come_from_the_documented_ranges():
    image = _image(4)
    out = ImageAugment(brightness=0.3)(image, np.random.default_rng(7))
    factor = np.random.default_rng(7).uniform(0.7, 1.3)
    np.testing.assert_allclose(out, np.clip(image * np.float32(factor), 0, 1), atol=1e-7)
    out = ImageAugment(gamma=0.4)(image, np.random.default_rng(8))
    np.testing.assert_allclose(out, image ** math.exp(np.random.default_rng(8).uniform(-0.4, 0.4)), atol=1e-6)


def test_same_seed_same_image_other_seed_other_image():
    augment, image = ImageAugment(**{**SIM_TO_REAL, "blur_prob": 1.0, "jpeg_prob": 1.0}), _image(size=64)
    a, b = augment(image, np.random.default_rng(1)), augment(image, np.random.default_rng(1))
    assert np.array_equal(a, b) and not np.array_equal(a, augment(image, np.random.default_rng(2)))
    assert a.dtype == np.float32 and a.min() >= 0 and a.max() <= 1
    assert np.array_equal(image, _image(size=64))  # the input is left as it was


@pytest.mark.parametrize(("field", "value", "match"), [
    ("brightness", -0.1, "brightness must be >= 0"), ("hue", 0.6, r"hue must be in \[0, 0.5\]"),
    ("blur_prob", 1.5, "blur_prob must be a probability"), ("blur_sigma", [2.0, 1.0], "blur_sigma must be"),
    ("jpeg_quality", [50, 100], "jpeg_quality must be"), ("jpeg_quality", 50, r"jpeg_quality must be a \[min, max\]"),
    ("procedural_backgrounds", -1, "procedural_backgrounds must be a probability")])
def test_bad_fields_name_the_setting(field, value, match):
    with pytest.raises(ValueError, match=f"data.augment.{match}"):
        ImageAugment(**{field: value})
    with pytest.raises(ValueError, match="expected a float32 \\(3, H, W\\) RGB image, got float64"):
        ImageAugment(noise_std=0.1)(np.zeros((3, 4, 4)), np.random.default_rng(0))


# ------------------------------------------------------------------ in the data module
def _dm(root, **kwargs):
    from psvh.data.datamodule import R2N2DataModule

    kwargs = {"background_prob": 0.5, "test_background": "images", "crop_shift": 2, **kwargs}
    dm = R2N2DataModule(str(root), ["car", "chair"], num_workers=0, cache_dir=None, batch_size=2, **kwargs)
    dm.setup()
    return dm


def _items(ds) -> list[dict]:
    torch.manual_seed(0)  # training draws also depend on torch.initial_seed()
    return [ds[(1, i)] for i in range(len(ds))]


def _like(ds, **changes):
    """A training dataset as ``ds`` but for ``changes`` (same index, photos, crop shift)."""
    from psvh.data.dataset import R2N2Views

    kwargs = dict(crop_shift=ds.crop_shift, background_prob=ds.background_prob, backgrounds=ds.backgrounds,
                  seed=ds.seed, augment=ds.augment)
    return R2N2Views(ds.index, ds.image_size, **{**kwargs, **changes})


def test_only_training_images_change_and_targets_never(tiny_r2n2):
    plain, augmented = _dm(tiny_r2n2), _dm(tiny_r2n2, augment={**SIM_TO_REAL, "procedural_backgrounds": 1.0})
    for name in ("val", "test"):  # evaluation items are byte-identical with and without it
        assert augmented.datasets[name].augment is None
        for x, y in zip(_items(plain.datasets[name]), _items(augmented.datasets[name])):
            assert all(torch.equal(x[k], y[k]) for k in x)
    train_plain, train_aug = _items(plain.datasets["train"]), _items(augmented.datasets["train"])
    train_off = _items(_like(augmented.datasets["train"], augment=ImageAugment()))
    assert all(torch.equal(x[k], y[k]) for x, y in zip(train_plain, train_off) for k in x)  # all-off: identity
    for x, y in zip(train_plain, train_aug):
        assert not torch.equal(x["image"], y["image"])
        assert all(torch.equal(x[k], y[k]) for k in x if k != "image")  # silhouette, voxels, pose, K, ids
        assert y["image"].dtype == torch.float32 and 0 <= y["image"].min() and y["image"].max() <= 1
    again = _items(_like(augmented.datasets["train"]))
    assert all(torch.equal(x["image"], y["image"]) for x, y in zip(train_aug, again))  # deterministic per seed
    other = _items(_like(augmented.datasets["train"], seed=1))
    assert all(not torch.equal(x["image"], y["image"]) for x, y in zip(train_aug, other))


def test_procedural_backgrounds_fill_only_the_transparent_pixels(tiny_r2n2):
    dm = _dm(tiny_r2n2, background_prob=1.0, crop_shift=0, augment={"procedural_backgrounds": 1.0})
    photos = _dm(tiny_r2n2, background_prob=1.0, crop_shift=0)
    ds, index = dm.datasets["train"], dm.datasets["train"].index
    for i, (x, y) in enumerate(zip(_items(ds), _items(photos.datasets["train"]))):
        m, v = divmod(i, index.views)
        opaque = torch.from_numpy(np.asarray(index.rgba[m, v, 4:132, 4:132, 3]) == 255)
        assert torch.equal(x["image"][:, opaque], y["image"][:, opaque])
        assert not torch.equal(x["image"][:, ~opaque], y["image"][:, ~opaque])


def test_an_enabled_augment_on_evaluation_items_is_an_error(tiny_r2n2):
    from psvh.data.dataset import R2N2Views

    index = _dm(tiny_r2n2, background_prob=0.0, test_background="clean").datasets["test"].index
    with pytest.raises(ValueError, match="augmentation is for training items only"):
        R2N2Views(index, deterministic=True, augment={"noise_std": 0.01})
    assert R2N2Views(index, deterministic=True, augment=ImageAugment()).augment is None


def test_stage_keys_change_only_when_augmentation_is_on(compose_psvh):
    from hydra.utils import instantiate
    from omegaconf import open_dict

    from psvh.stage_keys import stage_key

    stages = ("coarse", "refine", "finetune")
    base = compose_psvh("+stage=finetune")
    without = compose_psvh("+stage=finetune")
    with open_dict(without):
        del without.data["augment"]  # the data config before augmentation existed
    assert [stage_key(base, s) for s in stages] == [stage_key(without, s) for s in stages]
    for on in ("experiment=augment", "data.augment.jpeg_prob=0.1", "data.augment.procedural_backgrounds=0.2"):
        cfg = compose_psvh("+stage=finetune", on)
        assert all(stage_key(cfg, s) != stage_key(base, s) for s in stages), on
    cfg = compose_psvh("+stage=finetune", "experiment=augment")
    assert instantiate(cfg.data.augment).enabled and not instantiate(base.data.augment).enabled
    with open_dict(cfg), open_dict(base):  # the experiment overrides the augmentation only
        del cfg.data["augment"], base.data["augment"]
    assert cfg == base


# ------------------------------------------------------------------ before the blend: object recolouring


def test_recolour_object_maps_the_luma_onto_a_grey_range_and_drops_the_hue():
    """A pure red, green and blue patch of one luma each: after recolouring every pixel is within the tint and
    the kept share of its own colour of (lo + (hi − lo) · luma); the saturation falls at least by half."""
    rgb = np.zeros((3, 4, 3), np.float32)
    for i in range(3):
        rgb[i, :, i] = 1.0
    luma = (rgb @ np.array([0.299, 0.587, 0.114])).astype(np.float32)
    for seed in range(20):
        out = recolour_object(rgb, np.random.default_rng(seed))
        assert out.shape == rgb.shape and out.dtype == np.float32 and 0 <= out.min() and out.max() <= 1
        assert np.array_equal(out, recolour_object(rgb, np.random.default_rng(seed)))  # a function of the draws
        # replay the documented draws: range, tint, share kept
        rng = np.random.default_rng(seed)
        lo, hi = (rng.uniform(0.5, 0.85), 1.0) if rng.random() < 0.5 else np.sort(rng.uniform(0, 1, 2))
        tint = 1.0 + rng.uniform(-0.08, 0.08, 3)
        keep = 0.5 * rng.uniform(0, 1)
        neutral = np.clip((lo + (hi - lo) * luma)[..., None] * tint, 0, 1)
        np.testing.assert_allclose(out, neutral * (1 - keep) + rgb * keep, atol=1e-6)
        spread_in, spread_out = np.ptp(rgb, axis=-1), np.ptp(out, axis=-1)
        assert np.all(spread_out <= 0.5 * spread_in + 0.17 + 1e-6)  # keep ≤ 1/2, tint ±8 % of ≤ 1


def test_object_recolour_changes_only_the_opaque_pixels(tiny_r2n2):
    """On white, recolouring every object changes the object's pixels and leaves every transparent one white."""
    plain = _dm(tiny_r2n2, background_prob=0.0, crop_shift=0)
    recoloured = _dm(tiny_r2n2, background_prob=0.0, crop_shift=0, augment={"object_recolour": 1.0})
    index = plain.datasets["train"].index
    changed = 0
    for i, (x, y) in enumerate(zip(_items(plain.datasets["train"]), _items(recoloured.datasets["train"]))):
        m, v = divmod(i, index.views)
        clear = torch.from_numpy(np.asarray(index.rgba[m, v, 4:132, 4:132, 3]) == 0)
        assert torch.equal(y["image"][:, clear], torch.ones_like(y["image"][:, clear]))
        changed += int(not torch.equal(x["image"][:, ~clear], y["image"][:, ~clear]))
        assert all(torch.equal(x[k], y[k]) for k in x if k != "image")
    assert changed == len(index) * index.views


def test_plain_backgrounds_are_one_colour_behind_the_object(tiny_r2n2):
    dm = _dm(tiny_r2n2, background_prob=1.0, crop_shift=0, augment={"plain_backgrounds": 1.0})
    ds, index = dm.datasets["train"], dm.datasets["train"].index
    for i, x in enumerate(_items(ds)):
        m, v = divmod(i, index.views)
        clear = torch.from_numpy(np.asarray(index.rgba[m, v, 4:132, 4:132, 3]) == 0)
        background = x["image"][:, clear]
        assert torch.equal(background, background[:, :1].expand_as(background))


def test_stage_keys_leave_the_later_fields_out_at_their_default(compose_psvh):
    """experiment=augment's checkpoints were trained before plain_backgrounds and object_recolour existed:
    their keys stay; setting either changes every stage's key."""
    from omegaconf import open_dict

    from psvh.stage_keys import stage_key

    stages = ("coarse", "refine", "finetune")
    cfg = compose_psvh("+stage=finetune", "experiment=augment")
    before = compose_psvh("+stage=finetune", "experiment=augment")
    with open_dict(before):
        del before.data.augment["plain_backgrounds"], before.data.augment["object_recolour"]
    assert [stage_key(cfg, s) for s in stages] == [stage_key(before, s) for s in stages]
    for on in ("data.augment.plain_backgrounds=0.3", "data.augment.object_recolour=0.5"):
        other = compose_psvh("+stage=finetune", "experiment=augment", on)
        assert all(stage_key(other, s) != stage_key(cfg, s) for s in stages), on
