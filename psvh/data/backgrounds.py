"""Natural-image backgrounds for training images (paper: half of them are blended with SUN crops).

Default source: the photographs bundled with scikit-image (no download). ``backgrounds_dir`` points at a
user's folder of JPEG/PNG images (e.g. SUN397) instead.

Test backgrounds are held out: the photo list is split once, by a fixed rule, into a training pool and a
held-out pool (:func:`split_pool`), and the data module blends training images with the first and val/test
images (Table 2) with the second only, so no test background is ever seen in training. The rule: sort the
photo names (scikit-image photo names, or paths relative to ``backgrounds_dir``); the photo at sorted index
``i`` is held out when ``i % 5 == min(2, n - 1)`` — every fifth photo (~20 %), at least one, and with n ≥ 2
at least one left to train on. It depends only on the names, not on which photos load, so a photo that fails
to read never moves another across the split. For the 14 scikit-image photos: camera, grass and rocket are
held out; for a folder of 3 images, the third.

Procedural backgrounds (:func:`procedural_background`, download-free) add to the training pool only, as a share
of the training backgrounds (``data.augment.procedural_backgrounds``): linear gradients, fractal value noise,
stripe and checker textures, and clutter (random rectangles, ellipses, polygons and lines over a gradient). A
dozen photos are few to learn "the object is not the background" from; these vary colour, frequency and edges
without limit. Val / test backgrounds stay the held-out photos.
"""

from __future__ import annotations

import functools
import logging
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

log = logging.getLogger(__name__)

# scikit-image's bundled photographs (shipped inside the wheel, readable offline)
SKIMAGE_PHOTOS = ("astronaut", "coffee", "chelsea", "rocket", "camera", "brick", "grass", "gravel", "moon",
                  "coins", "clock", "stereo_motorcycle", "hubble_deep_field", "immunohistochemistry")
IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".webp"}


def _to_rgb_uint8(array: np.ndarray) -> np.ndarray:
    array = np.asarray(array)
    if array.dtype != np.uint8:
        array = np.clip(array * (255.0 if array.max() <= 1.0 else 1.0), 0, 255).astype(np.uint8)
    if array.ndim == 2:
        array = np.repeat(array[..., None], 3, axis=-1)
    return np.ascontiguousarray(array[..., :3])


def _shrink(array: np.ndarray, max_side: int) -> np.ndarray:
    """Downscale so the longer side is ≤ max_side: crops then look like scenes, not texture close-ups."""
    h, w = array.shape[:2]
    if max(h, w) <= max_side:
        return array
    s = max_side / max(h, w)
    return np.asarray(Image.fromarray(array).resize((max(1, round(w * s)), max(1, round(h * s))),
                                                    Image.BILINEAR))


POOLS = ("all", "train", "heldout")


def split_pool(names: list[str]) -> tuple[list[str], list[str]]:
    """The fixed split of a photo list (module docstring): ``(train, heldout)`` names, each sorted.

    Raises ValueError when fewer than 2 names leave a side empty.
    """
    ordered = sorted(names)
    n = len(ordered)
    if n < 2:
        raise ValueError(f"{n} background photo(s): at least 2 are needed so that the test backgrounds are held "
                         "out from training; add photos to data.backgrounds_dir")
    k = min(2, n - 1)
    return ([m for i, m in enumerate(ordered) if i % 5 != k], [m for i, m in enumerate(ordered) if i % 5 == k])


def load_backgrounds(backgrounds_dir: str | Path | None = None, min_side: int = 128,
                     max_side: int = 320, pool: str = "all") -> list[np.ndarray]:
    """Background photos as uint8 (H, W, 3) arrays, each at least ``min_side`` on both sides.

    Args:
        pool: ``train`` (for training images), ``heldout`` (for val / test images, never seen in training) or
            ``all`` (every photo; not for training runs that are tested on backgrounds).

    Raises FileNotFoundError naming ``backgrounds_dir`` when it holds no usable image (or none in ``pool``).
    """
    if pool not in POOLS:
        raise ValueError(f"pool must be one of {POOLS}, got {pool!r}")
    images: list[np.ndarray] = []
    if backgrounds_dir is None:
        import skimage.data

        names = list(SKIMAGE_PHOTOS) if pool == "all" else split_pool(list(SKIMAGE_PHOTOS))[pool == "heldout"]
        for name in names:
            try:
                loaded = getattr(skimage.data, name)()
            except Exception as exc:  # a photo that needs a download in this scikit-image version
                log.debug("skimage.data.%s unavailable: %s", name, exc)
                continue
            images.append(_to_rgb_uint8(loaded[0] if isinstance(loaded, tuple) else loaded))
        where = f"scikit-image photos {names}"
    else:
        folder = Path(backgrounds_dir)
        paths = sorted(p for p in folder.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES) if folder.is_dir() else []
        if pool != "all" and paths:
            by_name = {p.relative_to(folder).as_posix(): p for p in paths}
            keep = set(split_pool(list(by_name))[pool == "heldout"])
            paths = [p for name, p in sorted(by_name.items()) if name in keep]
        for p in paths:
            try:
                with Image.open(p) as im:
                    images.append(np.asarray(im.convert("RGB")))
            except OSError as exc:
                log.warning("skipping unreadable background %s: %s", p, exc)
        if not images:
            raise FileNotFoundError(f"{folder}: no readable background images (jpg/png) in the {pool} pool; "
                                    "set data.backgrounds_dir to a folder of photos, or null for the bundled ones")
        where = str(folder)
    images = [_shrink(im, max_side) for im in images]
    images = [im for im in images if min(im.shape[:2]) >= min_side]
    if not images:
        raise FileNotFoundError(f"{where}: no background photo of at least {min_side} px a side in the {pool} pool")
    return images


def random_crop(backgrounds: list[np.ndarray], size: int, rng: np.random.Generator) -> np.ndarray:
    """A random ``size``² crop (uint8, H×W×3) of a random background, randomly mirrored."""
    image = backgrounds[rng.integers(len(backgrounds))]
    h, w = image.shape[:2]
    y, x = rng.integers(h - size + 1), rng.integers(w - size + 1)
    crop = image[y:y + size, x:x + size]
    return crop[:, ::-1] if rng.random() < 0.5 else crop


PROCEDURAL_KINDS = ("gradient", "noise", "texture", "clutter")


@functools.lru_cache(maxsize=4)
def _pixel_grid(size: int) -> tuple[np.ndarray, np.ndarray]:
    """Row and column coordinates (size, size) float32, read-only (cached: every procedural background uses them)."""
    y, x = np.mgrid[0:size, 0:size].astype(np.float32)
    y.flags.writeable = x.flags.writeable = False
    return y, x


def _colours(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` random RGB colours in [0, 1], (n, 3) float32: uniform in the cube, each pulled towards its grey by
    a random amount, so that muted and saturated colours both occur."""
    rgb = rng.random((n, 3))
    grey = rgb.mean(axis=1, keepdims=True)
    return (grey + rng.random((n, 1)) * (rgb - grey)).astype(np.float32)


def _ramp(t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A field ``t`` (H, W) in [0, 1] coloured along a ramp of two random colours: (H, W, 3) float32."""
    c0, c1 = _colours(2, rng)
    t = t.astype(np.float32, copy=False)
    # per channel, then stacked: numpy's broadcast over an innermost axis of 3 is ~8x slower
    return np.stack([c0[i] + t * (c1[i] - c0[i]) for i in range(3)], axis=-1)


def _gradient(size: int, rng: np.random.Generator) -> np.ndarray:
    angle = rng.uniform(0.0, 2.0 * np.pi)
    y, x = _pixel_grid(size)
    t = x * np.float32(np.cos(angle)) + y * np.float32(np.sin(angle))
    return _ramp((t - t.min()) / max(float(np.ptp(t)), 1e-6), rng)


def _value_noise(size: int, rng: np.random.Generator) -> np.ndarray:
    """Fractal value noise in [0, 1], (size, size): octaves of random grids (2¹–2⁷ cells a side) resized
    bicubically, amplitude × a random persistence per octave; summed at ≤ 32² and resized once (the finest
    octave's cells are then ≥ size/32 pixels)."""
    octaves, persistence = int(rng.integers(2, 6)), rng.uniform(0.35, 0.7)
    start, work = int(rng.integers(1, 4)), min(size, 32)
    field, amplitude = np.zeros((work, work), np.float32), 1.0
    for o in range(octaves):
        cells = min(work, 2 ** (start + o))
        grid = Image.fromarray(rng.random((cells, cells)).astype(np.float32))
        field += amplitude * np.asarray(grid.resize((work, work), Image.BICUBIC), dtype=np.float32)
        amplitude *= persistence
    field = np.asarray(Image.fromarray(field).resize((size, size), Image.BICUBIC), dtype=np.float32)
    return (field - field.min()) / max(float(np.ptp(field)), 1e-6)


def _noise(size: int, rng: np.random.Generator) -> np.ndarray:
    return _ramp(_value_noise(size, rng), rng)


def _texture(size: int, rng: np.random.Generator) -> np.ndarray:
    """Stripes (a sine of random period and orientation, hard or soft) or a checkerboard, rotated."""
    angle, period = rng.uniform(0.0, np.pi), rng.uniform(4.0, size / 2)
    y, x = _pixel_grid(size)
    cos, sin, scale = (np.float32(v) for v in (np.cos(angle), np.sin(angle), 2 * np.pi / period))
    u = (x * cos + y * sin) * scale
    if rng.random() < 0.5:
        v = (y * cos - x * sin) * scale
        t = (np.sin(u) * np.sin(v) > 0).astype(np.float32)
    else:
        t = 0.5 + 0.5 * np.sin(u)
        if rng.random() < 0.5:
            t = (t > 0.5).astype(np.float32)
    return _ramp(t, rng)


def _clutter(size: int, rng: np.random.Generator) -> np.ndarray:
    """Random rectangles, ellipses, polygons and lines in random colours over a gradient or noise."""
    base = _gradient(size, rng) if rng.random() < 0.5 else _noise(size, rng)
    canvas = Image.fromarray(np.round(base * 255).astype(np.uint8))
    draw = ImageDraw.Draw(canvas)
    for _ in range(int(rng.integers(3, 16))):
        colour = tuple(int(c) for c in np.round(_colours(1, rng)[0] * 255))
        shape = int(rng.integers(4))
        x0, y0 = rng.uniform(-0.2, 1.0, size=2) * size
        w, h = rng.uniform(0.05, 0.6, size=2) * size
        if shape == 0:
            draw.rectangle([x0, y0, x0 + w, y0 + h], fill=colour)
        elif shape == 1:
            draw.ellipse([x0, y0, x0 + w, y0 + h], fill=colour)
        elif shape == 2:
            corners = rng.uniform(-0.1, 1.1, size=(int(rng.integers(3, 7)), 2)) * size
            draw.polygon([tuple(p) for p in corners], fill=colour)
        else:
            draw.line([x0, y0, x0 + w * rng.choice([-1, 1]), y0 + h], fill=colour,
                      width=int(rng.integers(1, max(2, size // 16))))
    return np.asarray(canvas, dtype=np.float32) / 255.0


_PROCEDURAL = {"gradient": _gradient, "noise": _noise, "texture": _texture, "clutter": _clutter}


def plain_background(size: int, rng: np.random.Generator) -> np.ndarray:
    """One plain colour, ``size``² (uint8, H×W×3): half of the time a random colour of :func:`_colours`, else a
    light grey in [0.7, 1] (near the renderings' white), so that S-Net meets objects on flat backgrounds that
    are not white."""
    colour = _colours(1, rng)[0] if rng.random() < 0.5 else np.full(3, rng.uniform(0.7, 1.0), np.float32)
    return np.broadcast_to(np.round(colour * 255.0).astype(np.uint8), (size, size, 3)).copy()


def procedural_background(size: int, rng: np.random.Generator, kind: str | None = None) -> np.ndarray:
    """A download-free ``size``² background (uint8, H×W×3) of a random kind of :data:`PROCEDURAL_KINDS` (or
    ``kind``), a function of ``rng``'s state only."""
    if kind is None:
        kind = PROCEDURAL_KINDS[int(rng.integers(len(PROCEDURAL_KINDS)))]
    if kind not in _PROCEDURAL:
        raise ValueError(f"procedural background kind must be one of {PROCEDURAL_KINDS}, got {kind!r}")
    image = _PROCEDURAL[kind](size, rng)
    return np.round(np.clip(image, 0.0, 1.0) * 255.0).astype(np.uint8)
