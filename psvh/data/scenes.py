"""Photos with one object anywhere in them: an R2N2 RGBA rendering pasted on a natural background at a given
scale and place, and the object's mask, as the object locator (:mod:`psvh.predict.locator`) is trained on them
and as the crop benchmark (:mod:`psvh.predict.paste`) builds its photos.

Arrays are uint8 (H, W, C) with row = y, column = x; boxes ``[x0, y0, x1, y1]`` in pixels of the photo, x1/y1
exclusive (:mod:`psvh.predict.autocrop`); the object is where the pasted alpha exceeds
:data:`~psvh.data.r2n2.ALPHA_THRESHOLD` (the training silhouettes' rule).

:func:`locator_sample` is one training pair of the locator: the photo seen through a square window and resized to
the S² network input, either the whole photo padded to a white square (the locator's first look at a photo) or
a square around the object at about R2N2's scale, jittered (its second look); the target is the object's mask
through the same window. It is rendered at the window's resolution directly, the picture that
:func:`psvh.predict.images.square_crop` makes of the full-size photo up to resampling.
"""

from __future__ import annotations

import numpy as np
import torch
from PIL import Image, ImageDraw
from torch.utils.data import IterableDataset, get_worker_info

from psvh.data.augment import recolour_object
from psvh.data.backgrounds import procedural_background
from psvh.data.r2n2 import ALPHA_THRESHOLD, R2N2_FILL

FRAME_SIDES = (224, 512)     # a training photo's longer side, px (uniform)
ASPECTS = (0.6, 1.0)         # its shorter ÷ longer side (uniform; landscape or portrait with equal odds)
OBJECT_FILLS = (0.12, 0.9)   # the object's longer side ÷ the photo's shorter side (log-uniform)
SECOND_LOOK = 0.5            # share of samples seen through a square around the object (else the padded photo)
SECOND_LOOK_JITTER = 0.25    # that square's side and centre jitter, as a fraction of its side
PROCEDURAL = 0.5             # share of samples on a procedural background (psvh.data.backgrounds), else a photo
DISTRACTORS = 0.8            # share of samples with 1–2 distractors (photo or procedural patches) under the object
DISTRACTOR_SIDES = (0.5, 1.5)  # a distractor's side ÷ the object's longer side (log-uniform)


def object_box(alpha: np.ndarray, threshold: int = ALPHA_THRESHOLD) -> list[int] | None:
    """``[x0, y0, x1, y1]`` of ``alpha > threshold`` in an (H, W) uint8 alpha; None where nothing is above it."""
    ys, xs = np.nonzero(np.asarray(alpha) > threshold)
    if not len(xs):
        return None
    return [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1]


def paste_sprite(rgba: np.ndarray, background: np.ndarray, scale: float, fx: float,
                 fy: float) -> tuple[np.ndarray, np.ndarray]:
    """``rgba`` (h, w, 4) uint8 scaled by ``scale`` and blended over ``background`` (H, W, 3) uint8 by its alpha.

    The sprite is the part of ``rgba`` with ``alpha > 0`` (soft edges come along), resized (Lanczos) to
    ``round(scale · its size)`` (at most the frame), and placed at ``x = round(fx · (W − width))``,
    ``y = round(fy · (H − height))``: fx = fy = 0 top left, 1 bottom right, wholly inside. Returns the photo
    (H, W, 3) uint8 and the object's mask (H, W) bool, ``pasted alpha · 255 > ALPHA_THRESHOLD``."""
    height, width = background.shape[:2]
    ys, xs = np.nonzero(rgba[..., 3] > 0)
    if not len(xs):
        raise ValueError("rgba has no pixel with alpha > 0: nothing to paste")
    sprite = Image.fromarray(rgba[ys.min():ys.max() + 1, xs.min():xs.max() + 1])
    size = (min(width, max(1, round(sprite.width * scale))), min(height, max(1, round(sprite.height * scale))))
    sprite = np.asarray(sprite.resize(size, Image.Resampling.LANCZOS), np.float32) / 255.0  # premultiplied inside
    x, y = round(fx * (width - size[0])), round(fy * (height - size[1]))
    frame = background.astype(np.float32) / 255.0
    region = frame[y:y + size[1], x:x + size[0]]
    alpha = sprite[..., 3:]
    region[:] = sprite[..., :3] * alpha + region * (1.0 - alpha)
    mask = np.zeros((height, width), bool)
    mask[y:y + size[1], x:x + size[0]] = alpha[..., 0] * 255.0 > ALPHA_THRESHOLD
    return (np.clip(frame, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8), mask


def cover(photo: np.ndarray, width: int, height: int, rng: np.random.Generator) -> np.ndarray:
    """uint8 (height, width, 3): ``photo`` (H, W, 3) scaled to cover the frame, a random crop of it."""
    h, w = photo.shape[:2]
    scale = max(width / w, height / h)
    size = (max(width, round(w * scale)), max(height, round(h * scale)))
    big = np.asarray(Image.fromarray(photo).resize(size, Image.Resampling.BICUBIC))
    y, x = rng.integers(size[1] - height + 1), rng.integers(size[0] - width + 1)
    return big[y:y + height, x:x + width]


def _clipped(canvas_size: int, left: int, top: int, width: int, height: int):
    """The overlap of a ``width`` × ``height`` layer at (left, top) with a ``canvas_size``² canvas, as
    (canvas slices, layer slices); None where they do not overlap."""
    x0, y0, x1, y1 = max(left, 0), max(top, 0), min(left + width, canvas_size), min(top + height, canvas_size)
    if x0 >= x1 or y0 >= y1:
        return None
    return (slice(y0, y1), slice(x0, x1)), (slice(y0 - top, y1 - top), slice(x0 - left, x1 - left))


def add_distractor(canvas: np.ndarray, backgrounds: list[np.ndarray], rng: np.random.Generator,
                   side: float, inside: tuple[slice, slice] | None = None) -> None:
    """Paint one distractor on ``canvas`` (S, S, 3) float32 in [0, 1], in place: a patch of a random photo of
    ``backgrounds`` (or, half the time, a procedural texture) cut out by a random polygon or ellipse about
    ``side`` px across (:data:`DISTRACTOR_SIDES`, aspect up to 1.6:1), at a random place (it may leave the
    window), painted only within ``inside`` (the (rows, columns) slices of the photo's frame in the window: the
    white padding around a photo is not part of it) when given. Not the object: a compact thing with a photo's
    texture and edges, as the people, tools and furniture of real photos are (copy-paste detection training
    pastes distractors for the same reason: Dwibedi et al., *Cut, Paste and Learn*, ICCV 2017)."""
    size = canvas.shape[0]
    d = side * np.exp(rng.uniform(np.log(DISTRACTOR_SIDES[0]), np.log(DISTRACTOR_SIDES[1])))
    aspect = np.exp(rng.uniform(-0.47, 0.47))
    w, h = max(4, round(d * np.sqrt(aspect))), max(4, round(d / np.sqrt(aspect)))
    shape = Image.new("L", (w, h), 0)
    if rng.random() < 0.3:
        ImageDraw.Draw(shape).ellipse([0, 0, w - 1, h - 1], fill=255)
    else:
        angles = np.sort(rng.uniform(0, 2 * np.pi, int(rng.integers(5, 12))))
        radii = rng.uniform(0.35, 1.0, len(angles))
        points = [((1 + r * np.cos(a)) * (w - 1) / 2, (1 + r * np.sin(a)) * (h - 1) / 2) for a, r in zip(angles, radii)]
        ImageDraw.Draw(shape).polygon(points, fill=255)
    if rng.random() < 0.5:
        photo = backgrounds[int(rng.integers(len(backgrounds)))]
        ph, pw = photo.shape[:2]
        cut = max(4, round(min(ph, pw) * rng.uniform(0.2, 1.0)))
        y, x = int(rng.integers(ph - cut + 1)), int(rng.integers(pw - cut + 1))
        texture = Image.fromarray(photo[y:y + cut, x:x + cut]).resize((w, h), Image.Resampling.BICUBIC)
    else:
        texture = Image.fromarray(procedural_background(max(w, h, 16), rng)[:h, :w])   # its textures need 16 px
    where = _clipped(size, int(rng.integers(-w // 2, size - w // 2 + 1)), int(rng.integers(-h // 2, size - h // 2 + 1)),
                     w, h)
    if where is None:
        return
    alpha = np.asarray(shape, np.float32)[where[1]][..., None] / 255.0
    if inside is not None:
        allowed = np.zeros((size, size, 1), np.float32)
        allowed[inside] = 1.0
        alpha = alpha * allowed[where[0]]
    layer = np.asarray(texture, np.float32)[where[1]] / 255.0
    canvas[where[0]] = layer * alpha + canvas[where[0]] * (1.0 - alpha)


def locator_sample(rgba: np.ndarray, backgrounds: list[np.ndarray], rng: np.random.Generator,
                   size: int = 128) -> tuple[np.ndarray, np.ndarray]:
    """One training pair of the object locator (module docstring) as the locator sees it: the input
    (size, size, 3) uint8 and the target (size, size) float32 in {0, 1}, the object's pixels.

    The photo is a random frame (:data:`FRAME_SIDES`, :data:`ASPECTS`) on a random background — a photo of
    ``backgrounds`` scaled to cover it (mirrored half the time), or with odds :data:`PROCEDURAL` a procedural one
    (gradients, noise, textures, clutter: the training pool of a dozen photos is too few to learn "the object is
    not the background" from) — with ``rgba``'s object at a random scale (:data:`OBJECT_FILLS`, its longer
    side ÷ the frame's shorter side) and place, wholly inside. The window is, with odds :data:`SECOND_LOOK`, a
    square around the object whose side makes the object span :data:`~psvh.data.r2n2.R2N2_FILL` of it, jittered
    in side and centre by :data:`SECOND_LOOK_JITTER` (the object kept inside), else the whole frame padded to a
    white square. With odds :data:`DISTRACTORS`, one or two distractors (:func:`add_distractor`) lie on the background
    under the object. Rendered at the window's resolution directly (the photo's part under the window bicubic,
    the object Lanczos, white outside the frame), not through a full-size photo: the same picture as
    ``square_crop`` of that photo up to resampling, at a fraction of the cost."""

    box = object_box(rgba[..., 3])
    if box is None:
        raise ValueError("rgba has no object pixel (alpha > ALPHA_THRESHOLD)")
    ys, xs = np.nonzero(rgba[..., 3] > 0)
    cut = rgba[ys.min():ys.max() + 1, xs.min():xs.max() + 1]             # soft edges come along
    longer = int(rng.integers(FRAME_SIDES[0], FRAME_SIDES[1] + 1))
    shorter = max(32, round(longer * rng.uniform(*ASPECTS)))
    width, height = (longer, shorter) if rng.random() < 0.5 else (shorter, longer)
    fill = np.exp(rng.uniform(np.log(OBJECT_FILLS[0]), np.log(OBJECT_FILLS[1])))
    scale = fill * min(width, height) / max(box[2] - box[0], box[3] - box[1])   # rgba px → frame px
    sprite_w, sprite_h = min(width, cut.shape[1] * scale), min(height, cut.shape[0] * scale)
    x, y = rng.random() * (width - sprite_w), rng.random() * (height - sprite_h)   # sprite's corner, frame px
    ox0, oy0 = x + (box[0] - xs.min()) * scale, y + (box[1] - ys.min()) * scale    # object box, frame px
    ox1, oy1 = x + (box[2] - xs.min()) * scale, y + (box[3] - ys.min()) * scale
    if rng.random() < SECOND_LOOK:
        object_side = max(ox1 - ox0, oy1 - oy0)
        side = object_side / R2N2_FILL * np.exp(rng.uniform(-SECOND_LOOK_JITTER, SECOND_LOOK_JITTER))
        slack = max(0.0, (side - object_side) / 2)                          # shifts that keep the object inside
        cx = (ox0 + ox1) / 2 + np.clip(rng.uniform(-1, 1) * SECOND_LOOK_JITTER * side, -slack, slack)
        cy = (oy0 + oy1) / 2 + np.clip(rng.uniform(-1, 1) * SECOND_LOOK_JITTER * side, -slack, slack)
        left, top = cx - side / 2, cy - side / 2
    else:
        side = float(max(width, height))
        left, top = (width - side) / 2, (height - side) / 2
    k = size / side                                                          # frame px → window px
    canvas = np.ones((size, size, 3), np.float32)
    frame = _clipped(size, round(-left * k), round(-top * k), max(1, round(width * k)), max(1, round(height * k)))
    if rng.random() < PROCEDURAL:
        behind = procedural_background(size, rng)
        if frame is not None:
            canvas[frame[0]] = behind[frame[0]].astype(np.float32) / 255.0
    else:  # the photo scaled to cover the frame at a random offset; only its part under the window is resampled
        photo = backgrounds[int(rng.integers(len(backgrounds)))]
        photo = np.ascontiguousarray(photo[:, ::-1]) if rng.random() < 0.5 else photo
        h, w = photo.shape[:2]
        cover_scale = max(width / w, height / h)                            # photo px → frame px
        ox, oy = rng.random() * (w * cover_scale - width), rng.random() * (h * cover_scale - height)
        if frame is not None:                                                # white outside the frame
            (rows, cols), _ = frame
            footprint = ((left + cols.start / k + ox) / cover_scale, (top + rows.start / k + oy) / cover_scale,
                         (left + cols.stop / k + ox) / cover_scale, (top + rows.stop / k + oy) / cover_scale)
            footprint = tuple(float(np.clip(v, 0, limit)) for v, limit in zip(footprint, (w, h, w, h)))
            part = Image.fromarray(photo).resize((cols.stop - cols.start, rows.stop - rows.start),
                                                 Image.Resampling.BICUBIC, box=footprint)
            canvas[rows, cols] = np.asarray(part, np.float32) / 255.0
    if rng.random() < DISTRACTORS and frame is not None:                    # under the object: it stays whole
        for _ in range(int(rng.integers(1, 3))):
            add_distractor(canvas, backgrounds, rng, max(ox1 - ox0, oy1 - oy0) * k, inside=frame[0])
    target = np.zeros((size, size), np.float32)
    sw, sh = max(1, round(sprite_w * k)), max(1, round(sprite_h * k))
    sprite = np.asarray(Image.fromarray(cut).resize((sw, sh), Image.Resampling.LANCZOS), np.float32) / 255.0
    where = _clipped(size, round((x - left) * k), round((y - top) * k), sw, sh)
    if where is not None:
        layer, alpha = sprite[where[1]][..., :3], sprite[where[1]][..., 3:]
        canvas[where[0]] = layer * alpha + canvas[where[0]] * (1.0 - alpha)    # premultiplied inside
        target[where[0]] = alpha[..., 0] * 255.0 > ALPHA_THRESHOLD
    return (np.clip(canvas, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8), target


class LocatorScenes(IterableDataset):
    """An endless stream of :func:`locator_sample` pairs as tensors: ``image`` (3, S, S) float32 in [0, 1] and
    ``mask`` (1, S, S) float32 in [0, 1].

    views: (M, V, h, w, 4) uint8 RGBA renderings (a split's :class:`~psvh.data.dataset.ModelIndex` ``rgba``, e.g.
    memory-mapped); backgrounds: uint8 (H, W, 3) photos (the training pool); recolour: the share of scenes whose
    object's colours are first replaced by a neutral material (:func:`psvh.data.augment.recolour_object`: greys
    and whites, as real ShapeNet objects mostly are; 0: no draw, the old stream). Deterministic per ``seed``:
    loader worker ``k`` of ``n`` draws from ``default_rng([seed, k, n])``."""

    def __init__(self, views: np.ndarray, backgrounds: list[np.ndarray], seed: int = 0, size: int = 128,
                 recolour: float = 0.0):
        super().__init__()
        if views.ndim != 5 or views.shape[-1] != 4:
            raise ValueError(f"views must be (M, V, h, w, 4) RGBA, got shape {views.shape}")
        if not backgrounds:
            raise ValueError("LocatorScenes needs at least one background photo")
        if not 0.0 <= recolour <= 1.0:
            raise ValueError(f"recolour must be a share in [0, 1], got {recolour}")
        self.views, self.backgrounds, self.seed, self.size = views, backgrounds, int(seed), int(size)
        self.recolour = float(recolour)

    def __iter__(self):
        info = get_worker_info()
        worker, workers = (0, 1) if info is None else (info.id, info.num_workers)
        rng = np.random.default_rng([self.seed, worker, workers])
        models, views = self.views.shape[:2]
        while True:
            rgba = np.asarray(self.views[int(rng.integers(models)), int(rng.integers(views))])
            if object_box(rgba[..., 3]) is None:       # an empty rendering teaches nothing about where objects are
                continue
            if self.recolour > 0 and rng.random() < self.recolour:
                rgb = recolour_object(rgba[..., :3].astype(np.float32) / 255.0, rng)
                rgba = np.concatenate([(rgb * 255.0 + 0.5).astype(np.uint8), rgba[..., 3:]], axis=-1)
            image, mask = locator_sample(rgba, self.backgrounds, rng, self.size)
            # numpy, not torch, for the conversion: small torch ops in the loader wake the intra-op thread pool
            yield {"image": torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1), np.float32) / 255.0),
                   "mask": torch.from_numpy(mask[None])}
