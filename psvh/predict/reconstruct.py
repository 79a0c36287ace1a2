"""The reconstruction loop: images in batches through :class:`psvh.model.PSVHModel` into writers.

:func:`crop_photos` chooses each image's square (``--bbox``, alpha, S-Net's window search or the centre: the
rules in :mod:`psvh.predict.autocrop` and :mod:`psvh.predict.window_search`); :func:`predict_step` is one batch
(the model's forward under ``torch.inference_mode``, results moved to the CPU); :func:`predict_images` loads,
batches, reports each unreadable image and hands every :class:`~psvh.predict.prediction.Prediction` to each
writer (:mod:`psvh.predict.writers`).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import re
import sys
from collections.abc import Sequence
from contextlib import ExitStack
from pathlib import Path

import numpy as np
import torch

from psvh.geometry import pose_to_rt
from psvh.predict import autocrop, window_search
from psvh.predict.images import INPUT_SIZE, MATTE_FADE, ImageError, Photo, Prepared, prepare, read_photo
from psvh.predict.prediction import Prediction
from psvh.predict.writers import RerunWriter, Writer, default_writers

log = logging.getLogger(__name__)

PHOTO_HULLS = ("predicted", "none")
CROPS = ("alpha", "auto", "centre")  # default "alpha": see crop_photos
SEARCH_BATCH = 128  # windows per S-Net call in the window search


def safe_names(paths: Sequence[Path]) -> list[str]:
    """Output names: file stems with anything but ``[A-Za-z0-9_.-]`` → ``_``, repeats suffixed ``_2``, ``_3``
    (compared case-insensitively, for case-insensitive file systems)."""
    names: list[str] = []
    seen: set[str] = set()
    for path in paths:
        base = re.sub(r"[^A-Za-z0-9_.\-]", "_", path.stem) or "image"
        name, n = base, 1
        while name.lower() in seen:
            n += 1
            name = f"{base}_{n}"
        seen.add(name.lower())
        names.append(name)
    return names


def snet_silhouettes(model, images: torch.Tensor, device: str | torch.device = "cpu") -> np.ndarray:
    """S-Net alone on ``images`` (B, 3, 128, 128) in [0, 1] → (B, 128, 128) float32 silhouette probabilities."""
    with torch.inference_mode():
        logits = model.snet(images.to(device))
        return torch.sigmoid(logits.float())[:, 0].cpu().numpy()


def search_photo(model, photo: Photo, device: str | torch.device = "cpu") -> window_search.Found:
    """The object box of ``photo`` by S-Net's window search (:func:`psvh.predict.window_search.search_object_box`):
    its windows cut from the photo (:func:`~psvh.predict.window_search.window_images`), S-Net on them in
    batches of :data:`SEARCH_BATCH`."""
    def silhouettes_of(windows: np.ndarray) -> np.ndarray:
        return np.concatenate([snet_silhouettes(model, window_search.window_images(
            photo.rgb, windows[start:start + SEARCH_BATCH], INPUT_SIZE), device)
            for start in range(0, len(windows), SEARCH_BATCH)])

    return window_search.search_object_box(*photo.size, silhouettes_of)


def crop_photos(model, photos: Sequence[Photo], *, bbox: tuple[int, int, int, int] | None = None,
                focal: float | None = None, crop: str = "alpha", device: str | torch.device = "cpu",
                locator: torch.nn.Module | None = None,
                centre_offset: tuple[float, float] = autocrop.R2N2_CENTRE_OFFSET,
                grabcut: bool = True, matte: float = MATTE_FADE) -> list[Prepared | ImageError]:
    """Each photo's network input, with its square chosen by ``bbox`` (for every photo) if given, else by
    ``crop``: ``centre`` the largest centred square; ``alpha`` (the default) the square around the object's
    alpha box (:mod:`psvh.predict.autocrop`, R2N2's margin) where the alpha is meaningful, else the centred
    square; ``auto`` as ``alpha``, but without alpha the box that S-Net's window search finds
    (:func:`search_photo`), with R2N2's margin, and the centred square, with a logged warning, where no
    window's silhouette has an object; with a ``locator`` (:mod:`psvh.predict.locator`), the box it finds
    instead (``crop_method`` ``locator``; sharpened by GrabCut with ``grabcut``,
    :func:`psvh.predict.locator.locate_photo`), and the photo's background outside GrabCut's cut is first faded
    to white by ``matte`` (:func:`psvh.predict.images.matte_on_white`'s ``fade``: 1 plain white, as an image with
    alpha is composited; 0 kept; the default :data:`~psvh.predict.images.MATTE_FADE` half of the way, which keeps
    what the cut missed of the object in sight): the nets were trained on views on white and on photos, and
    segment and reconstruct better on white (README: the matte). Each
    square around a found box is framed as training frames its
    views (:func:`psvh.predict.autocrop.margin_squares`, its centre ``centre_offset`` of the box's longer side
    from the box's: R2N2's views are centred a little above their object). The S-Net search is opt-in: the cpu
    preset's S-Net does not segment on backgrounds unlike training's, and the search then picks wrong windows
    (on the authors' 8 demo inputs, which are already framed, it chose a part of the image for most of them). K
    follows the square as for ``bbox`` (:func:`psvh.predict.images.prepare`). Returns one :class:`Prepared` per
    photo, or the :class:`ImageError` that photo raised (a ``bbox`` outside it)."""
    if crop not in CROPS:
        raise ValueError(f"crop={crop!r}: expected one of {CROPS}")
    if not 0.0 <= float(matte) <= 1.0:
        raise ValueError(f"matte={matte!r}: expected a fade in [0, 1] (0: no matte, 1: plain white)")
    from psvh.predict.locator import locate_photo  # here: python -m psvh.predict.locator imports this package

    out: list[Prepared | ImageError | None] = [None] * len(photos)
    boxes: dict[int, tuple[list[int], str]] = {}  # photo index → (object box, method)
    mattes: dict[int, np.ndarray] = {}            # photo index → the object's alpha matte (original pixels)
    for n, photo in enumerate(photos):
        try:
            if bbox is not None or crop == "centre":
                out[n] = prepare(photo, bbox, focal)
            elif (box := autocrop.alpha_box(photo.alpha)) is not None:
                boxes[n] = (box, "alpha")
            elif crop == "alpha":
                out[n] = prepare(photo, None, focal)
            elif (found := (search_photo(model, photo, device) if locator is None
                            else locate_photo(locator, photo.rgb, device, grabcut=grabcut))).box is not None:
                boxes[n] = (found.box, "silhouette" if locator is None else "locator")
                if matte > 0 and found.alpha is not None:
                    mattes[n] = found.alpha
            else:
                log.warning("%s: %s found no object (no pixel with p > %s); using the largest centred square "
                            "(pass --bbox to choose the box)", photo.path,
                            "S-Net's window search" if locator is None else "the object locator",
                            autocrop.SILHOUETTE_THRESHOLD)
                out[n] = prepare(photo, None, focal)
        except ImageError as exc:
            out[n] = exc
    if boxes:
        order = sorted(boxes)
        squares = autocrop.margin_squares(np.array([boxes[n][0] for n in order]), offset=centre_offset)
        for n, square in zip(order, squares):
            photo = photos[n].matted(mattes[n], float(matte)) if n in mattes else photos[n]
            prep = prepare(photo, tuple(int(v) for v in square), focal)
            out[n] = dataclasses.replace(prep, bbox=None, crop_method=boxes[n][1], object_box=boxes[n][0],
                                         matte=float(matte) if n in mattes else 0.0)
    return out


def predict_step(model, preps: Sequence[Prepared], sources: Sequence[Path], *, hull: str = "predicted",
                 refine: bool = True, category: int | None = None,
                 device: str | torch.device = "cpu") -> list[Prediction]:
    """One batch of B prepared images through ``model`` (in eval mode, on ``device``): image (B, 3, 128, 128)
    and K (B, 3, 3) stacked from ``preps``; ``category`` picks P-Net's head for all of them. ``probs`` are
    sigmoid(V⁺) with ``refine``, else sigmoid(V); R, t from the pose and K (:func:`psvh.geometry.pose_to_rt`)."""
    image = torch.stack([p.image for p in preps]).to(device)
    K = torch.stack([p.K for p in preps]).to(device)
    cat = None if category is None else torch.full((len(preps),), int(category), dtype=torch.long, device=device)
    with torch.inference_mode():
        out = model(image, K, cat, hull=hull, refine=refine)
        logits = out.get("refined_logits", out["coarse_logits"])
        probs = torch.sigmoid(logits.float())[:, 0].cpu().numpy()          # (B, D, D, D)
        sil = torch.sigmoid(out["silhouette_logits"].float())[:, 0].cpu().numpy()  # (B, 128, 128)
        pose = out["pose"].float()                                          # (B, 6)
        R, t = pose_to_rt(pose, K.float())                                  # (B, 3, 3), (B, 3)
        pose, R, t = pose.cpu().numpy(), R.cpu().numpy(), t.cpu().numpy()
    return [Prediction(Path(src), prep, probs[n], sil[n], pose[n], R[n], t[n])
            for n, (src, prep) in enumerate(zip(sources, preps))]


def predict_images(paths: Sequence[str | os.PathLike], model, out_dir: str | os.PathLike, *,
                   hull: str = "predicted", refine: bool = True,
                   bbox: tuple[int, int, int, int] | None = None, focal: float | None = None,
                   crop: str = "alpha", batch_size: int = 16, threshold: float = 0.4, category: int | None = None,
                   device: str | torch.device = "cpu", progress: bool | None = None,
                   writers: list[Writer] | None = None, mesh_formats: Sequence[str] = ("obj",),
                   vertex_colors: bool = False, locator: torch.nn.Module | None = None,
                   centre_offset: tuple[float, float] = autocrop.R2N2_CENTRE_OFFSET, grabcut: bool = True,
                   matte: float = MATTE_FADE) -> dict:
    """Reconstruct every image in ``paths`` with ``model`` (a :class:`psvh.model.PSVHModel`; ``hull``:
    ``predicted`` or ``none``, as the model was trained; ``refine``: V⁺, else V) into ``out_dir``; each square
    chosen by ``bbox``, else ``crop`` (``alpha``, ``auto`` or ``centre``: :func:`crop_photos`; ``locator``: the
    object locator ``auto`` uses, None for S-Net's window search; ``centre_offset``: where a found box's square
    is centred; ``grabcut``: the locator's box sharpened by GrabCut; ``matte``: how far the photo's background
    outside GrabCut's cut is faded to white, :func:`crop_photos`).

    ``writers`` default to :func:`psvh.predict.writers.default_writers` at ``threshold`` (meshes in
    ``mesh_formats``, GLB/PLY coloured from the input view with ``vertex_colors``); each is closed at the
    end, also on error. Returns ``{"written": {name: {"source", "faces", "voxels", "crop" (method), "crop_box"}},
    "failed": {path: reason},
    "rrd": path, or None without a Rerun writer}``; an unreadable image is reported in ``failed`` (and on
    stderr) and the others are still done.
    """
    if batch_size < 1:
        raise ValueError(f"batch_size must be ≥ 1, got {batch_size}")
    if crop not in CROPS:
        raise ValueError(f"crop={crop!r}: expected one of {CROPS}")
    if hull not in PHOTO_HULLS:
        raise ValueError(f"hull={hull!r}: photos have no GT silhouette or pose; use 'predicted' (or 'none' for an "
                         "R-Net that reads V only)")
    paths = [Path(p) for p in paths]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    model = model.to(device).eval()
    names = safe_names(paths)
    writers = default_writers(out_dir, threshold, mesh_formats, vertex_colors) if writers is None else writers
    rrd = next((str(w.path) for w in writers if isinstance(w, RerunWriter)), None)
    result: dict = {"written": {}, "failed": {}, "rrd": rrd}
    from tqdm import tqdm

    with ExitStack() as closing:  # every writer is closed, also on error (the .rrd gets its footer)
        for writer in writers:
            closing.callback(writer.close)
        bar = closing.enter_context(tqdm(total=len(paths), unit="image", desc="psvh predict", file=sys.stderr,
                                         disable=(len(paths) <= batch_size) if progress is None else not progress))
        for start in range(0, len(paths), batch_size):
            read: list[tuple[Path, str, Photo]] = []
            for path, name in zip(paths[start:start + batch_size], names[start:start + batch_size]):
                try:
                    read.append((path, name, read_photo(path)))
                except ImageError as exc:
                    result["failed"][str(path)] = str(exc)
                    print(f"error: {exc}", file=sys.stderr)
                    bar.update(1)
            chunk: list[tuple[Path, str, Prepared]] = []
            preps = crop_photos(model, [r[2] for r in read], bbox=bbox, focal=focal, crop=crop, device=device,
                                locator=locator, centre_offset=centre_offset, grabcut=grabcut, matte=matte)
            for (path, name, _), prep in zip(read, preps):
                if isinstance(prep, ImageError):
                    result["failed"][str(path)] = str(prep)
                    print(f"error: {prep}", file=sys.stderr)
                    bar.update(1)
                else:
                    chunk.append((path, name, prep))
            if not chunk:
                continue
            predictions = predict_step(model, [c[2] for c in chunk], [c[0] for c in chunk], hull=hull,
                                       refine=refine, category=category, device=device)
            for (path, name, _), prediction in zip(chunk, predictions):
                for writer in writers:
                    writer.write(name, prediction)
                mesh = prediction.mesh(threshold)
                result["written"][name] = {"source": str(path), "faces": 0 if mesh is None else len(mesh.faces),
                                           "voxels": int(prediction.occupied(threshold).sum()),
                                           "crop": prediction.prep.crop_method, "crop_box": prediction.prep.crop_box}
                bar.update(1)
    return result
