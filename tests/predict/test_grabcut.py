"""``psvh.predict.grabcut``: a blurred, too-big or too-small silhouette seeds a cut whose box is the object's,
against objects drawn by hand on textured backgrounds; the box maps back to original pixels; the edge cases."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image
from scipy import ndimage

from psvh.predict.grabcut import grabcut_cut, grabcut_mask
from psvh.predict.window_search import search_object_box


def textured(height: int, width: int, seed: int = 0) -> np.ndarray:
    """(H, W, 3) uint8 grey-green noise blurred to a grass-like texture."""
    rng = np.random.default_rng(seed)
    grey = ndimage.gaussian_filter(rng.uniform(0, 255, (height, width)), 1.0)
    return np.clip(np.stack([grey * 0.8, grey, grey * 0.7], axis=-1), 0, 255).astype(np.uint8)


def chair_mask(height: int, width: int, box) -> np.ndarray:
    """(H, W) bool: a seat, a back and four 2-px legs filling ``box`` [x0, y0, x1, y1] exactly."""
    x0, y0, x1, y1 = box
    mask = np.zeros((height, width), bool)
    seat = y0 + (y1 - y0) // 2
    mask[y0:seat, x0 + 4:x1 - 4] = True                                # back
    mask[seat:seat + 6, x0:x1] = True                                  # seat
    for x in (x0, x0 + 6, x1 - 8, x1 - 2):
        mask[seat + 6:y1, x:x + 2] = True                              # thin legs, as the net's blur loses them
    return mask


def car_mask(height: int, width: int, box) -> np.ndarray:
    """(H, W) bool: a body and a cabin filling ``box`` exactly."""
    x0, y0, x1, y1 = box
    mask = np.zeros((height, width), bool)
    mask[y0 + (y1 - y0) // 3:y1, x0:x1] = True
    mask[y0:y1, x0 + (x1 - x0) // 4:x1 - (x1 - x0) // 3] = True
    return mask


def blurred(mask: np.ndarray, sigma: float, grow: int = 0) -> np.ndarray:
    """A locator-like silhouette: the mask grown (or shrunk, grow < 0) by |grow| px, then Gaussian-blurred."""
    if grow > 0:
        mask = ndimage.binary_dilation(mask, iterations=grow)
    elif grow < 0:
        mask = ndimage.binary_erosion(mask, iterations=-grow)
    return ndimage.gaussian_filter(mask.astype(np.float32), sigma)


def seed_box(probs: np.ndarray) -> list[int]:
    ys, xs = np.nonzero(probs > 0.5)
    return [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1]


@pytest.mark.parametrize("shape, grow", [(chair_mask, 3), (car_mask, -4)])
def test_the_cut_puts_the_box_on_the_objects_edges(shape, grow):
    """A silhouette too big (background bled in, legs blurred) or too small (edges faded) → the box of the cut
    is within 1 px of the object's where the seed's was 3 px or more off."""
    box = [40, 30, 100, 110]
    mask = shape(128, 128, box)
    rgb = textured(128, 128)
    rgb[mask] = (200, 60, 50)                                          # a flat-coloured object, as rendered
    probs = blurred(mask, 3.0, grow)
    before = max(abs(a - b) for a, b in zip(seed_box(probs), box))
    cut = grabcut_mask(rgb, probs)
    ys, xs = np.nonzero(cut)
    after = max(abs(a - b) for a, b in zip([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], box))
    assert before >= 3 and after <= 1, (before, after)
    assert (cut & mask).sum() / (cut | mask).sum() > 0.9


def test_a_cut_does_not_depend_on_the_cuts_before_it():
    """OpenCV's k-means start draws from a global RNG; each cut seeds it, so the same input gives the same cut
    however many cuts came before (a photo's box must not depend on its batch). Without the seeding, this input
    (noise, every pixel a probable label) gives a different cut on about every other call."""
    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)
    probs = np.where(rng.uniform(size=(64, 64)) > 0.5, 0.75, 0.25).astype(np.float32)
    first = grabcut_mask(rgb, probs, iterations=1)
    for _ in range(6):
        np.testing.assert_array_equal(grabcut_mask(rgb, probs, iterations=1), first)


def test_nothing_to_seed_gives_no_object():
    assert not grabcut_mask(textured(32, 32), np.zeros((32, 32), np.float32)).any()
    all_object = np.ones((32, 32), np.float32)
    assert grabcut_mask(textured(32, 32), all_object).all()             # no background colours: the seed itself


def test_shapes_are_checked():
    with pytest.raises(ValueError, match="same size"):
        grabcut_mask(textured(32, 32), np.zeros((16, 16), np.float32))


def test_the_box_is_in_original_pixels_and_clipped_to_the_photo():
    """A 400 × 300 photo, the object near its right edge, the square half outside the photo (white there), the
    net's silhouette given on the 128² input of that square: the box comes back in the photo's pixels."""
    box = [300, 150, 380, 240]
    photo = textured(300, 400, seed=1)
    mask = chair_mask(300, 400, box)
    photo[mask] = (40, 60, 200)
    square = [260, 100, 460, 300]                                      # 200 px; 60 px of it right of the photo
    window = np.zeros((200, 200), bool)
    window[:, :140] = mask[100:300, 260:400]
    probs = np.asarray(Image.fromarray(blurred(window, 4.0, 3)).resize((128, 128), Image.Resampling.BILINEAR))
    found = grabcut_cut(Image.fromarray(photo), square, probs).box
    assert max(abs(a - b) for a, b in zip(found, box)) <= 2, found
    assert grabcut_cut(Image.fromarray(photo), square, np.zeros((128, 128), np.float32)) is None


def test_search_object_box_keeps_what_sharpen_returns():
    """The second look's box is ``sharpen``'s where it returns one, the silhouette's where it returns None."""
    def silhouettes_of(windows):
        out = np.zeros((len(windows), 128, 128), np.float32)
        out[:, 40:80, 50:90] = 1.0
        return out

    plain = search_object_box(400, 300, silhouettes_of, scales=())
    seen = []
    sharpened = search_object_box(400, 300, silhouettes_of, scales=(),
                                  sharpen=lambda square, silhouette: seen.append((square, silhouette)) or [1, 2, 3, 4])
    assert sharpened.box == [1, 2, 3, 4] and len(seen) == 1
    assert seen[0][1].shape == (128, 128) and seen[0][0].shape == (4,)
    assert search_object_box(400, 300, silhouettes_of, scales=(), sharpen=lambda *_: None).box == plain.box


def test_the_cuts_alpha_is_the_object_in_original_pixels():
    """The cut of a square half outside the photo, as an alpha matte of the whole photo: opaque on the object
    (IoU > 0.9 with its mask at the photo's own resolution), transparent outside the square and off the object."""
    box = [300, 150, 380, 240]
    photo = textured(300, 400, seed=1)
    mask = car_mask(300, 400, box)
    photo[mask] = (40, 60, 200)
    square = [260, 100, 460, 300]
    window = np.zeros((200, 200), bool)
    window[:, :140] = mask[100:300, 260:400]
    probs = np.asarray(Image.fromarray(blurred(window, 4.0, 3)).resize((128, 128), Image.Resampling.BILINEAR))
    cut = grabcut_cut(Image.fromarray(photo), square, probs)
    assert cut is not None and cut.square == square and cut.mask.shape == (256, 256)
    alpha = cut.alpha(400, 300)
    assert alpha.shape == (300, 400) and alpha.dtype == np.uint8
    opaque = alpha > 127
    assert (opaque & mask).sum() / (opaque | mask).sum() > 0.9
    assert not alpha[:, :260].any() and not alpha[:100].any()          # nothing outside the square
    edge = (alpha > 0) & (alpha < 255)                                 # anti-aliased: a band one or two px wide
    assert 0 < edge.sum() < 0.5 * mask.sum()
