"""``psvh.predict.autocrop`` and the automatic crop of ``psvh.predict``: boxes from alpha, and from an oracle
silhouette through the window search (:mod:`psvh.predict.window_search`), lie within 4 px of where a small,
off-centre object was pasted; the margin; the empty-silhouette fallback; ``--bbox`` wins."""

from __future__ import annotations

import copy
import json
import logging
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from torch import nn

from psvh.data.r2n2 import ALPHA_THRESHOLD, R2N2_CENTRE_OFFSET, R2N2_FILL, R2N2_OBJECT_SIDE
from psvh.predict.autocrop import (alpha_box, box_iou, input_to_original, largest_component_mask, margin_squares,
                                   mask_boxes, object_sides, padded_square)
from psvh.predict.images import read_photo
from psvh.predict.reconstruct import crop_photos, predict_images
from psvh.predict.window_search import search_object_box

REAL = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "r2n2_real"
TOLERANCE = 4  # px, the bound


def ellipse(width: int, height: int) -> np.ndarray:
    """(height, width) bool: the ellipse inscribed in the sprite, tested at pixel centres (it touches all four
    sides, so the sprite's box is the object's box)."""
    y, x = np.mgrid[0:height, 0:width] + 0.5
    return ((x - width / 2) / (width / 2)) ** 2 + ((y - height / 2) / (height / 2)) ** 2 <= 1.0


def paste(size: tuple[int, int], box: list[int], sprite: np.ndarray | None = None) -> np.ndarray:
    """(H, W) bool frame of ``size`` = (W, H) with ``sprite`` (default: an ellipse filling ``box``) at ``box``."""
    frame = np.zeros(size[::-1], bool)
    x0, y0, x1, y1 = box
    frame[y0:y1, x0:x1] = ellipse(x1 - x0, y1 - y0) if sprite is None else sprite
    return frame


def box_from_silhouette(mask: np.ndarray, oracle_silhouettes) -> np.ndarray:
    """The object box that the window search derives from the oracle silhouettes of ``mask``, in original
    pixels."""
    height, width = mask.shape
    found = search_object_box(width, height, oracle_silhouettes(mask))
    assert found.box is not None
    return np.array(found.box)


# ------------------------------------------------------------------------------------------------ pure functions
def test_mask_boxes_match_a_loop():
    rng = np.random.default_rng(0)
    masks = rng.random((6, 9, 13)) > 0.93
    masks[2] = False
    boxes, found = mask_boxes(masks)
    for mask, box, ok in zip(masks, boxes, found):
        rows, cols = [r for r in range(9) if mask[r].any()], [c for c in range(13) if mask[:, c].any()]
        assert ok == bool(rows)
        expected = [min(cols), min(rows), max(cols) + 1, max(rows) + 1] if rows else [0, 0, 0, 0]
        assert box.tolist() == expected
    with pytest.raises(ValueError, match=r"masks must be \(N, H, W\), got shape \(9, 13\)"):
        mask_boxes(masks[0])


def test_margin_square_by_hand():
    """Box 60 × 80: side ceil(80 / 0.6875) = 117, centred on (60, 80): x0 = (30 + 90 − 117) // 2 = 1; with
    R2N2's offset (0, −0.06) of the longer side the centre moves up by 4.8 px: y0 = ⌊21.5 − 4.8⌋ = 16.
    Box 88 × 10: side 128, y0 = ⌊(0 + 10 − 128)/2 − 5.28⌋ = −65."""
    boxes = np.array([[30, 40, 90, 120], [0, 0, 88, 10]])
    np.testing.assert_array_equal(margin_squares(boxes, offset=(0.0, 0.0)), [[1, 21, 118, 138], [-20, -59, 108, 69]])
    assert R2N2_CENTRE_OFFSET == (0.0, -0.06)
    np.testing.assert_array_equal(margin_squares(boxes), [[1, 16, 118, 133], [-20, -65, 108, 63]])
    np.testing.assert_array_equal(margin_squares(boxes, offset=(0.1, 0.0)), [[9, 21, 126, 138], [-12, -59, 116, 69]])
    with pytest.raises(ValueError, match=r"empty box in \[\[5, 5, 5, 9\]\]"):
        margin_squares(np.array([[5, 5, 5, 9]]))


def test_box_iou_by_hand():
    assert box_iou([0, 0, 10, 10], [5, 0, 15, 10]) == 50 / 150 and box_iou([0, 0, 2, 2], [3, 3, 4, 4]) == 0.0
    assert box_iou(None, [0, 0, 1, 1]) == 0.0


def test_input_to_original_rounds_outwards_and_clips():
    """A 400 × 300 image's padded square is [0, −50, 400, 350] (scale 400/128 = 3.125 px per input px)."""
    square = padded_square(400, 300)
    assert square == [0, -50, 400, 350]
    out = input_to_original(np.array([[10, 20, 33, 127]]), np.array([square]), np.array([[400, 300]]))
    # 10·3.125 = 31.25 → 31; −50 + 62.5 → 12; 33·3.125 = 103.125 → 104; −50 + 396.875 → 347 → clipped to 300
    np.testing.assert_array_equal(out, [[31, 12, 104, 300]])


def test_largest_component_keeps_bridged_pieces_and_drops_specks():
    mask = np.zeros((40, 40), bool)
    mask[5:20, 5:15] = True         # the object's body
    mask[21:30, 6:8] = True         # a leg cut off by a 1-px gap: joined
    mask[35:38, 35:38] = True       # a speck far away: dropped
    kept = largest_component_mask(mask)
    assert kept[25, 7] and not kept[36, 36]
    assert mask_boxes(kept[None])[0][0].tolist() == [5, 5, 15, 30]
    assert not largest_component_mask(np.zeros((8, 8), bool)).any()


def test_alpha_box_only_when_alpha_means_something():
    alpha = np.zeros((20, 30), np.uint8)
    alpha[4:9, 10:25] = 200
    alpha[12, 3] = ALPHA_THRESHOLD   # not above the threshold: background
    assert alpha_box(alpha) == [10, 4, 25, 9]
    assert alpha_box(None) is None
    assert alpha_box(np.full((20, 30), 255, np.uint8)) is None       # fully opaque: says nothing
    assert alpha_box(np.zeros((20, 30), np.uint8)) is None           # fully transparent: no object


@pytest.mark.skipif(not (REAL / "ShapeNetRendering").is_dir(), reason="no ../shared/data/r2n2_real renderings")
def test_fill_matches_r2n2_renderings():
    """The docstring's measurement: median longer side of the alpha box over the real R2N2 views is 88 px."""
    paths = sorted((REAL / "ShapeNetRendering").glob("*/*/rendering/*.png"))
    alpha = np.stack([np.asarray(Image.open(p).convert("RGBA"))[..., 3] for p in paths])
    assert np.median(object_sides(alpha > ALPHA_THRESHOLD)) == R2N2_OBJECT_SIDE
    assert R2N2_FILL == R2N2_OBJECT_SIDE / 128


# ------------------------------------------------------------------------------ boxes where the object was pasted
@pytest.mark.parametrize("box", [[290, 30, 370, 90], [20, 200, 70, 290], [150, 110, 250, 190]])
def test_alpha_box_within_4px_of_the_pasted_object(tmp_path, box):
    mask = paste((400, 300), box)
    rgba = np.zeros((300, 400, 4), np.uint8)
    rgba[mask] = (40, 90, 200, 255)
    Image.fromarray(rgba).save(tmp_path / "object.png")
    found = alpha_box(read_photo(tmp_path / "object.png").alpha)
    assert np.abs(np.subtract(found, box)).max() <= TOLERANCE
    prep = crop_photos(None, [read_photo(tmp_path / "object.png")])[0]        # alpha: no network pass
    assert prep.crop_method == "alpha" and prep.object_box == found
    assert prep.crop_box == margin_squares(np.array([found]))[0].tolist()
    # in the 128² input the object spans R2N2's 88 px (to resampling's pixel)
    seen = (prep.image.numpy() < 0.9).any(axis=0)
    assert abs(object_sides(seen[None])[0] - R2N2_OBJECT_SIDE) <= 2


@pytest.mark.parametrize("box", [[290, 30, 370, 90], [20, 200, 70, 290], [150, 110, 250, 190], [335, 245, 385, 285]])
def test_oracle_silhouette_box_within_4px_of_the_pasted_object(box, oracle_silhouettes):
    """An off-centre object of 2–12 % of the 400 × 300 frame, and a smaller blob elsewhere that is not it."""
    mask = paste((400, 300), box)
    far = [10, 10, 30, 25] if box[0] > 200 else [360, 260, 380, 275]
    mask[far[1]:far[3], far[0]:far[2]] = True
    assert np.abs(box_from_silhouette(mask, oracle_silhouettes) - np.array(box)).max() <= TOLERANCE


def test_oracle_silhouette_of_a_polygon_in_a_tall_image(oracle_silhouettes):
    """A chair-like outline (seat, back and two legs) in a 240 × 480 portrait image."""
    sprite = np.zeros((120, 70), bool)
    sprite[:70, 50:70] = True       # back
    sprite[60:75, :] = True         # seat
    sprite[75:, :6] = True          # legs
    sprite[75:, 64:] = True
    box = [30, 300, 100, 420]
    assert np.abs(box_from_silhouette(paste((240, 480), box, sprite), oracle_silhouettes) - np.array(box)).max() \
        <= TOLERANCE


# ------------------------------------------------------------------------- the predict path with an oracle S-Net
class OracleSNet(nn.Module):
    """S-Net stand-in: logit +12 on saturated red pixels (the test object), −12 elsewhere; ``empty``: −12."""

    def __init__(self, empty: bool = False):
        super().__init__()
        self.empty = empty

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        red = (image[:, 0] > 0.6) & (image[:, 1] < 0.35) & (image[:, 2] < 0.35) & (not self.empty)
        return torch.where(red, 12.0, -12.0)[:, None]


def with_snet(model, snet: nn.Module):
    """A copy of ``model`` with ``snet`` (not monkeypatch: an nn.Module's children live outside its
    ``__dict__``, and monkeypatch's undo would delete the attribute)."""
    other = copy.deepcopy(model)
    other.snet = snet
    return other


def _red_object_photo(path: Path, box: list[int]) -> Path:
    rng = np.random.default_rng(1)
    rgb = np.clip(rng.normal(0.45, 0.08, (300, 400, 3)) * 255, 0, 255).astype(np.uint8)  # grey texture
    rgb[paste((400, 300), box)] = (220, 30, 30)
    Image.fromarray(rgb).save(path)
    return path


def test_predict_path_crops_around_the_silhouette_and_writes_the_box(tmp_path, model):
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    box = [280, 180, 360, 250]
    predict_images([_red_object_photo(tmp_path / "red.png", box)], with_snet(model, OracleSNet()), tmp_path / "out",
                   crop="auto")
    info = json.loads((tmp_path / "out" / "red_pose.json").read_text())
    assert info["crop_method"] == "silhouette" and info["bbox"] is None
    assert np.abs(np.subtract(info["object_box"], box)).max() <= TOLERANCE
    assert info["crop_box"] == margin_squares(np.array([info["object_box"]]))[0].tolist()
    np.testing.assert_allclose(info["K"][0][0], 35 / 32 * 137, rtol=1e-6)  # no --focal: the training camera
    entities = {str(c.entity_path) for c in RrdReader(tmp_path / "out" / "predictions.rrd").stream()}
    assert {"/predictions/red/input", "/predictions/red/input/crop"} <= entities


def test_empty_silhouette_falls_back_to_the_centre_and_warns(tmp_path, model, caplog):
    photo = read_photo(_red_object_photo(tmp_path / "red.png", [280, 180, 360, 250]))
    with caplog.at_level(logging.WARNING, logger="psvh.predict.reconstruct"):
        prep = crop_photos(with_snet(model, OracleSNet(empty=True)), [photo], crop="auto")[0]
    assert prep.crop_method == "centre" and prep.object_box is None and prep.crop_box == [50, 0, 350, 300]
    assert "red.png: S-Net's window search found no object" in caplog.text


def test_the_default_crops_by_alpha_only_and_never_runs_the_search(tmp_path, model):
    """Without alpha the default (``alpha``) is the centred square: S-Net's search is opt-in (``auto``)."""
    photo = read_photo(_red_object_photo(tmp_path / "red.png", [280, 180, 360, 250]))
    finds_it = with_snet(model, OracleSNet())  # the search would find the red object (the test above)
    prep = crop_photos(finds_it, [photo])[0]
    assert prep.crop_method == "centre" and prep.object_box is None and prep.crop_box == [50, 0, 350, 300]


def test_bbox_and_centre_override_the_automatic_crop(tmp_path, save_image):
    rgba = np.zeros((300, 400, 4), np.uint8)
    rgba[30:90, 290:370] = (40, 90, 200, 255)
    photo = read_photo(save_image(rgba, tmp_path / "alpha.png"))
    by_box, centred = crop_photos(None, [photo], bbox=(10, 20, 110, 220))[0], crop_photos(None, [photo],
                                                                                          crop="centre")[0]
    assert by_box.crop_method == "bbox" and by_box.object_box == by_box.bbox == [10, 20, 110, 220]
    assert by_box.crop_box == [-40, 20, 160, 220]
    assert centred.crop_method == "centre" and centred.crop_box == [50, 0, 350, 300] and centred.object_box is None
    bad = crop_photos(None, [photo], bbox=(500, 0, 600, 10))[0]             # a box outside: that image fails
    assert "alpha.png: --bbox 500 0 600 10 lies outside the 400×300 image" in str(bad)
    with pytest.raises(ValueError, match=r"crop='middle': expected one of \('alpha', 'auto', 'centre'\)"):
        crop_photos(None, [photo], crop="middle")
