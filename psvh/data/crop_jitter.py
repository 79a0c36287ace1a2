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
import torch.nn.functional as F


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
    out = torch.arange(size, dtype=torch.float64) + 0.5
    u = (out - c) / zoom + c + offset + dx  # rendering pixel coordinates sampled by output columns
    v = (out - c) / zoom + c + offset + dy
    grid = torch.stack(torch.meshgrid(2 * v / full - 1, 2 * u / full - 1, indexing="ij")[::-1], dim=-1)
    image = torch.from_numpy(rgba.astype(np.float32)).permute(2, 0, 1) / 255.0  # a copy: caches are read-only
    image = torch.cat([image[:3] * image[3:], image[3:]])[None]  # premultiplied
    sampled = F.grid_sample(image, grid[None].to(torch.float32), mode="bilinear", padding_mode="zeros",
                            align_corners=False)[0]
    alpha = sampled[3:].clamp(0.0, 1.0)
    rgb = torch.where(alpha > 0, sampled[:3] / alpha.clamp_min(1e-6), 0.0).clamp(0.0, 1.0)
    return rgb.permute(1, 2, 0).numpy(), alpha.permute(1, 2, 0).numpy()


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
