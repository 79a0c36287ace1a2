"""Background pools (psvh.data.backgrounds): test photos are held out from training; procedural backgrounds."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from psvh.data.backgrounds import (PROCEDURAL_KINDS, SKIMAGE_PHOTOS, load_backgrounds, procedural_background,
                                   split_pool)


def test_split_pool_is_disjoint_deterministic_and_covers_the_list():
    names = [f"img{i:03d}.jpg" for i in range(40)]
    train, heldout = split_pool(names[::-1])  # input order does not matter
    assert (train, heldout) == split_pool(names)
    assert not set(train) & set(heldout) and sorted(train + heldout) == names
    assert len(heldout) == 8  # every fifth: 20 %


def test_split_pool_of_the_bundled_photos():
    train, heldout = split_pool(list(SKIMAGE_PHOTOS))
    assert heldout == ["camera", "grass", "rocket"] and len(train) == 11


@pytest.mark.parametrize("n, heldout", [(2, ["b"]), (3, ["c"]), (5, ["c"]), (6, ["c"])])
def test_split_pool_of_small_lists_keeps_both_sides(n, heldout):
    train, held = split_pool(list("abcdef"[:n]))
    assert held == heldout and train and len(train) + len(held) == n


def test_split_pool_of_one_photo_is_an_error():
    with pytest.raises(ValueError, match="at least 2 are needed"):
        split_pool(["only.jpg"])


def test_backgrounds_dir_of_three_images_gives_disjoint_pools(tmp_path):
    for i, name in enumerate(("a.png", "sub/b.jpg", "c.png")):  # colours tell the photos apart
        (tmp_path / name).parent.mkdir(exist_ok=True)
        Image.fromarray(np.full((130, 140, 3), 50 * (i + 1), np.uint8)).save(tmp_path / name)
    colour = lambda images: sorted(int(im[0, 0, 0]) for im in images)  # noqa: E731
    train, heldout = load_backgrounds(tmp_path, pool="train"), load_backgrounds(tmp_path, pool="heldout")
    # sorted relative paths a.png, c.png, sub/b.jpg: index 2 (sub/b.jpg) is held out
    assert colour(train) == [50, 150] and colour(heldout) == [100]
    assert colour(load_backgrounds(tmp_path, pool="train")) == [50, 150]  # deterministic
    assert colour(load_backgrounds(tmp_path)) == [50, 100, 150]


def test_datamodule_blends_train_and_test_images_from_disjoint_pools(tiny_r2n2, tmp_path):
    from psvh.data.datamodule import R2N2DataModule

    for i in range(3):
        Image.fromarray(np.full((140, 140, 3), 50 * (i + 1), np.uint8)).save(tmp_path / f"p{i}.png")
    dm = R2N2DataModule(str(tiny_r2n2), ["car", "chair"], background_prob=1.0, backgrounds_dir=str(tmp_path),
                        test_background="images", num_workers=0, cache_dir=None)
    dm.setup()
    pools = {name: {int(im[0, 0, 0]) for im in dm.datasets[name].backgrounds} for name in ("train", "val", "test")}
    assert pools == {"train": {50, 100}, "val": {150}, "test": {150}}


def test_unknown_pool_is_an_error():
    with pytest.raises(ValueError, match="pool must be one of"):
        load_backgrounds(pool="test")


@pytest.mark.parametrize("kind", PROCEDURAL_KINDS)
def test_procedural_backgrounds_are_deterministic_and_vary(kind):
    images = [procedural_background(64, np.random.default_rng(s), kind) for s in range(4)]
    assert all(im.shape == (64, 64, 3) and im.dtype == np.uint8 for im in images)
    assert np.array_equal(images[0], procedural_background(64, np.random.default_rng(0), kind))
    assert len({im.tobytes() for im in images}) == 4  # another draw, another background
    assert all(im.reshape(-1, 3).std(axis=0).max() > 2 for im in images)  # not one flat colour


def test_procedural_background_draws_every_kind_and_rejects_unknown_ones():
    rng = np.random.default_rng(0)
    assert len({procedural_background(32, rng).tobytes() for _ in range(12)}) == 12
    with pytest.raises(ValueError, match="kind must be one of"):
        procedural_background(32, rng, "plasma")


def test_plain_background_is_one_colour_and_a_function_of_the_draws():
    from psvh.data.backgrounds import plain_background

    for seed in range(10):
        image = plain_background(16, np.random.default_rng(seed))
        assert image.shape == (16, 16, 3) and image.dtype == np.uint8
        assert (image == image[0, 0]).all()
        assert np.array_equal(image, plain_background(16, np.random.default_rng(seed)))
