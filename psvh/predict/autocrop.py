"""Where the object is in a photo, and the square to crop around it: pure box arithmetic on arrays.

Boxes are ``[x0, y0, x1, y1]`` in integer pixels of the image they refer to, x1/y1 **exclusive** (pixel column
``c`` is inside when ``x0 ≤ c < x1``), i.e. the edges of the box in the continuous pixel convention of
:mod:`psvh.geometry` (pixel ``(r, c)`` spans ``[c, c + 1] × [r, r + 1]``). Batched functions take and return
int64 arrays of shape (N, 4); a missing box (nothing found) is reported by a boolean (N,) ``found`` beside it.

How :func:`psvh.predict.reconstruct.crop_photos` uses them (``--crop auto``, the default):

1. **alpha**: where the image has a meaningful alpha channel (:func:`alpha_box`), the object box is the
   bounding box of ``alpha > ALPHA_THRESHOLD`` (the training silhouettes' rule, :mod:`psvh.data.r2n2`);
2. **locator**: otherwise, with the object locator (:mod:`psvh.predict.locator`), the largest connected
   component of its silhouette of the whole image padded to a square (:func:`padded_square`), looked at once more
   in its square, where GrabCut sharpens the box and cuts the object out (:mod:`psvh.predict.grabcut`; the
   photo's background is faded to white outside the cut, its matte);
   **silhouette**: without one (``--locator none``), S-Net looks through square windows of several sizes
   (:mod:`psvh.predict.window_search`: the whole image padded with white to a square,
   :func:`padded_square`, and smaller squares on a grid); in the window whose silhouette looks most like a
   training view, the thresholded silhouette's largest connected component (:func:`silhouette_boxes`), mapped
   back to original pixels (:func:`input_to_original`), is the object box, looked at once more in its square;
3. the crop is the square around that box that the object fills as an R2N2 object fills its view
   (:func:`margin_squares`, :data:`psvh.data.r2n2.R2N2_FILL`), and the network runs again on it. Where no
   silhouette has an object, the largest centred square (``centre``), with a logged warning; so too, without a
   locator, in ``python -m psvh.predict`` (:mod:`psvh.predict.cli`: the S-Net search only when asked for).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from psvh.data.r2n2 import ALPHA_THRESHOLD, R2N2_CENTRE_OFFSET, R2N2_FILL

SILHOUETTE_THRESHOLD = 0.5  # S-Net probability above which a pixel is object, for the box
BRIDGE_PX = 2               # gaps up to 2·BRIDGE_PX input pixels wide do not split a silhouette in two


def mask_boxes(masks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounding boxes of the True pixels of each mask.

    masks: (N, H, W) bool. Returns boxes (N, 4) int64 ``[x0, y0, x1, y1]`` (x1/y1 exclusive; zeros where
    empty) and found (N,) bool (the mask has a True pixel)."""
    masks = np.asarray(masks, dtype=bool)
    if masks.ndim != 3:
        raise ValueError(f"masks must be (N, H, W), got shape {masks.shape}")
    cols, rows = masks.any(axis=1), masks.any(axis=2)            # (N, W), (N, H)
    found = cols.any(axis=1)
    x0, y0 = cols.argmax(axis=1), rows.argmax(axis=1)
    x1 = masks.shape[2] - cols[:, ::-1].argmax(axis=1)
    y1 = masks.shape[1] - rows[:, ::-1].argmax(axis=1)
    boxes = np.stack([x0, y0, x1, y1], axis=1).astype(np.int64)
    boxes[~found] = 0
    return boxes, found


def object_sides(masks: np.ndarray) -> np.ndarray:
    """(N,) int64 longer side in pixels of each mask's bounding box (0 where empty); masks (N, H, W) bool.
    The measurement behind :data:`psvh.data.r2n2.R2N2_OBJECT_SIDE`."""
    boxes, found = mask_boxes(masks)
    return np.where(found, np.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]), 0)


def alpha_box(alpha: np.ndarray | None, threshold: int = ALPHA_THRESHOLD) -> list[int] | None:
    """The object box of an image's alpha channel, or None when the alpha is not meaningful.

    alpha: (H, W) uint8 (0 transparent … 255 opaque), or None for an image without transparency. Meaningful:
    some pixels are above ``threshold`` (the object) and some are not (transparent background); a fully opaque
    or fully transparent alpha says nothing about where the object is."""
    if alpha is None:
        return None
    mask = np.asarray(alpha) > threshold
    if mask.all() or not mask.any():
        return None
    boxes, _ = mask_boxes(mask[None])
    return boxes[0].tolist()


def largest_component_mask(mask: np.ndarray, bridge: int = BRIDGE_PX) -> np.ndarray:
    """(H, W) bool: the pixels of ``mask`` (H, W) bool in its largest 8-connected component, after pieces
    closer than ``2·bridge`` pixels are joined (a dilation by ``bridge`` before labelling: thin legs or handles
    that thresholding cut off stay with the object). The component with most ``mask`` pixels wins; ties go to
    the first in raster order. An empty mask gives an empty one."""
    mask = np.asarray(mask, dtype=bool)
    joined = ndimage.binary_dilation(mask, iterations=bridge) if bridge > 0 else mask
    labels, count = ndimage.label(joined, structure=np.ones((3, 3), bool))
    if count == 0:
        return np.zeros_like(mask)
    sizes = np.bincount(labels[mask], minlength=count + 1)
    sizes[0] = 0
    return mask & (labels == int(sizes.argmax()))


def silhouette_boxes(silhouettes: np.ndarray, threshold: float = SILHOUETTE_THRESHOLD,
                     bridge: int = BRIDGE_PX) -> tuple[np.ndarray, np.ndarray]:
    """Object boxes of silhouettes: the bounding box of the largest connected component of ``p > threshold``.

    silhouettes: (N, H, W) float probabilities (S-Net's, on the 128² input). Returns boxes (N, 4) int64 in the
    silhouettes' pixels and found (N,) bool (False: no pixel above ``threshold``)."""
    silhouettes = np.asarray(silhouettes)
    if silhouettes.ndim != 3:
        raise ValueError(f"silhouettes must be (N, H, W), got shape {silhouettes.shape}")
    masks = np.stack([largest_component_mask(s > threshold, bridge) for s in silhouettes]) if len(silhouettes) \
        else np.zeros(silhouettes.shape, bool)
    return mask_boxes(masks)


def padded_square(width: int, height: int) -> list[int]:
    """The whole ``width`` × ``height`` image centred in a square of side ``max(width, height)`` (the rest
    padded white): the window search's largest window. ``[x0, y0, x1, y1]`` in original pixels (x0 or y0
    ≤ 0 on the short axis)."""
    side = max(width, height)
    x0, y0 = (width - side) // 2, (height - side) // 2
    return [x0, y0, x0 + side, y0 + side]


def input_to_original(boxes: np.ndarray, squares: np.ndarray, sizes: np.ndarray,
                      input_size: int = 128) -> np.ndarray:
    """Boxes on the ``input_size``² network input → original pixels, clipped to the image.

    boxes: (N, 4) on the input; squares: (N, 4) the square crops (original pixels) that were resized to the
    input; sizes: (N, 2) original ``(W, H)``. Edges map linearly (``x = x0 + u · side / input_size``), rounded
    outwards (x0, y0 down, x1, y1 up), so the box never shrinks. Returns (N, 4) int64."""
    boxes, squares = np.asarray(boxes, np.float64).reshape(-1, 4), np.asarray(squares, np.float64).reshape(-1, 4)
    sizes = np.asarray(sizes, np.int64).reshape(-1, 2)
    scale = (squares[:, 2] - squares[:, 0])[:, None] / input_size               # original px per input px
    origin = squares[:, [0, 1, 0, 1]]
    mapped = origin + boxes * scale
    out = np.concatenate([np.floor(mapped[:, :2] + 1e-9), np.ceil(mapped[:, 2:] - 1e-9)], axis=1).astype(np.int64)
    limit = np.concatenate([sizes, sizes], axis=1)
    return np.clip(out, 0, limit)


def margin_squares(boxes: np.ndarray, fill: float = R2N2_FILL,
                   offset: tuple[float, float] = R2N2_CENTRE_OFFSET) -> np.ndarray:
    """Square crops around object boxes framed as training frames its views: side ``ceil(L / fill)`` for a box
    of longer side L, centred at the box's centre plus ``offset · L`` (to half a pixel; may extend beyond the
    image, where it is padded white).

    boxes: (N, 4) int; fill: the fraction of the square's side the box's longer side spans
    (:data:`R2N2_FILL`); offset: ``(x, y)`` of the square's centre from the box's, in units of L
    (:data:`~psvh.data.r2n2.R2N2_CENTRE_OFFSET`: R2N2's views are centred a little above their object;
    ``(0, 0)`` centres the box). Returns (N, 4) int64 ``[x0, y0, x0 + side, y0 + side]``."""
    if not 0.0 < fill <= 1.0:
        raise ValueError(f"fill must be in (0, 1], got {fill}")
    boxes = np.asarray(boxes, np.int64).reshape(-1, 4)
    width, height = boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]
    empty = (width <= 0) | (height <= 0)
    if empty.any():
        raise ValueError(f"empty box in {boxes[empty].tolist()}: expected x0 < x1 and y0 < y1")
    longer = np.maximum(width, height)
    side = np.ceil(longer / fill - 1e-9).astype(np.int64)
    x0 = np.floor((boxes[:, 0] + boxes[:, 2] - side) / 2 + offset[0] * longer).astype(np.int64)  # to ½ px
    y0 = np.floor((boxes[:, 1] + boxes[:, 3] - side) / 2 + offset[1] * longer).astype(np.int64)
    return np.stack([x0, y0, x0 + side, y0 + side], axis=1)


def box_iou(a, b) -> float:
    """IoU of two ``[x0, y0, x1, y1]`` boxes (x1/y1 exclusive); 0 when either is None."""
    if a is None or b is None:
        return 0.0
    w = max(0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0, min(a[3], b[3]) - max(a[1], b[1]))
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - w * h
    return w * h / union if union > 0 else 0.0
