"""The object box sharpened, and the object cut out, by GrabCut: the locator's blurred silhouette seeds OpenCV's
``cv2.grabCut``.

The object locator (:mod:`psvh.predict.locator`) knows roughly where the object is, but its silhouette in the
square around the object is soft at the edges: thin parts (wings, legs) fade out and nearby background bleeds
in, so the box of ``p > 0.5`` is off by several pixels per edge (README: the box). GrabCut (Rother et al.,
*GrabCut*, SIGGRAPH 2004) fits colour models of object and background and cuts the image along its edges; seeded
with the net's probabilities, it puts the box's edges on the object's (the CNN-then-GrabCut combination of
weakly-supervised segmentation).

What this module owns is the seeding, the box and the matte: pixels with ``p > threshold`` start as probable
object, those above ``sure`` as certain object, the rest as probable background, and everything farther than
``keep`` × the seed box's longer side from that box as certain background; GrabCut runs ``iterations`` times on
the square resized to ``size``² (bicubic, as the network input is made); the box is that of the largest
connected component of what it calls object, mapped back to original pixels (:func:`grabcut_cut`), and that
component, resized to the square in original pixels, is the object's alpha matte (:meth:`Cut.alpha`: the
automatic crop fades the photo's background to white outside it). The cut itself is OpenCV's, its random k-means
start seeded before each cut, so a photo's box does not depend on the photos cut before it.

Boxes and squares are ``[x0, y0, x1, y1]`` in integer pixels, x1/y1 exclusive (:mod:`psvh.predict.autocrop`);
probabilities (S, S) on the network's S² input of the square, row = y, column = x.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PIL import Image

from psvh.predict.autocrop import BRIDGE_PX, input_to_original, largest_component_mask, mask_boxes
from psvh.predict.images import square_crop

SIZE = 256         # the square's resolution for the cut (about a found object's square in a 400 × 300 photo)
ITERATIONS = 5     # GrabCut's rounds of colour-model fitting and cutting
THRESHOLD = 0.5    # p above which a pixel starts as probable object
SURE = 0.95        # p above which it is certain object
KEEP = 0.15        # beyond this share of the seed box's longer side around it, certain background


def grabcut_mask(rgb: np.ndarray, probs: np.ndarray, *, iterations: int = ITERATIONS, threshold: float = THRESHOLD,
                 sure: float = SURE, keep: float = KEEP) -> np.ndarray:
    """(H, W) bool: GrabCut's object pixels in ``rgb`` (H, W, 3) uint8, seeded by ``probs`` (H, W) float in
    [0, 1] as the module docstring says. All False where no pixel has ``p > threshold`` (nothing to seed)."""
    import cv2

    rgb, probs = np.asarray(rgb, np.uint8), np.asarray(probs, np.float32)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or probs.shape != rgb.shape[:2]:
        raise ValueError(f"rgb must be (H, W, 3) and probs (H, W) of the same size, got {rgb.shape}, {probs.shape}")
    seed = probs > threshold
    if not seed.any() or seed.all():  # nothing to seed, or no background colours for GrabCut to model
        return seed
    mask = np.where(seed, cv2.GC_PR_FGD, cv2.GC_PR_BGD).astype(np.uint8)
    mask[probs > sure] = cv2.GC_FGD
    (x0, y0, x1, y1), = mask_boxes(seed[None])[0].tolist()
    margin = int(keep * max(x1 - x0, y1 - y0)) + 2
    near = np.zeros(seed.shape, bool)
    near[max(0, y0 - margin):y1 + margin, max(0, x0 - margin):x1 + margin] = True
    mask[~near] = cv2.GC_BGD
    cv2.setRNGSeed(0)                 # its k-means start draws from OpenCV's global RNG: same photo, same cut
    cv2.grabCut(np.ascontiguousarray(rgb[..., ::-1]), mask, None, np.zeros((1, 65)), np.zeros((1, 65)), iterations,
                cv2.GC_INIT_WITH_MASK)
    return (mask == cv2.GC_FGD) | (mask == cv2.GC_PR_FGD)


@dataclass
class Cut:
    """What :func:`grabcut_cut` cut: ``box`` the object box in original pixels (clipped to the image),
    ``square`` the square it was cut in (original pixels; may extend beyond the image) and ``mask`` (size, size)
    bool, the cut's largest component on that square resized to size²."""

    box: list[int]
    square: list[int]
    mask: np.ndarray

    def alpha(self, width: int, height: int) -> np.ndarray:
        """(height, width) uint8 alpha matte of the object in the ``width`` × ``height`` image the cut was made
        in: the mask resized to the square's side in original pixels (bilinear, so edges are anti-aliased as a
        rendering's alpha is), 0 outside the square."""
        x0, y0, x1, y1 = (int(v) for v in self.square)
        side = x1 - x0
        soft = np.asarray(Image.fromarray(self.mask.astype(np.uint8) * 255).resize(
            (side, side), Image.Resampling.BILINEAR))
        alpha = np.zeros((height, width), np.uint8)
        ix0, iy0, ix1, iy1 = max(x0, 0), max(y0, 0), min(x1, width), min(y1, height)
        if ix0 < ix1 and iy0 < iy1:
            alpha[iy0:iy1, ix0:ix1] = soft[iy0 - y0:iy1 - y0, ix0 - x0:ix1 - x0]
        return alpha


def grabcut_cut(image: Image.Image, square, probs: np.ndarray, size: int = SIZE, **options) -> Cut | None:
    """The object in the RGB ``image``, cut in its ``square`` (original pixels; white outside the image)
    resized to ``size``² by :func:`grabcut_mask` seeded with ``probs`` (S, S) (the net's probabilities of that
    square, resized bilinearly to ``size``²): the largest connected component of the cut (pieces closer than
    ``2·BRIDGE_PX`` pixels of the S² input joined) and its box, clipped to the image. None where GrabCut leaves
    no object pixel inside the image. ``options``: :func:`grabcut_mask`'s keywords."""
    probs = np.asarray(probs, np.float32)
    rgb = np.asarray(square_crop(image, square, size))
    seed = np.asarray(Image.fromarray(probs).resize((size, size), Image.Resampling.BILINEAR))
    bridge = max(1, round(BRIDGE_PX * size / probs.shape[0]))
    cut = largest_component_mask(grabcut_mask(rgb, seed, **options), bridge)
    boxes, found = mask_boxes(cut[None])
    if not found[0]:
        return None
    square = np.asarray(square, np.int64)
    box = input_to_original(boxes, square[None], np.array([image.size]), size)[0]
    return Cut(box.tolist(), square.tolist(), cut) if (box[2:] > box[:2]).all() else None

