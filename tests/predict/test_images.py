"""``psvh.predict.images``: compositing, grey and palette images, the training K, crops, focal, bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from psvh.predict.images import ImageError, expand_inputs, load_image, square_box, training_intrinsics

TRAIN_F = 35.0 / 32.0 * 137.0  # 149.84375 px on the 128² input


def test_rgba_composited_on_white(tmp_path, save_image):
    rgba = np.zeros((128, 128, 4), np.uint8)
    rgba[..., 0] = 255                      # red everywhere, alpha 0: must become white
    rgba[:64, :, :] = (0, 0, 255, 255)      # opaque blue top half
    rgba[64:, :8, :] = (0, 0, 0, 128)       # half-transparent black: 50 % grey on white
    prep = load_image(save_image(rgba, tmp_path / "a.png"))
    img = prep.image.numpy()
    assert img.shape == (3, 128, 128)
    np.testing.assert_allclose(img[:, 100, 100], [1, 1, 1])
    np.testing.assert_allclose(img[:, 10, 10], [0, 0, 1])
    np.testing.assert_allclose(img[:, 100, 2], 127 / 255, atol=1 / 255)


def test_grayscale_and_palette_become_rgb(tmp_path, save_image):
    grey = np.tile(np.arange(128, dtype=np.uint8)[None], (128, 1))
    img = load_image(save_image(grey, tmp_path / "g.png")).image.numpy()
    assert img.shape == (3, 128, 128)
    np.testing.assert_array_equal(img[0], img[1])
    np.testing.assert_array_equal(img[0], img[2])
    np.testing.assert_allclose(img[0, 5, 77], 77 / 255)
    wide = (grey.astype(np.uint16) * 257)
    img16 = load_image(save_image(wide, tmp_path / "g16.png")).image.numpy()
    np.testing.assert_allclose(img16[1, 5, 77], 77 / 255, atol=1 / 255)
    pal = Image.fromarray(np.full((128, 128, 3), (10, 200, 30), np.uint8)).convert("P", palette=Image.ADAPTIVE)
    pal.save(tmp_path / "p.png")
    np.testing.assert_allclose(load_image(tmp_path / "p.png").image[:, 3, 3].numpy(), [10 / 255, 200 / 255, 30 / 255],
                               atol=2 / 255)


def test_default_intrinsics_are_the_training_camera():
    K = training_intrinsics()
    np.testing.assert_allclose(K.numpy(), [[TRAIN_F, 0, 64.5], [0, TRAIN_F, 64.5], [0, 0, 1]])


def test_centre_crop_resize_and_focal(tmp_path, save_image):
    """256×200: crop the centred 200² (x0 = 28), resize ×0.64; with --focal 300: f = 192, c = (64, 64)."""
    rgb = np.full((200, 256, 3), 255, np.uint8)
    rgb[:, :28] = 0                          # cropped away on both sides
    rgb[:, 228:] = 0
    path = save_image(rgb, tmp_path / "wide.png")
    prep = load_image(path)
    assert prep.image.shape == (3, 128, 128) and prep.crop_box == [28, 0, 228, 200] and prep.size == (256, 200)
    assert prep.image.min() > 0.99
    np.testing.assert_allclose(prep.K.numpy(), training_intrinsics().numpy())  # same field of view
    K = load_image(path, focal=300.0).K.numpy()
    # by hand: cx = 256/2 − 28 = 100, cy = 100; ×128/200 = 0.64
    np.testing.assert_allclose(K, [[192.0, 0, 64.0], [0, 192.0, 64.0], [0, 0, 1]], rtol=1e-6)


def test_bbox_crop_padded_white(tmp_path, save_image):
    rgb = np.full((200, 300, 3), 90, np.uint8)        # grey outside the box
    rgb[40:90, 50:150] = (255, 0, 0)                  # box 100 wide × 50 high
    path = save_image(rgb, tmp_path / "box.png")
    prep = load_image(path, bbox=(50, 40, 150, 90), focal=500.0)
    assert prep.crop_box == [50, 15, 150, 115] and prep.bbox == [50, 40, 150, 90]
    img = prep.image.numpy()
    np.testing.assert_allclose(img[:, 2, 64], [1, 1, 1])        # padding: white, not the grey around the box
    np.testing.assert_allclose(img[:, 125, 64], [1, 1, 1])
    np.testing.assert_allclose(img[:, 64, 64], [1, 0, 0], atol=1e-6)
    # cx = 150 − 50 = 100, cy = 100 − 15 = 85; ×1.28
    np.testing.assert_allclose(prep.K.numpy(), [[640, 0, 128], [0, 640, 108.8], [0, 0, 1]], rtol=1e-6)
    with pytest.raises(ImageError, match=r"box.png: --bbox 10 10 5 20 is empty"):
        load_image(path, bbox=(10, 10, 5, 20))
    with pytest.raises(ImageError, match="outside the 300×200 image"):
        load_image(path, bbox=(400, 0, 500, 50))


def test_square_box_centres_and_pads():
    assert square_box(256, 200, None) == (28, 0, 200)
    assert square_box(90, 140, None) == (0, 25, 90)
    assert square_box(300, 200, (50, 40, 150, 90)) == (50, 15, 100)   # 100 × 50 → 100², 25 px each side


@pytest.mark.parametrize("content", [b"not a png", b""])
def test_unreadable_file_names_it(tmp_path, content):
    bad = tmp_path / "bad.png"
    bad.write_bytes(content)
    with pytest.raises(ImageError, match=r"bad\.png: cannot read image"):
        load_image(bad)
    with pytest.raises(ImageError, match=r"missing\.png: cannot read image \(no such file\)"):
        load_image(tmp_path / "missing.png")


def test_expand_inputs_lists_images_of_folders_sorted(tmp_path):
    for name in ("b.PNG", "a.jpg", "c.jpeg", "notes.txt"):
        (tmp_path / name).write_bytes(b"")
    (tmp_path / "sub.png").mkdir()                     # a folder named like an image is not one
    given = Path("x/given.gif")  # a file is kept as given, whatever its suffix
    assert expand_inputs([str(tmp_path), str(given)]) == [tmp_path / "a.jpg", tmp_path / "b.PNG",
                                                                   tmp_path / "c.jpeg", given]


def test_matte_on_white_blends_by_alpha():
    """Opaque pixels keep their colour, transparent ones become white, half-transparent ones lie halfway (to
    within rounding, as PIL composites); the matte's shape must be the image's."""
    from psvh.predict.images import matte_on_white

    rgb = Image.fromarray(np.full((2, 3, 3), (10, 100, 200), np.uint8))
    alpha = np.array([[255, 0, 128], [255, 255, 0]], np.uint8)
    out = np.asarray(matte_on_white(rgb, alpha)).astype(int)
    np.testing.assert_array_equal(out[0, 0], (10, 100, 200))
    np.testing.assert_array_equal(out[0, 1], (255, 255, 255))
    expected = [c * 128 / 255 + 255 * 127 / 255 for c in (10, 100, 200)]  # 128/255 of the colour, the rest white
    np.testing.assert_allclose(out[0, 2], expected, atol=1)
    with pytest.raises(ValueError, match="alpha must be"):
        matte_on_white(rgb, alpha.T)


def test_matte_fade_takes_the_background_part_of_the_way_to_white():
    """fade f: the background (alpha 0) goes f of the way to white, the object (alpha 255) keeps its colour, a
    half-transparent edge lies between (its (1 − a) share faded by f); f 0 returns the image, f 1 is the plain
    composite; a fade outside [0, 1] is refused."""
    from psvh.predict.images import matte_on_white

    colour = np.array((10, 100, 200))
    rgb = Image.fromarray(np.full((1, 3, 3), colour, np.uint8))
    alpha = np.array([[0, 255, 128]], np.uint8)
    for fade in (0.0, 0.25, 0.5, 1.0):
        out = np.asarray(matte_on_white(rgb, alpha, fade)).astype(float)
        np.testing.assert_allclose(out[0, 0], colour + fade * (255 - colour), atol=1.5)
        np.testing.assert_array_equal(out[0, 1], colour)
        a = 128 / 255
        np.testing.assert_allclose(out[0, 2], colour + (1 - a) * fade * (255 - colour), atol=1.5)
    np.testing.assert_array_equal(np.asarray(matte_on_white(rgb, alpha, 0.0)), np.asarray(rgb))
    with pytest.raises(ValueError, match="fade"):
        matte_on_white(rgb, alpha, 1.5)
