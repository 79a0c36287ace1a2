"""Photos → network inputs: read, composite on white, crop to a square, resize to 128², and the K that goes with it.

Any PIL-readable file (PNG, JPEG, ...); EXIF orientation is applied first, so ``bbox`` and ``focal`` refer to the
image as a viewer shows it. RGBA / LA / palette-with-transparency images are composited on plain white, as the
training renderings are; grey and 16-bit images become 3 equal channels. The square fed to the network is the
largest centred square (or the ``bbox`` box, padded with white to a square around its centre), resized to
128×128 (bicubic, antialiased). The camera assumption is stated in :mod:`psvh.predict`.

:func:`read_photo` reads a file once (RGB on white, and its alpha where it has one); :func:`prepare` makes one
network input of it for a given box, so the automatic crop (:mod:`psvh.predict.autocrop`) reads each file once
for its two passes; :func:`load_image` is both.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageOps

from psvh.geometry import crop_intrinsics, intrinsics_matrix, r2n2_intrinsics, resize_intrinsics

INPUT_SIZE = 128
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
PREVIEW_SIDE = 512  # longer side (px) of the copy of the photo kept for the Rerun recording
ALPHA_MODES = ("RGBA", "LA", "PA", "La", "RGBa")
CROP_METHODS = ("alpha", "silhouette", "bbox", "centre")
MATTE_FADE = 0.5    # the automatic crop: how far a photo's background outside its object's matte is faded to white


class ImageError(ValueError):
    """An input that cannot be used; the message names the file."""


def training_intrinsics() -> torch.Tensor:
    """K (3, 3) float64 of the 128² network input during training: R2N2 137² camera, centre-cropped by 4 px."""
    return crop_intrinsics(r2n2_intrinsics(137, torch.float64), (137 - 128) // 2, (137 - 128) // 2)


def to_rgb_on_white(image: Image.Image) -> Image.Image:
    """Any PIL mode → RGB; transparency is composited on plain white (alpha 0 → (255, 255, 255))."""
    if image.mode in ("I", "I;16", "I;16B", "I;16L", "F"):  # high-bit-depth grey: scale to 8 bit
        a = np.asarray(image, dtype=np.float64)
        peak = 65535.0 if image.mode.startswith("I;16") or a.max() > 255 else 255.0
        image = Image.fromarray(np.clip(a / peak * 255.0 + 0.5, 0, 255).astype(np.uint8), "L")
    if image.mode == "P" and "transparency" in image.info:
        image = image.convert("RGBA")
    if image.mode in ALPHA_MODES:
        rgba = image.convert("RGBA")
        white = Image.new("RGBA", rgba.size, (255, 255, 255, 255))
        return Image.alpha_composite(white, rgba).convert("RGB")
    return image.convert("RGB")


def matte_on_white(rgb: Image.Image, alpha: np.ndarray, fade: float = 1.0) -> Image.Image:
    """The RGB image ``rgb`` with its background faded to white outside ``alpha`` (H, W) uint8, a matte of its
    object: each pixel becomes ``a·rgb + (1 − a)·(fade·white + (1 − fade)·rgb)`` with ``a = alpha / 255``.
    ``fade`` 1 replaces the background by plain white, as an image with alpha is composited
    (:func:`to_rgb_on_white`); 0.5 takes it half of the way, so that what the matte missed of the object (a thin
    leg, a wing tip) is still seen, at half its contrast; 0 returns the image. This is compositing on white with
    the alpha ``255 − fade·(255 − alpha)``, which is how it is computed (rounded to 8 bits)."""
    alpha = np.asarray(alpha, np.uint8)
    if alpha.shape != (rgb.size[1], rgb.size[0]):
        raise ValueError(f"alpha must be (H, W) = {(rgb.size[1], rgb.size[0])}, got {alpha.shape}")
    if not 0.0 <= fade <= 1.0:
        raise ValueError(f"fade must be in [0, 1], got {fade}")
    if fade != 1.0:
        alpha = np.rint(255.0 - fade * (255.0 - alpha.astype(np.float32))).astype(np.uint8)
    return to_rgb_on_white(Image.merge("RGBA", (*rgb.convert("RGB").split(), Image.fromarray(alpha, "L"))))


def square_box(width: int, height: int, bbox: tuple[int, int, int, int] | None) -> tuple[int, int, int]:
    """Top-left ``(x0, y0)`` and side ``s`` of the square crop, in original pixels (may extend outside the
    image only for a ``bbox`` ``(x0, y0, x1, y1)``, x1/y1 exclusive, which is padded symmetrically to a square)."""
    if bbox is None:
        s = min(width, height)
        return (width - s) // 2, (height - s) // 2, s
    x0, y0, x1, y1 = (int(v) for v in bbox)
    if x1 <= x0 or y1 <= y0:
        raise ImageError(f"--bbox {x0} {y0} {x1} {y1} is empty: expected x0 < x1 and y0 < y1")
    if x1 <= 0 or y1 <= 0 or x0 >= width or y0 >= height:
        raise ImageError(f"--bbox {x0} {y0} {x1} {y1} lies outside the {width}×{height} image")
    w, h = x1 - x0, y1 - y0
    s = max(w, h)
    return x0 - (s - w) // 2, y0 - (s - h) // 2, s


@dataclass
class Prepared:
    """A preprocessed input. image: (3, 128, 128) float32 RGB in [0, 1]; K: (3, 3) float32 intrinsics of that
    128² image (pixels); crop_box: [x0, y0, x1, y1] of the square in original pixels; size: original (W, H);
    bbox: the ``bbox`` given, or None; crop_method: how the square was chosen (one of :data:`CROP_METHODS`);
    object_box: the object's box in original pixels the square was made around (the ``bbox``, or the alpha /
    silhouette box; None for ``centre``); matte: how far the photo's background outside a matte of its object was
    faded to white before cropping (:func:`matte_on_white`'s ``fade``; 0: not matted; the automatic crop's,
    :func:`psvh.predict.reconstruct.crop_photos`); preview:
    uint8 (h, w, 3) copy of the photo, longer side ≤ :data:`PREVIEW_SIDE`, ``preview_scale`` = its width / W
    (None: not kept). Boxes: x1/y1 exclusive."""

    image: torch.Tensor
    K: torch.Tensor
    crop_box: list[int]
    size: tuple[int, int]
    bbox: list[int] | None = field(default=None)
    crop_method: str = "centre"
    object_box: list[int] | None = None
    matte: float = 0.0
    preview: np.ndarray | None = field(default=None, repr=False, compare=False)
    preview_scale: float = 1.0


@dataclass
class Photo:
    """A file read once: ``rgb`` the RGB image composited on white (EXIF orientation applied), ``alpha``
    (H, W) uint8 where the file has transparency (else None)."""

    path: Path
    rgb: Image.Image
    alpha: np.ndarray | None = None
    _preview: tuple | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def size(self) -> tuple[int, int]:
        return self.rgb.size

    def matted(self, alpha: np.ndarray, fade: float) -> Photo:
        """This photo with ``alpha`` (H, W) uint8 as its object's matte: ``rgb``'s background faded to white by
        ``fade`` outside it (:func:`matte_on_white`); the preview stays this photo's (the recording shows the photo
        as given)."""
        photo = Photo(self.path, matte_on_white(self.rgb, alpha, fade), np.asarray(alpha, np.uint8))
        photo._preview = self.preview()
        return photo

    def preview(self) -> tuple[np.ndarray, float]:
        """uint8 (h, w, 3) copy of ``rgb``, longer side ≤ :data:`PREVIEW_SIDE`, and its scale h / H (once)."""
        if self._preview is None:
            width, height = self.rgb.size
            scale = min(1.0, PREVIEW_SIDE / max(width, height))
            small = self.rgb if scale == 1.0 else self.rgb.resize(
                (max(1, round(width * scale)), max(1, round(height * scale))), Image.Resampling.BILINEAR)
            self._preview = (np.asarray(small), small.size[0] / width)
        return self._preview


def read_photo(path: str | os.PathLike) -> Photo:
    """Read ``path`` (EXIF orientation applied) into a :class:`Photo`. Raises :class:`ImageError` naming it."""
    path = Path(path)
    try:
        with Image.open(path) as raw:
            raw.load()
            image = ImageOps.exif_transpose(raw)
            alpha = None
            if image.mode in ALPHA_MODES or (image.mode == "P" and "transparency" in image.info):
                alpha = np.asarray(image.convert("RGBA"))[..., 3].copy()
            return Photo(path, to_rgb_on_white(image), alpha)
    except (OSError, ValueError, SyntaxError, Image.DecompressionBombError) as exc:
        reason = "no such file" if isinstance(exc, FileNotFoundError) else f"{type(exc).__name__}: {exc}"
        raise ImageError(f"{path}: cannot read image ({reason})") from exc


def square_crop(image: Image.Image, square, size: int = INPUT_SIZE, keep=None) -> Image.Image:
    """``square`` ``[x0, y0, x1, y1]`` (original pixels, x1/y1 exclusive) of the RGB ``image``, resized to
    ``size``² (bicubic, antialiased); white where it lies outside the image, and outside ``keep`` (a box in the
    same pixels) when one is given. The one way a square of a photo becomes a network input."""
    width, height = image.size
    x0, y0, x1, y1 = (int(v) for v in square)
    kx0, ky0, kx1, ky1 = (0, 0, width, height) if keep is None else (int(v) for v in keep)
    inside = (max(x0, kx0, 0), max(y0, ky0, 0), min(x1, kx1, width), min(y1, ky1, height))
    if inside == (x0, y0, x1, y1):
        out = image.crop(inside)
    else:
        out = Image.new("RGB", (x1 - x0, y1 - y0), (255, 255, 255))
        if inside[0] < inside[2] and inside[1] < inside[3]:
            out.paste(image.crop(inside), (inside[0] - x0, inside[1] - y0))
    if out.size != (size, size):
        out = out.resize((size, size), Image.Resampling.BICUBIC, reducing_gap=None)
    return out


def prepare(photo: Photo, bbox: tuple[int, int, int, int] | None = None, focal: float | None = None) -> Prepared:
    """One 128² network input of ``photo``: the largest centred square, or the square around ``bbox``
    (original pixels, x1/y1 exclusive; only its pixels kept, the rest of the square white), resized to 128².
    K: the training camera (:func:`training_intrinsics`) without ``focal``; with it (pixels of the original
    image, principal point at its centre) K follows the crop and the resize. ``crop_method`` is ``bbox`` or
    ``centre``; the automatic crop replaces it. Raises :class:`ImageError` when ``bbox`` does not fit."""
    image = photo.rgb
    width, height = image.size
    try:
        x0, y0, s = square_box(width, height, bbox)
    except ImageError as exc:
        raise ImageError(f"{photo.path}: {exc}") from None
    square = square_crop(image, (x0, y0, x0 + s, y0 + s), keep=bbox)  # only the box's pixels kept
    array = np.asarray(square, dtype=np.float32) / 255.0
    if focal is None:
        K = training_intrinsics()
    else:
        K = resize_intrinsics(crop_intrinsics(intrinsics_matrix(float(focal), width, height, dtype=torch.float64),
                                              x0, y0), INPUT_SIZE / s)
    given = None if bbox is None else [int(v) for v in bbox]
    preview, scale = photo.preview()
    return Prepared(torch.from_numpy(np.ascontiguousarray(array.transpose(2, 0, 1))), K.float(),
                    [x0, y0, x0 + s, y0 + s], (width, height), given, "centre" if given is None else "bbox", given,
                    preview=preview, preview_scale=scale)


def load_image(path: str | os.PathLike, bbox: tuple[int, int, int, int] | None = None,
               focal: float | None = None) -> Prepared:
    """:func:`read_photo` then :func:`prepare`: read ``path``, composite on white, crop to a square (centred, or
    around ``bbox``) and resize to 128², with its K.

    Raises :class:`ImageError` naming ``path`` when the file is missing, not an image or corrupt, or ``bbox``
    does not fit it.
    """
    return prepare(read_photo(path), bbox, focal)


def expand_inputs(items: list[str]) -> list[Path]:
    """Files as given; a folder → its PNG/JPEG files (:data:`IMAGE_SUFFIXES`, any case), sorted."""
    paths: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            paths += sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES and q.is_file())
        else:
            paths.append(p)
    return paths
