"""The reconstruction loop: images in batches through :class:`psvh.model.PSVHModel` into writers.

:func:`predict_step` is one batch (the model's forward under ``torch.inference_mode``, results moved to the
CPU); :func:`predict_images` loads, batches, reports each unreadable image and hands every
:class:`~psvh.predict.prediction.Prediction` to each writer (:mod:`psvh.predict.writers`).
"""

from __future__ import annotations

import os
import re
import sys
from collections.abc import Sequence
from contextlib import ExitStack
from pathlib import Path

import torch

from psvh.geometry import pose_to_rt
from psvh.predict.images import ImageError, Prepared, load_image
from psvh.predict.prediction import Prediction
from psvh.predict.writers import RerunWriter, Writer, default_writers

PHOTO_HULLS = ("predicted", "none")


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
                   batch_size: int = 16, threshold: float = 0.4, category: int | None = None,
                   device: str | torch.device = "cpu", progress: bool | None = None,
                   writers: list[Writer] | None = None) -> dict:
    """Reconstruct every image in ``paths`` with ``model`` (a :class:`psvh.model.PSVHModel`; ``hull``:
    ``predicted`` or ``none``, as the model was trained; ``refine``: V⁺, else V) into ``out_dir``.

    ``writers`` default to :func:`psvh.predict.writers.default_writers` at ``threshold``; each is closed at the
    end, also on error. Returns ``{"written": {name: {"source", "faces", "voxels"}}, "failed": {path: reason},
    "rrd": path, or None without a Rerun writer}``; an unreadable image is reported in ``failed`` (and on
    stderr) and the others are still done.
    """
    if batch_size < 1:
        raise ValueError(f"batch_size must be ≥ 1, got {batch_size}")
    if hull not in PHOTO_HULLS:
        raise ValueError(f"hull={hull!r}: photos have no GT silhouette or pose; use 'predicted' (or 'none' for an "
                         "R-Net that reads V only)")
    paths = [Path(p) for p in paths]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    model = model.to(device).eval()
    names = safe_names(paths)
    writers = default_writers(out_dir, threshold) if writers is None else writers
    rrd = next((str(w.path) for w in writers if isinstance(w, RerunWriter)), None)
    result: dict = {"written": {}, "failed": {}, "rrd": rrd}
    from tqdm import tqdm

    with ExitStack() as closing:  # every writer is closed, also on error (the .rrd gets its footer)
        for writer in writers:
            closing.callback(writer.close)
        bar = closing.enter_context(tqdm(total=len(paths), unit="image", desc="psvh predict", file=sys.stderr,
                                         disable=(len(paths) <= batch_size) if progress is None else not progress))
        for start in range(0, len(paths), batch_size):
            chunk: list[tuple[Path, str, Prepared]] = []
            for path, name in zip(paths[start:start + batch_size], names[start:start + batch_size]):
                try:
                    chunk.append((path, name, load_image(path, bbox, focal)))
                except ImageError as exc:
                    result["failed"][str(path)] = str(exc)
                    print(f"error: {exc}", file=sys.stderr)
                    bar.update(1)
            if not chunk:
                continue
            predictions = predict_step(model, [c[2] for c in chunk], [c[0] for c in chunk], hull=hull,
                                       refine=refine, category=category, device=device)
            for (path, name, _), prediction in zip(chunk, predictions):
                for writer in writers:
                    writer.write(name, prediction)
                mesh = prediction.mesh(threshold)
                result["written"][name] = {"source": str(path), "faces": 0 if mesh is None else len(mesh.faces),
                                           "voxels": int(prediction.occupied(threshold).sum())}
                bar.update(1)
    return result
