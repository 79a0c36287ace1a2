"""Training-time crop jitter: the 128² window moved and zoomed on a rendering, and the pose that goes with it.

Why: ``python -m psvh.predict`` crops a photo around the object box it finds, and a found box is a few pixels
and a few per cent of scale off R2N2's framing; nets trained only on R2N2's exact framing read a shifted
picture as a shifted shape (README: Predict). Jittering the window in training teaches them otherwise.

Conventions (pixels as in :mod:`psvh.geometry`): the rendering is ``full``² (137 for R2N2); the un-jittered
window is its centred ``size``² crop at offset ``o = (full - size) // 2`` with principal point ``c`` (the crop
of the rendering's centre, ``full/2 - o``: 64.5 for 137 → 128). A jitter ``(dx, dy, zoom)`` moves the window by
``(dx, dy)`` pixels of the rendering and magnifies it by ``zoom`` about its principal point: output pixel centre
``u'`` shows rendering point ``u = (u' - c) / zoom + c + o + dx`` (rows alike). Outside the rendering is
transparent (R2N2 renderings are objects on alpha 0). The intrinsics stay those of the un-jittered crop; the
pose moves instead (:func:`jitter_pose`), to first order exactly as the picture does.
"""

from __future__ import annotations

import math

import numpy as np
import torch


def draw_jitter(rng: np.random.Generator, shift: int, scale: float) -> tuple[int, int, float]:
    """``(dx, dy, zoom)``: integer shifts uniform in ``[-shift, shift]`` (drawn only when ``shift > 0``), then a
    zoom log-uniform in ``[1/(1+scale), 1+scale]`` (drawn only when ``scale > 0``; else 1)."""
    dx = dy = 0
    if shift:
        dx, dy = (int(x) for x in rng.integers(-shift, shift + 1, size=2))
    zoom = 1.0
    if scale > 0:
        zoom = math.exp(rng.uniform(-math.log1p(scale), math.log1p(scale)))
    return dx, dy, zoom


def window_fits(full: int, size: int, dx: int, dy: int, zoom: float) -> bool:
    """Whether the jitter is a plain slice of the rendering (no zoom, window inside it)."""
    offset = (full - size) // 2
    inside = all(0 <= offset + d and offset + d + size <= full for d in (dx, dy))
    return zoom == 1.0 and inside


def jitter_window(rgba: np.ndarray, size: int, dx: int, dy: int, zoom: float) -> tuple[np.ndarray, np.ndarray]:
    """The jittered ``size``² window of one rendering (module docstring).

    rgba: uint8 (full, full, 4). Returns straight (not premultiplied) RGB float32 (size, size, 3) in [0, 1] and
    alpha float32 (size, size, 1) in [0, 1]: RGB and alpha are resampled bilinearly as premultiplied colour (so
    no dark fringe of the transparent pixels' colour), transparent outside the rendering. A jitter that is a
    plain slice (:func:`window_fits`) returns exactly the slice's values.
    """
    full = rgba.shape[0]
    offset = (full - size) // 2
    if window_fits(full, size, dx, dy, zoom):
        window = rgba[offset + dy:offset + dy + size, offset + dx:offset + dx + size]
        return window[..., :3].astype(np.float32) / 255.0, window[..., 3:4].astype(np.float32) / 255.0
    c = full / 2.0 - offset  # the crop's principal point
    out = np.arange(size, dtype=np.float64) + 0.5
    i0, i1, w0, w1 = _bilinear_taps((out - c) / zoom + c + offset + dy, full)  # rendering rows per output row
    j0, j1, v0, v1 = _bilinear_taps((out - c) / zoom + c + offset + dx, full)  # and columns per output column
    # planar float32, columns first: every pass gathers whole contiguous rows (numpy is slow on (..., 3) axes)
    planes = rgba.transpose(2, 1, 0).astype(np.float32)  # (4, W, H); a copy, so read-only caches are fine
    planes *= np.float32(1 / 255)
    planes[:3] *= planes[3]  # premultiplied
    planes = planes[:, j0] * v0[None, :, None] + planes[:, j1] * v1[None, :, None]  # (4, size, H)
    planes = np.ascontiguousarray(planes.transpose(0, 2, 1))                         # (4, H, size)
    planes = planes[:, i0] * w0[None, :, None] + planes[:, i1] * w1[None, :, None]  # (4, size, size)
    alpha = np.clip(planes[3], 0.0, 1.0)
    rgb = np.divide(planes[:3], alpha, out=np.zeros_like(planes[:3]), where=alpha > 0)
    np.clip(rgb, 0.0, 1.0, out=rgb)
    return rgb.transpose(1, 2, 0), alpha[..., None]


def _bilinear_taps(coords: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Bilinear taps of continuous pixel coordinates ``coords`` (pixel i spans [i, i+1]) along an axis of
    ``n`` pixels: the two indices and their weights, a weight 0 where a tap falls outside (transparent)."""
    x = coords - 0.5
    i0 = np.floor(x).astype(np.int64)
    w1 = (x - i0).astype(np.float32)
    w0 = 1.0 - w1
    w0[(i0 < 0) | (i0 >= n)] = 0.0
    w1[(i0 + 1 < 0) | (i0 + 1 >= n)] = 0.0
    return np.clip(i0, 0, n - 1), np.clip(i0 + 1, 0, n - 1), w0, w1


def jitter_pose(pose: torch.Tensor, dx: float, dy: float, zoom: float) -> torch.Tensor:
    """The pose (``[θ1, θ2, θ3, t_u, t_v, t_Z]``, :mod:`psvh.geometry`) of the jittered window: the window
    moved right by ``dx`` puts the object ``dx`` further left, the zoom scales offsets from the principal point
    by ``zoom`` and brings the object ``zoom`` times closer (``t_Z / zoom``; exact for the grid centre, first
    order for the rest of the object, whose depth extent is small against its distance). Angles unchanged."""
    pose = pose.clone()
    pose[3] = (pose[3] - dx) * zoom
    pose[4] = (pose[4] - dy) * zoom
    pose[5] = pose[5] / zoom
    return pose
