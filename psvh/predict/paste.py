"""Photos with a small, off-centre object: an R2N2 RGBA rendering pasted on a natural background, and where;
and the same view at R2N2's scale, centred on that background, for reference.

For :mod:`psvh.predict.crop_bench`. Arrays are uint8 (H, W, C); boxes ``[x0, y0, x1, y1]`` in pixels of the
photo, x1/y1 exclusive (:mod:`psvh.predict.autocrop`).
"""

from __future__ import annotations

import numpy as np
from PIL import Image

from psvh.data.r2n2 import ALPHA_THRESHOLD
from psvh.data.scenes import paste_sprite
from psvh.predict.autocrop import mask_boxes
from psvh.predict.images import square_crop


def paste_view(rgba: np.ndarray, background: np.ndarray, rng: np.random.Generator,
               max_area: float = 0.25) -> tuple[np.ndarray, list[int]]:
    """``rgba`` (h, w, 4) uint8 rendering resized and pasted off-centre on ``background`` (H, W, 3) uint8.

    The object box (``alpha > ALPHA_THRESHOLD``) gets the longer side ``u·sqrt(max_area·W·H)``, u ~ U(0.6, 1),
    so it covers at most ``max_area`` of the frame; its position is in the outer 30 % of the free range on each
    axis (off-centre), wholly inside (:func:`psvh.data.scenes.paste_sprite`). Returns the photo (H, W, 3) uint8
    and the pasted object's box ``[x0, y0, x1, y1]`` (x1/y1 exclusive) measured on the pasted alpha."""
    height, width = background.shape[:2]
    (box,), _ = mask_boxes((rgba[..., 3] > ALPHA_THRESHOLD)[None])
    longer = max(box[2] - box[0], box[3] - box[1])
    scale = rng.uniform(0.6, 1.0) * np.sqrt(max_area * width * height) / longer
    fx = rng.uniform(0.0, 0.3) + 0.7 * rng.integers(2)
    fy = rng.uniform(0.0, 0.3) + 0.7 * rng.integers(2)
    photo, mask = paste_sprite(rgba, background, scale, fx, fy)
    (pasted,), _ = mask_boxes(mask[None])
    return photo, pasted.tolist()


def paste_centred(rgba: np.ndarray, background: np.ndarray, square, size: int = 128) -> np.ndarray:
    """uint8 (size, size, 3): the view as training frames it, on ``background``'s pixels under ``square``.

    rgba: (h, h, 4) uint8 rendering (R2N2: 137²), its centred ``size``² kept as the data module crops it
    (offset ``(h − size) // 2``, object at R2N2's scale); background: (H, W, 3) uint8 photo; square:
    ``[x0, y0, x1, y1]`` in its pixels (white where outside it), resized to ``size``² (bicubic) behind the
    view, which is blended over it by its alpha as the data module blends training backgrounds."""
    behind = np.asarray(square_crop(Image.fromarray(background), square, size), np.float32) / 255.0
    offset = (rgba.shape[0] - size) // 2
    view = rgba[offset:offset + size, offset:offset + size].astype(np.float32) / 255.0
    alpha = view[..., 3:]
    blended = view[..., :3] * alpha + behind * (1.0 - alpha)
    return (np.clip(blended, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
