"""``psvh.predict.paste``: the crop benchmark's photos hold a small, off-centre object where the box says."""

from __future__ import annotations

import numpy as np

from psvh.data.scenes import cover
from psvh.predict.paste import paste_centred, paste_view


def test_paste_view_is_small_off_centre_and_where_it_says():
    rng = np.random.default_rng(3)
    rgba = np.zeros((137, 137, 4), np.uint8)
    rgba[30:110, 40:90] = (250, 20, 20, 255)                          # an 50 × 80 object
    background = np.full((300, 400, 3), 90, np.uint8)
    for _ in range(5):
        photo, box = paste_view(rgba, background, rng)
        w, h = box[2] - box[0], box[3] - box[1]
        assert w * h <= 0.25 * 400 * 300 and max(w, h) >= 0.6 * np.sqrt(0.25 * 400 * 300) - 2
        centre = ((box[0] + box[2]) / 2 - 200, (box[1] + box[3]) / 2 - 150)
        assert abs(centre[0]) > 40 and abs(centre[1]) > 20                  # off-centre on both axes
        red = (photo[..., 0] > 200) & (photo[..., 1] < 60)
        ys, xs = np.nonzero(red)
        assert abs(xs.min() - box[0]) <= 1 and abs(xs.max() + 1 - box[2]) <= 1 and abs(ys.min() - box[1]) <= 1


def test_cover_fills_the_frame():
    assert cover(np.zeros((100, 50, 3), np.uint8), 200, 150, np.random.default_rng(0)).shape == (150, 200, 3)


def test_paste_centred_keeps_the_view_and_the_background_under_the_square():
    """The rendering's centred 128² over the background's pixels under the square, white outside the photo."""
    rgba = np.zeros((137, 137, 4), np.uint8)
    rgba[30:110, 40:90] = (250, 20, 20, 255)                          # opaque object, at the view's pixels − 4
    background = np.zeros((300, 400, 3), np.uint8)
    background[:, 200:] = (0, 0, 200)                                 # right half blue
    reference = paste_centred(rgba, background, [136, -64, 392, 192])  # 256² square: x 136..392, y −64..192
    assert reference.shape == (128, 128, 3)
    np.testing.assert_array_equal(reference[26:106, 36:86], np.broadcast_to((250, 20, 20), (80, 50, 3)))
    assert (reference[40:, 5] == 0).all() and (reference[40:, 120] == (0, 0, 200)).all()  # x 146: dark; x 376: blue
    assert (reference[:30, 5] == 255).all()                           # y < 0 is outside the photo: white
