"""Training-time image augmentation: colour jitter, exposure (gamma), blur, sensor noise and JPEG artefacts (and,
before the blend, object recolouring; :func:`recolour_object`).

It acts on the composited RGB image of a training item — after the background blend, before any network
normalisation — and never on its targets (silhouette, voxels, pose, K). Every op below is a plain function of
an image and its parameters; :class:`ImageAugment` draws the parameters from the item's generator
(:meth:`psvh.data.dataset.R2N2Views._rng`: a function of ``(seed, epoch, item, torch.initial_seed())``), so an
augmented item is the same for the same seed and epoch, in the main process or in any loader worker.

Images: float32 (3, H, W) RGB in [0, 1], channels first as in a dataset item (contiguous channel planes: the
3×3 colour maps are one matrix product and nothing broadcasts over an innermost axis of 3, which numpy does
several times slower); every op returns a new float32 array of the same shape, clipped to [0, 1]. Grey is the
Rec. 601 luma ``0.299 R + 0.587 G + 0.114 B`` (torchvision's ``rgb_to_grayscale``).

Order within one image, fixed: brightness → contrast → saturation → hue (one affine map,
:func:`jitter_colour`) → gamma → blur → noise → JPEG (the scene's light and colour, then the lens, then the
sensor, then the encoder). Only enabled ops draw numbers, so turning one op on leaves the draws of the crop and
background before it unchanged; an all-off :class:`ImageAugment` is the identity and the data module does not
even call it (:attr:`ImageAugment.enabled`).

The data config's ``augment`` group (``conf/data/augment/``: ``none``, the default, and ``sim_to_real``) builds
it with ``_target_``. Stage keys leave an all-off ``augment`` out (:func:`augment_enabled`), so checkpoints
trained before augmentation existed keep their keys; turning any op on changes them.
"""

from __future__ import annotations

import io
import math
from collections.abc import Mapping, Sequence

import numpy as np
from PIL import Image
from scipy.ndimage import gaussian_filter
from scipy.special import ndtri

LUMA = np.array([0.299, 0.587, 0.114], dtype=np.float32)
BLUR_TRUNCATE = 3.0  # the Gaussian kernel's radius in sigmas: round(3 sigma) pixels each side
# standard normal quantiles of 2^16 equiprobable levels, rescaled to unit variance (tails at ±4.3): a uint16 draw
# indexes them, 3x cheaper than numpy's float32 standard_normal
NORMAL_LEVELS = ndtri((np.arange(2 ** 16) + 0.5) / 2 ** 16).astype(np.float32)
NORMAL_LEVELS /= NORMAL_LEVELS.std()


def _check_image(image: np.ndarray) -> None:
    if image.ndim != 3 or image.shape[0] != 3 or image.dtype != np.float32:
        raise ValueError(f"expected a float32 (3, H, W) RGB image, got {image.dtype} {tuple(image.shape)}")


def _clip(image: np.ndarray) -> np.ndarray:
    return np.clip(image, 0.0, 1.0, out=image)


def _colour_map(image: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """``matrix @ rgb`` at every pixel of a (3, H, W) image (``matrix``: (k, 3)) → (k, H, W)."""
    return (matrix @ image.reshape(3, -1)).reshape(len(matrix), *image.shape[1:])


def grey(image: np.ndarray) -> np.ndarray:
    """Rec. 601 luma of a (3, H, W) image: (1, H, W) float32."""
    return _colour_map(image, LUMA[None])


def adjust_brightness(image: np.ndarray, factor: float) -> np.ndarray:
    """Every channel times ``factor`` (0 black, 1 unchanged), clipped."""
    return _clip(image * np.float32(factor))


def adjust_contrast(image: np.ndarray, factor: float) -> np.ndarray:
    """Blend towards the image's mean grey: ``factor · x + (1 − factor) · mean(grey(x))`` (0 a flat grey)."""
    mean = np.float32(grey(image).mean())
    return _clip(image * np.float32(factor) + np.float32(1.0 - factor) * mean)


def adjust_saturation(image: np.ndarray, factor: float) -> np.ndarray:
    """Blend each pixel towards its own grey: ``factor · x + (1 − factor) · grey(x)`` (0 greyscale)."""
    return _clip(image * np.float32(factor) + np.float32(1.0 - factor) * grey(image))


def hue_matrix(turns: float) -> np.ndarray:
    """The 3×3 rotation of RGB space by ``turns`` (1 = 360°) about the grey axis (1, 1, 1)/√3 (Rodrigues), as a
    float32 matrix ``R`` with ``rgb' = R @ rgb``. Greys are fixed; 1/3 turn maps red → green → blue → red."""
    theta = 2.0 * math.pi * turns
    k = np.full(3, 1.0 / math.sqrt(3.0))
    cross = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    rotation = math.cos(theta) * np.eye(3) + math.sin(theta) * cross + (1.0 - math.cos(theta)) * np.outer(k, k)
    return rotation.astype(np.float32)


def rotate_hue(image: np.ndarray, turns: float) -> np.ndarray:
    """Rotate every pixel's colour by ``turns`` about the grey axis (:func:`hue_matrix`), clipped."""
    return _clip(_colour_map(image, hue_matrix(turns)))


def jitter_colour(image: np.ndarray, brightness: float = 1.0, contrast: float = 1.0, saturation: float = 1.0,
                  turns: float = 0.0) -> np.ndarray:
    """Brightness, contrast, saturation and hue in that order as one affine map, clipped once at the end:
    ``M x + (1 − c) · b · mean(grey(x))`` with ``M = c · b · R_hue · S`` (each op is linear in x except the
    contrast's mean, and greys stay grey under S and R). Equal to :func:`adjust_brightness`, ...,
    :func:`rotate_hue` in turn wherever those clip nothing; 4× cheaper."""
    s = np.float32(saturation)
    S = s * np.eye(3, dtype=np.float32) + (np.float32(1.0) - s) * np.outer(np.ones(3, np.float32), LUMA)
    M = np.float32(contrast * brightness) * (hue_matrix(turns) @ S)
    offset = np.float32((1.0 - contrast) * brightness) * np.float32(grey(image).mean()) if contrast != 1 else 0
    return _clip(_colour_map(image, M) + offset)


def adjust_gamma(image: np.ndarray, gamma: float) -> np.ndarray:
    """``x ** gamma``: gamma < 1 brightens the mid-tones (over-exposure), > 1 darkens them; 0 and 1 stay.
    Computed as ``exp(gamma · log x)`` (numpy's vectorised exp and log: twice as fast as its float32 power)."""
    with np.errstate(divide="ignore"):  # log 0 = -inf, exp(-inf) = 0
        return _clip(np.exp(np.log(image) * np.float32(gamma)))


def gaussian_blur(image: np.ndarray, sigma: float) -> np.ndarray:
    """A Gaussian blur of ``sigma`` pixels over the two image axes (not across channels): scipy's separable
    normalised kernel of radius ``round(BLUR_TRUNCATE · sigma)``, mirrored at the border (``reflect``), so a
    constant image is unchanged."""
    return _clip(gaussian_filter(image, sigma=(0.0, sigma, sigma), mode="reflect", truncate=BLUR_TRUNCATE))


def add_noise(image: np.ndarray, std: float, rng: np.random.Generator) -> np.ndarray:
    """Additive Gaussian noise of standard deviation ``std`` (image units), independent per pixel and
    channel (a sensor's read noise), clipped. The normal draws are :data:`NORMAL_LEVELS` indexed by uniform
    uint16 draws (a 2^16-level inverse CDF)."""
    levels = np.frombuffer(rng.bytes(2 * image.size), dtype=np.uint16)
    noise = np.take(NORMAL_LEVELS, levels).reshape(image.shape)
    return _clip(image + np.float32(std) * noise)


def jpeg_roundtrip(image: np.ndarray, quality: int) -> np.ndarray:
    """The image encoded as a JPEG of ``quality`` (1–95, Pillow's scale; its default 4:2:0 chroma subsampling)
    in memory and decoded again: blocking, ringing and chroma bleeding, as in photos from the web."""
    pixels = Image.fromarray(np.round(image * 255.0).astype(np.uint8).transpose(1, 2, 0))
    buffer = io.BytesIO()
    pixels.save(buffer, format="JPEG", quality=int(quality))
    buffer.seek(0)
    with Image.open(buffer) as decoded:
        rgb = np.asarray(decoded.convert("RGB")).transpose(2, 0, 1)
    return rgb.astype(np.float32) / np.float32(255.0)


def _range(name: str, value, low: float, high: float) -> tuple[float, float]:
    if not isinstance(value, Sequence) or isinstance(value, str) or len(value) != 2:
        raise ValueError(f"data.augment.{name} must be a [min, max] pair, got {value!r}")
    lo, hi = float(value[0]), float(value[1])
    if not low <= lo <= hi <= high:
        raise ValueError(f"data.augment.{name} must be [min, max] with {low} <= min <= max <= {high}, got {value!r}")
    return lo, hi


class ImageAugment:
    """The training-time augmentation of one composited image (module docstring); all-off by default.

    Args:
        brightness: factor drawn from U[max(0, 1 − b), 1 + b] (torchvision's ColorJitter convention); 0 = off.
        contrast: factor from U[max(0, 1 − c), 1 + c] of :func:`adjust_contrast`; 0 = off.
        saturation: factor from U[max(0, 1 − s), 1 + s] of :func:`adjust_saturation`; 0 = off.
        hue: rotation from U[−h, h] turns about the grey axis (:func:`rotate_hue`), 0 ≤ h ≤ 0.5; 0 = off.
        gamma: exponent drawn log-uniformly from [e^−g, e^g] (:func:`adjust_gamma`; 0.3 → [0.74, 1.35]); 0 = off.
        blur_prob: probability of a Gaussian blur; blur_sigma: its sigma's [min, max] in pixels (uniform).
        noise_std: maximum standard deviation of additive Gaussian noise; each image draws its own from
            U[0, noise_std] (image units, [0, 1]); 0 = off.
        jpeg_prob: probability of a JPEG round trip; jpeg_quality: its quality's [min, max] (uniform integer).
        procedural_backgrounds: of the training images that get a background (``data.background_prob``), the
            share whose background is procedural (:func:`psvh.data.backgrounds.procedural_background`) rather
            than a photo of the training pool; 0 = photos only. Never used for val / test backgrounds.
        plain_backgrounds: of the training images that get a background, the share on one plain colour
            (:func:`psvh.data.backgrounds.plain_background`), drawn before the procedural share; 0 = none.
        object_recolour: probability that the object's own colours are replaced, before the blend, by a neutral
            material (:func:`recolour_object`: greys and whites like airliners, grey chairs, black or white
            cars), so that no colour means "background"; 0 = off.
    """

    def __init__(self, brightness: float = 0.0, contrast: float = 0.0, saturation: float = 0.0, hue: float = 0.0,
                 gamma: float = 0.0, blur_prob: float = 0.0, blur_sigma: Sequence[float] = (0.4, 1.2),
                 noise_std: float = 0.0, jpeg_prob: float = 0.0, jpeg_quality: Sequence[int] = (40, 90),
                 procedural_backgrounds: float = 0.0, plain_backgrounds: float = 0.0,
                 object_recolour: float = 0.0):
        for name, value in (("brightness", brightness), ("contrast", contrast), ("saturation", saturation),
                            ("gamma", gamma), ("noise_std", noise_std)):
            if not float(value) >= 0.0:
                raise ValueError(f"data.augment.{name} must be >= 0, got {value!r}")
        if not 0.0 <= float(hue) <= 0.5:
            raise ValueError(f"data.augment.hue must be in [0, 0.5] turns, got {hue!r}")
        for name, value in (("blur_prob", blur_prob), ("jpeg_prob", jpeg_prob),
                            ("procedural_backgrounds", procedural_backgrounds),
                            ("plain_backgrounds", plain_backgrounds), ("object_recolour", object_recolour)):
            if not 0.0 <= float(value) <= 1.0:
                raise ValueError(f"data.augment.{name} must be a probability in [0, 1], got {value!r}")
        self.brightness, self.contrast, self.saturation = float(brightness), float(contrast), float(saturation)
        self.hue, self.gamma, self.noise_std = float(hue), float(gamma), float(noise_std)
        self.blur_prob, self.jpeg_prob = float(blur_prob), float(jpeg_prob)
        self.blur_sigma = _range("blur_sigma", blur_sigma, 1e-3, 10.0)
        self.jpeg_quality = tuple(int(q) for q in _range("jpeg_quality", jpeg_quality, 1, 95))
        self.procedural_backgrounds = float(procedural_backgrounds)
        self.plain_backgrounds, self.object_recolour = float(plain_backgrounds), float(object_recolour)

    @property
    def image_ops_enabled(self) -> bool:
        """Whether :meth:`__call__` changes anything (backgrounds and object recolouring act in the blend)."""
        return any(x > 0 for x in (self.brightness, self.contrast, self.saturation, self.hue, self.gamma,
                                   self.blur_prob, self.noise_std, self.jpeg_prob))

    @property
    def enabled(self) -> bool:
        """Whether training items differ from unaugmented ones at all."""
        return self.image_ops_enabled or any(x > 0 for x in (self.procedural_backgrounds, self.plain_backgrounds,
                                                             self.object_recolour))

    def __repr__(self) -> str:
        fields = ", ".join(f"{k}={v!r}" for k, v in vars(self).items())
        return f"ImageAugment({fields})"

    @staticmethod
    def _factor(spread: float, rng: np.random.Generator) -> float:
        return float(rng.uniform(max(0.0, 1.0 - spread), 1.0 + spread))

    def __call__(self, image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The augmented copy of ``image`` (float32 (3, H, W) in [0, 1]), its parameters drawn from ``rng`` in
        the module docstring's order (only enabled ops draw)."""
        _check_image(image)
        out = image.copy()
        colour = [self._factor(spread, rng) if spread > 0 else 1.0
                  for spread in (self.brightness, self.contrast, self.saturation)]
        colour.append(float(rng.uniform(-self.hue, self.hue)) if self.hue > 0 else 0.0)
        if colour != [1.0, 1.0, 1.0, 0.0]:
            out = jitter_colour(out, *colour)
        if self.gamma > 0:
            out = adjust_gamma(out, math.exp(rng.uniform(-self.gamma, self.gamma)))
        if self.blur_prob > 0 and rng.random() < self.blur_prob:
            out = gaussian_blur(out, float(rng.uniform(*self.blur_sigma)))
        if self.noise_std > 0:
            out = add_noise(out, float(rng.uniform(0.0, self.noise_std)), rng)
        if self.jpeg_prob > 0 and rng.random() < self.jpeg_prob:
            out = jpeg_roundtrip(out, int(rng.integers(self.jpeg_quality[0], self.jpeg_quality[1] + 1)))
        return out


def recolour_object(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The object's colours replaced by a neutral material: float32 (H, W, 3) RGB in [0, 1] (the rendering's
    pixels before the blend; alpha is untouched) → a new array of the same shape.

    Its luma is mapped linearly onto a random grey range — half of the time a light one, [U(0.5, 0.85), 1]
    (white and light-grey objects), else the sorted pair of two U(0, 1) draws — then tinted by up to ±8 % per
    channel and mixed back with up to half of the original colour. Shading stays (the luma's variation);
    the hue goes. Draws, in order: the range (2 or 3 numbers), the tint (3), the mix (1)."""
    grey = np.clip(rgb @ LUMA, 0.0, 1.0)
    if rng.random() < 0.5:
        lo, hi = rng.uniform(0.5, 0.85), 1.0
    else:
        lo, hi = np.sort(rng.uniform(0.0, 1.0, 2))
    tint = 1.0 + rng.uniform(-0.08, 0.08, 3)
    keep = 0.5 * rng.uniform(0.0, 1.0)
    neutral = np.clip((lo + (hi - lo) * grey)[..., None] * tint.astype(np.float32), 0.0, 1.0)
    return (neutral * np.float32(1.0 - keep) + rgb * np.float32(keep)).astype(np.float32)


def as_augment(augment: ImageAugment | Mapping | None) -> ImageAugment | None:
    """An :class:`ImageAugment` from the data config's ``augment`` (an instance, its fields as a mapping with
    or without ``_target_``, or None), or None when it changes nothing."""
    if augment is None:
        return None
    if isinstance(augment, Mapping):
        augment = ImageAugment(**{k: v for k, v in augment.items() if k != "_target_"})
    if not isinstance(augment, ImageAugment):
        raise TypeError(f"data.augment must be an ImageAugment or its fields, got {type(augment).__name__}")
    return augment if augment.enabled else None


def augment_enabled(augment: ImageAugment | Mapping | None) -> bool:
    """Whether the data config's ``augment`` changes training items (stage keys leave an all-off one out)."""
    return as_augment(augment) is not None
