"""Finding a small, off-centre object: square windows at several sizes, scored by how much each looks like a
training view.

S-Net was trained on views that its object fills to :data:`~psvh.data.r2n2.R2N2_FILL` (88/128 of the
side); an object that covers a tenth of a photo, shrunk with the whole photo to 128², is far smaller than
anything it saw, and its silhouette there is unreliable. So the search looks through windows instead
(:func:`search_windows`): the whole image padded to a square, and squares of side ``min(W, H) × s`` for each
``s`` in :data:`SCALES` on a grid of stride about ``side / 3`` that covers the image. Each window is resized to
the 128² input (:func:`window_images`) and S-Net's silhouette of it is scored (:func:`window_scores`):
confident (mean ``|2p − 1|``), one object whose box fills about ``R2N2_FILL`` of the window, about centred,
and not touching the window's border (an object cut by it). The best window's box, mapped back to original
pixels, is the object box; :func:`search_object_box` then looks again, :data:`REFINE_PASSES` times, in the
square with R2N2's margin around that box, where the object is at training's scale, and keeps the box found
there.

Boxes and windows are ``[x0, y0, x1, y1]`` in integer pixels, x1/y1 exclusive, as in
:mod:`psvh.predict.autocrop`; windows are squares in original pixels (the padded square and the refinement
squares may extend beyond the image, where the input is white). Silhouettes are (M, S, S) float probabilities
on the S² network input (S = 128), row = y, column = x. The S-Net call is the caller's
(:func:`psvh.predict.reconstruct.crop_photos`): :func:`search_object_box` takes it as a function.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from PIL import Image

from psvh.data.r2n2 import R2N2_FILL
from psvh.predict.autocrop import (SILHOUETTE_THRESHOLD, padded_square, input_to_original,
                                   margin_squares, silhouette_boxes)
from psvh.predict.images import square_crop

SCALES = (1.0, 0.7, 0.5, 0.35)  # window sides, as fractions of min(W, H), besides the padded full square
STRIDE = 1 / 3                  # grid step, as a fraction of the window's side (at most; the grid is even)
FILL_SIGMA = 0.3                # width of the fill term, in natural log of (box's longer side / R2N2_FILL·S)
CENTRE_SIGMA = 0.15             # width of the centring term, in units of the window's side
BORDER_FACTOR = 0.25            # the score's factor for a box that touches the window's border
BORDER_PX = 1                   # input pixels from the edge within which a box touches the border
REFINE_PASSES = 1               # looks again in the margin square around the box found


def grid_positions(free: int, step: float) -> np.ndarray:
    """(K,) int64 window offsets from 0 to ``free`` (both included), evenly spaced no more than ``step`` apart
    (rounded to pixels); ``[0]`` when ``free ≤ 0``."""
    if free <= 0:
        return np.zeros(1, np.int64)
    count = math.ceil(free / step - 1e-9) + 1
    return np.round(np.linspace(0, free, count)).astype(np.int64)


def search_windows(width: int, height: int, scales: Sequence[float] = SCALES,
                   stride: float = STRIDE) -> np.ndarray:
    """(M, 4) int64 candidate windows of a ``width`` × ``height`` image, in original pixels: first the whole
    image padded to a square (:func:`~psvh.predict.autocrop.padded_square`), then for each scale ``s`` the
    squares of side ``max(1, round(min(W, H) · s))`` inside the image at offsets :func:`grid_positions` with step
    ``stride · side`` on each axis (row-major: y outer, x inner). Every pixel lies in a window of every size.
    ``scales=()``: the padded square alone."""
    if any(not 0.0 < s <= 1.0 for s in scales):  # none: the padded square alone (the object locator's first look)
        raise ValueError(f"scales must be fractions in (0, 1], got {list(scales)}")
    if not 0.0 < stride <= 1.0:
        raise ValueError(f"stride must be in (0, 1], got {stride}")
    windows = [padded_square(width, height)]
    for scale in scales:
        side = max(1, round(min(width, height) * scale))
        xs, ys = grid_positions(width - side, stride * side), grid_positions(height - side, stride * side)
        windows += [[x, y, x + side, y + side] for y in ys.tolist() for x in xs.tolist()]
    return np.array(windows, np.int64)


def window_images(rgb: Image.Image, windows: np.ndarray, size: int = 128) -> torch.Tensor:
    """(M, 3, size, size) float32 RGB in [0, 1]: each window (M, 4) of ``rgb`` (a W × H RGB image) cut out and
    resized to ``size``² (bicubic, antialiased) as :func:`psvh.predict.images.prepare` makes the network's input
    of that square; parts outside the image white."""
    out = np.empty((len(windows), size, size, 3), np.uint8)
    for n, window in enumerate(np.asarray(windows, np.int64).reshape(-1, 4).tolist()):
        out[n] = np.asarray(square_crop(rgb, window, size))
    return torch.from_numpy(out).permute(0, 3, 1, 2).float().div_(255.0)


def window_scores(silhouettes: np.ndarray, fill: float = R2N2_FILL,
                  threshold: float = SILHOUETTE_THRESHOLD) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """How much each window's silhouette looks like a training view.

    silhouettes: (M, S, S) float probabilities. The box is that of the largest connected component of
    ``p > threshold`` (:func:`~psvh.predict.autocrop.silhouette_boxes`), of longer side L and centre c (input
    pixels). score = confidence · fill term · centring term · border factor, in [0, 1]:
    confidence ``mean |2p − 1|``; fill ``exp(−½ (ln(L / (fill·S)) / FILL_SIGMA)²)``; centring
    ``exp(−½ (‖c − S/2‖∞ / (S · CENTRE_SIGMA))²)``; :data:`BORDER_FACTOR` where the box comes within
    :data:`BORDER_PX` of an edge (else 1); 0 where nothing is above ``threshold``.
    Returns scores (M,) float64, boxes (M, 4) int64 on the input and found (M,) bool."""
    silhouettes = np.asarray(silhouettes, np.float32)
    if silhouettes.ndim != 3 or silhouettes.shape[1] != silhouettes.shape[2]:
        raise ValueError(f"silhouettes must be (M, S, S), got shape {silhouettes.shape}")
    side = silhouettes.shape[1]
    boxes, found = silhouette_boxes(silhouettes, threshold)
    confidence = np.abs(2.0 * silhouettes.astype(np.float64) - 1.0).mean(axis=(1, 2))
    longer = np.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]).astype(np.float64)
    fill_term = np.exp(-0.5 * (np.log(np.maximum(longer, 1.0) / (fill * side)) / FILL_SIGMA) ** 2)
    offset = np.abs((boxes[:, :2] + boxes[:, 2:]) / 2.0 - side / 2.0).max(axis=1) / side
    centre_term = np.exp(-0.5 * (offset / CENTRE_SIGMA) ** 2)
    touches = (boxes[:, :2] < BORDER_PX).any(axis=1) | (boxes[:, 2:] > side - BORDER_PX).any(axis=1)
    scores = confidence * fill_term * centre_term * np.where(touches, BORDER_FACTOR, 1.0)
    return np.where(found, scores, 0.0), boxes, found


@dataclass
class Found:
    """What :func:`search_object_box` found: ``box`` the object box in original pixels (None: no window had a
    silhouette), ``window`` the best window, ``score`` its score, ``windows`` how many S-Net looked at;
    ``alpha`` (H, W) uint8, the object's alpha matte in original pixels where the search cut one out
    (:func:`psvh.predict.locator.locate_photo`), else None."""

    box: list[int] | None
    window: list[int] | None
    score: float
    windows: int
    alpha: np.ndarray | None = None


def search_object_box(width: int, height: int, silhouettes_of: Callable[[np.ndarray], np.ndarray], *,
                      scales: Sequence[float] = SCALES, stride: float = STRIDE, refine: int = REFINE_PASSES,
                      sharpen: Callable[[np.ndarray, np.ndarray], list[int] | None] | None = None) -> Found:
    """The object box of a ``width`` × ``height`` image, by the search of the module docstring.

    silhouettes_of: windows (M, 4) int64 in original pixels → (M, S, S) silhouette probabilities of those
    windows resized to the S² input (S-Net on :func:`window_images`). The best window's box is mapped back to
    original pixels (:func:`~psvh.predict.autocrop.input_to_original`); then, ``refine`` times, the square with
    R2N2's margin around it is looked at and its box (largest component) replaces it where one is found; with
    ``sharpen`` (square (4,) int64, its silhouette (S, S) → a box in original pixels or None), the box it returns
    instead, where it returns one (the box of :func:`psvh.predict.grabcut.grabcut_cut`)."""
    windows = search_windows(width, height, scales, stride)
    silhouettes = np.asarray(silhouettes_of(windows))
    scores, boxes, _ = window_scores(silhouettes)
    best = int(scores.argmax())
    if scores[best] <= 0.0:
        return Found(None, None, 0.0, len(windows))
    size, side = np.array([[width, height]]), silhouettes.shape[-1]
    box = input_to_original(boxes[best:best + 1], windows[best:best + 1], size, side)
    if not (box[0, 2:] > box[0, :2]).all():                    # all of it in the padding: nothing in the image
        return Found(None, windows[best].tolist(), float(scores[best]), len(windows))
    looked = len(windows)
    for _ in range(refine):
        square = margin_squares(box)
        silhouette = np.asarray(silhouettes_of(square))
        boxes, found = silhouette_boxes(silhouette)
        looked += 1
        again = input_to_original(boxes, square, size, side)
        if not found[0] or not (again[0, 2:] > again[0, :2]).all():
            break
        sharpened = None if sharpen is None else sharpen(square[0], silhouette[0])
        box = again if sharpened is None else np.array([sharpened], np.int64)
    return Found(box[0].tolist(), windows[best].tolist(), float(scores[best]), looked)
