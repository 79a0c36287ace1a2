"""Natural-image backgrounds for training images (paper: half of them are blended with SUN crops).

Default source: the photographs bundled with scikit-image (no download). ``backgrounds_dir`` points at a
user's folder of JPEG/PNG images (e.g. SUN397) instead.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from PIL import Image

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


def load_backgrounds(backgrounds_dir: str | Path | None = None, min_side: int = 128,
                     max_side: int = 320) -> list[np.ndarray]:
    """Background photos as uint8 (H, W, 3) arrays, each at least ``min_side`` on both sides.

    Raises FileNotFoundError naming ``backgrounds_dir`` when it holds no usable image.
    """
    images: list[np.ndarray] = []
    if backgrounds_dir is None:
        import skimage.data

        for name in SKIMAGE_PHOTOS:
            try:
                loaded = getattr(skimage.data, name)()
            except Exception as exc:  # a photo that needs a download in this scikit-image version
                log.debug("skimage.data.%s unavailable: %s", name, exc)
                continue
            images.append(_to_rgb_uint8(loaded[0] if isinstance(loaded, tuple) else loaded))
    else:
        folder = Path(backgrounds_dir)
        paths = sorted(p for p in folder.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES) if folder.is_dir() else []
        for p in paths:
            try:
                with Image.open(p) as im:
                    images.append(np.asarray(im.convert("RGB")))
            except OSError as exc:
                log.warning("skipping unreadable background %s: %s", p, exc)
        if not images:
            raise FileNotFoundError(f"{folder}: no readable background images (jpg/png); "
                                    "set data.backgrounds_dir to a folder of photos, or null for the bundled ones")
    images = [_shrink(im, max_side) for im in images]
    return [im for im in images if min(im.shape[:2]) >= min_side]


def random_crop(backgrounds: list[np.ndarray], size: int, rng: np.random.Generator) -> np.ndarray:
    """A random ``size``² crop (uint8, H×W×3) of a random background, randomly mirrored."""
    image = backgrounds[rng.integers(len(backgrounds))]
    h, w = image.shape[:2]
    y, x = rng.integers(h - size + 1), rng.integers(w - size + 1)
    crop = image[y:y + size, x:x + size]
    return crop[:, ::-1] if rng.random() < 0.5 else crop
