"""``psvh.predict.window_search``: the windows by hand and their coverage, their inputs as ``prepare`` makes
them, the score's preferences and its formula on crisp silhouettes, the search's refinement and its empty case.
(The search with an oracle silhouette on pasted objects: ``test_autocrop.py``.)"""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from psvh.predict import window_search
from psvh.data.r2n2 import R2N2_FILL
from psvh.predict.autocrop import margin_squares
from psvh.predict.images import Photo, prepare
from psvh.predict.window_search import (FILL_SIGMA, grid_positions, search_object_box, search_windows,
                                        window_images, window_scores)


def square_silhouette(side: int, centre: tuple[float, float] = (64, 64), size: int = 128) -> np.ndarray:
    """(size, size) float: 1 inside the ``side``-px square centred at ``centre`` (x, y), 0 elsewhere (cut by the
    edges where it reaches beyond them)."""
    out = np.zeros((size, size), np.float32)
    x0, y0 = round(centre[0] - side / 2), round(centre[1] - side / 2)
    out[max(y0, 0):max(y0 + side, 0), max(x0, 0):max(x0 + side, 0)] = 1.0
    return out


# ------------------------------------------------------------------------------------------------------ windows
def test_grid_positions_by_hand():
    assert grid_positions(40, 20).tolist() == [0, 20, 40]
    assert grid_positions(190, 70).tolist() == [0, 63, 127, 190]      # 190 / 70 → 3 steps of 63.3
    assert grid_positions(0, 10).tolist() == [0] and grid_positions(-5, 10).tolist() == [0]


def test_search_windows_by_hand():
    """100 × 60, scales 1 and ½, stride ⅓: the padded square; side 60 at x 0, 20, 40; side 30 at x 0, 10 … 70 and
    y 0, 10, 20, 30."""
    windows = search_windows(100, 60, scales=(1.0, 0.5), stride=1 / 3)
    assert windows.dtype == np.int64 and windows.shape == (1 + 3 + 8 * 4, 4)
    assert windows[0].tolist() == [0, -20, 100, 80]
    assert windows[1:4].tolist() == [[0, 0, 60, 60], [20, 0, 80, 60], [40, 0, 100, 60]]
    assert windows[4:6].tolist() == [[0, 0, 30, 30], [10, 0, 40, 30]] and windows[-1].tolist() == [70, 30, 100, 60]
    assert len(search_windows(400, 300)) == 1 + 2 * 1 + 4 * 3 + 6 * 4 + 10 * 7   # the defaults: sides 300 … 105


@pytest.mark.parametrize("size", [(400, 300), (240, 480), (137, 137), (50, 20)])
def test_windows_of_every_size_cover_the_image_at_their_stride(size):
    width, height = size
    windows = search_windows(width, height)
    for side in set((windows[1:, 2] - windows[1:, 0]).tolist()):
        of_side = windows[1:][windows[1:, 2] - windows[1:, 0] == side]
        assert (of_side[:, 0] >= 0).all() and (of_side[:, 2] <= width).all() and (of_side[:, 3] <= height).all()
        covered = np.zeros((height, width), bool)
        for x0, y0, x1, y1 in of_side:
            covered[y0:y1, x0:x1] = True
        assert covered.all()
        for axis in (0, 1):
            steps = np.diff(np.unique(of_side[:, axis]))
            assert (steps <= window_search.STRIDE * side + 1).all()          # rounded to pixels


def test_search_windows_rejects_bad_arguments():
    with pytest.raises(ValueError, match=r"scales must be fractions in \(0, 1\], got \[1.5\]"):
        search_windows(100, 60, scales=(1.5,))
    with pytest.raises(ValueError, match=r"stride must be in \(0, 1\], got 0"):
        search_windows(100, 60, stride=0)


def test_window_images_are_the_inputs_prepare_makes():
    rng = np.random.default_rng(0)
    rgb = Image.fromarray(rng.integers(0, 256, (60, 100, 3), dtype=np.uint8))
    photo = Photo(None, rgb)
    windows = np.array([[10, 5, 50, 45], [60, -30, 150, 60], [0, 0, 128, 128]])   # inside; beyond; 128² beyond
    images = window_images(rgb, windows)
    assert images.shape == (3, 3, 128, 128) and images.dtype.is_floating_point
    for image, window in zip(images, windows):
        np.testing.assert_allclose(image.numpy(), prepare(photo, tuple(window)).image.numpy(), atol=1e-6)
    assert (images[1, :, :10].numpy() == 1.0).all()                   # above the image: white


# ------------------------------------------------------------------------------------------------------ scoring
def test_window_scores_by_hand_on_crisp_silhouettes():
    """Crisp silhouettes have confidence 1: an 88-px square centred scores 1, a 44-px one the fill term of
    ln ½, one centred 16 px off the centring term of 16/128, none scores 0."""
    silhouettes = np.stack([square_silhouette(88), square_silhouette(44), square_silhouette(88, (80, 64)),
                            np.zeros((128, 128), np.float32)])
    scores, boxes, found = window_scores(silhouettes)
    assert found.tolist() == [True, True, True, False]
    assert boxes[0].tolist() == [20, 20, 108, 108] and boxes[1].tolist() == [42, 42, 86, 86]
    fill = np.exp(-0.5 * (np.log(44 / (R2N2_FILL * 128)) / FILL_SIGMA) ** 2)
    centre = np.exp(-0.5 * (16 / 128 / window_search.CENTRE_SIGMA) ** 2)
    np.testing.assert_allclose(scores, [1.0, fill, centre, 0.0], rtol=1e-6)
    with pytest.raises(ValueError, match=r"silhouettes must be \(M, S, S\), got shape \(128, 128\)"):
        window_scores(silhouettes[0])


def test_window_scores_prefer_a_training_like_view():
    """The object filling R2N2_FILL, centred, beats it tiny, off-centre, cut by the border, filling the window,
    or blurred (unconfident), and a blank window scores 0."""
    side = round(R2N2_FILL * 128)
    best = square_silhouette(side)
    others = {"tiny": square_silhouette(20), "off-centre": square_silhouette(side, (44, 84)),
              "cut by the border": square_silhouette(side, (110, 64)), "filling": square_silhouette(126),
              "unconfident": 0.25 + 0.5 * best, "blank": np.zeros((128, 128), np.float32)}
    scores, _, _ = window_scores(np.stack([best, *others.values()]))
    assert scores[0] > 0.99
    for (name, _), score in zip(others.items(), scores[1:]):
        assert score < 0.6 * scores[0], name
    assert scores[-1] == 0.0


# ------------------------------------------------------------------------------------------------------- search
def test_search_looks_again_in_the_margin_square(oracle_silhouettes):
    """One batch of every window, then the square with R2N2's margin around the box that the best one gave."""
    mask = np.zeros((300, 400), bool)
    mask[200:260, 300:370] = True                                    # 70 × 60 in the corner
    looked = []

    def silhouettes_of(windows):
        looked.append(np.array(windows))
        return oracle_silhouettes(mask)(windows)

    first = search_object_box(400, 300, silhouettes_of, refine=0)
    assert len(looked) == 1 and looked[0].tolist() == search_windows(400, 300).tolist()
    assert first.windows == len(looked[0]) and 0 < first.score <= 1 and first.window in looked[0].tolist()
    found = search_object_box(400, 300, silhouettes_of)
    assert len(looked) == 3 and looked[2].tolist() == margin_squares(np.array([first.box])).tolist()
    assert found.windows == len(looked[0]) + 1 and found.window == first.window
    assert np.abs(np.array(found.box) - [300, 200, 370, 260]).max() <= 1


def test_search_finds_nothing_in_a_blank_image():
    found = search_object_box(400, 300, lambda windows: np.zeros((len(windows), 128, 128), np.float32))
    assert found.box is None and found.window is None and found.score == 0.0
