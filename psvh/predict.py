"""Reconstruct 3-D objects from your own photos: ``python -m psvh.predict IMAGE... [options]``.

Usage::

    python -m psvh.predict chair.jpg plane.png photos/ [--ckpt CKPT] [--out DIR] [--bbox x0 y0 x1 y1]
                           [--focal F] [--batch-size 16] [--threshold 0.4] [--category NAME] [--device auto]

A folder argument stands for the ``*.png``/``*.jpg``/``*.jpeg`` files in it. ``--ckpt`` defaults to the
newest ``final.ckpt`` under ``$PSVH_OUTPUT_ROOT/stages/finetune-*/`` (``outputs/`` when unset), else the
newest ``refine-*`` one. ``--out`` defaults to ``$PSVH_OUTPUT_ROOT/predictions/<timestamp>``.

Preprocessing (:func:`load_image`)
----------------------------------
Any PIL-readable file (PNG, JPEG, ...); EXIF orientation is applied first, so ``--bbox`` and ``--focal``
refer to the image as a viewer shows it. RGBA / LA / palette-with-transparency images are composited on plain
white, as the training renderings are; grey and 16-bit images become 3 equal channels. The square fed to the
network is the largest centred square (or the ``--bbox`` box, padded with white to a square around its
centre), resized to 128×128 (bicubic, antialiased).

Camera assumption
-----------------
The network was trained on R2N2 renderings: f = 35/32·137 px on the 137² image, centre-cropped to 128², i.e.
``f = 149.84 px`` and principal point ``(64.5, 64.5)`` on the 128² input. **Without ``--focal`` the 128²
square is assumed to have exactly that field of view** (≈ 46° across), whatever the photo's size — the
object should fill the square about as much as a ShapeNet object fills an R2N2 view. With ``--focal F``
(pixels of the ORIGINAL image, principal point at its centre) K follows the crop and the resize
(:func:`psvh.geometry.crop_intrinsics`, :func:`psvh.geometry.resize_intrinsics`). K only enters the hull
(via the predicted pose) and the reported ``t``; the image networks see pixels alone.

Outputs per image ``NAME`` (file stem made path-safe, ``_2``, ``_3`` ... for repeats)
-------------------------------------------------------------------------------------
``NAME.obj``            surface of V⁺ at ``--threshold`` (marching cubes, closed), unit-grid frame
``NAME.binvox``         V⁺ ≥ threshold, header translate −0.5, scale 1 (the unit grid)
``NAME_voxels.npy``     float32 (32, 32, 32) V⁺ probabilities indexed [x, y, z]
``NAME_silhouette.png`` S-Net probability, 8-bit grey 128²
``NAME_pose.json``      Euler angles (deg), 6-D pose, R, t (grid units), K, crop box
``predictions.rrd``     Rerun recording of all images (``rerun predictions.rrd``); skipped, with a warning,
                        where rerun-sdk is not installed (e.g. a GPU node that only has torch)

Frames, voxel axes and the pose convention are those of :mod:`psvh.geometry` (``X = R q + t``).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import re
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageOps

from psvh.data.binvox import write_binvox
from psvh.geometry import crop_intrinsics, intrinsics_matrix, pose_to_rt, r2n2_intrinsics, resize_intrinsics
from psvh.io import atomic_write_bytes, atomic_write_text

INPUT_SIZE = 128
GRID = 32
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
NO_MODEL = ("No trained model yet: run `make run` first to train one (or pass --ckpt PATH to a final.ckpt).")


class ImageError(ValueError):
    """An input that cannot be used; the message names the file."""


# ------------------------------------------------------------------------------------------ preprocessing
def training_intrinsics() -> torch.Tensor:
    """K (3×3) of the 128² network input during training: R2N2 137² camera, centre-cropped by 4 px."""
    return crop_intrinsics(r2n2_intrinsics(137, torch.float64), (137 - 128) // 2, (137 - 128) // 2)


def to_rgb_on_white(image: Image.Image) -> Image.Image:
    """Any PIL mode → RGB; transparency is composited on plain white (alpha 0 → (255, 255, 255))."""
    if image.mode in ("I", "I;16", "I;16B", "I;16L", "F"):  # high-bit-depth grey: scale to 8 bit
        a = np.asarray(image, dtype=np.float64)
        peak = 65535.0 if image.mode.startswith("I;16") or a.max() > 255 else 255.0
        image = Image.fromarray(np.clip(a / peak * 255.0 + 0.5, 0, 255).astype(np.uint8), "L")
    if image.mode == "P" and "transparency" in image.info:
        image = image.convert("RGBA")
    if image.mode in ("RGBA", "LA", "PA", "La", "RGBa"):
        rgba = image.convert("RGBA")
        white = Image.new("RGBA", rgba.size, (255, 255, 255, 255))
        return Image.alpha_composite(white, rgba).convert("RGB")
    return image.convert("RGB")


def square_box(width: int, height: int, bbox: tuple[int, int, int, int] | None) -> tuple[int, int, int]:
    """Top-left ``(x0, y0)`` and side ``s`` of the square crop, in original pixels (may extend outside the
    image only for a ``bbox``, which is padded symmetrically to a square)."""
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
    """A preprocessed input. image: (3, 128, 128) float32 in [0, 1]; K: (3, 3) of that 128² image;
    crop_box: [x0, y0, x1, y1] of the square in original pixels; size: original (W, H)."""

    image: torch.Tensor
    K: torch.Tensor
    crop_box: list[int]
    size: tuple[int, int]
    bbox: list[int] | None = field(default=None)


def load_image(path: str | os.PathLike, bbox: tuple[int, int, int, int] | None = None,
               focal: float | None = None) -> Prepared:
    """Read, composite on white, crop to a square and resize to 128²; K per the module docstring.

    Raises :class:`ImageError` naming ``path`` when the file is missing, not an image or corrupt.
    """
    path = Path(path)
    try:
        with Image.open(path) as raw:
            raw.load()
            image = ImageOps.exif_transpose(raw)
            image = to_rgb_on_white(image)
    except (OSError, ValueError, SyntaxError, Image.DecompressionBombError) as exc:
        reason = "no such file" if isinstance(exc, FileNotFoundError) else f"{type(exc).__name__}: {exc}"
        raise ImageError(f"{path}: cannot read image ({reason})") from exc
    width, height = image.size
    try:
        x0, y0, s = square_box(width, height, bbox)
    except ImageError as exc:
        raise ImageError(f"{path}: {exc}") from None
    if bbox is None:
        square = image.crop((x0, y0, x0 + s, y0 + s))
    else:  # only the box's pixels are kept; the rest of the square is white
        square = Image.new("RGB", (s, s), (255, 255, 255))
        bx0, by0, bx1, by1 = (max(int(bbox[0]), 0), max(int(bbox[1]), 0),
                              min(int(bbox[2]), width), min(int(bbox[3]), height))
        square.paste(image.crop((bx0, by0, bx1, by1)), (bx0 - x0, by0 - y0))
    if s != INPUT_SIZE:
        square = square.resize((INPUT_SIZE, INPUT_SIZE), Image.Resampling.BICUBIC, reducing_gap=None)
    array = np.asarray(square, dtype=np.float32) / 255.0
    if focal is None:
        K = training_intrinsics()
    else:
        K = resize_intrinsics(crop_intrinsics(intrinsics_matrix(float(focal), width, height, dtype=torch.float64),
                                              x0, y0), INPUT_SIZE / s)
    return Prepared(torch.from_numpy(np.ascontiguousarray(array.transpose(2, 0, 1))), K.float(),
                    [x0, y0, x0 + s, y0 + s], (width, height), None if bbox is None else [int(v) for v in bbox])


# ------------------------------------------------------------------------------------------------ outputs
def to_uint8(x: np.ndarray) -> np.ndarray:
    """Values in [0, 1] (clipped) → uint8, rounded (as :func:`psvh.callbacks.rerun_entities.to_uint8`, which
    cannot be imported without rerun-sdk)."""
    return (np.clip(x, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def probabilities_to_mesh(probs: np.ndarray, threshold: float = 0.4):
    """Closed surface of ``probs`` (D, D, D) [x, y, z] at ``threshold`` as a trimesh in the unit-grid frame
    (voxel [i, j, k] centre at ``(i + 0.5)/D − 0.5``), outward normals; ``None`` when nothing reaches it."""
    import trimesh
    from skimage.measure import marching_cubes

    probs = np.asarray(probs, dtype=np.float32)
    if probs.ndim != 3 or len(set(probs.shape)) != 1:
        raise ValueError(f"probs must be (D, D, D), got {probs.shape}")
    if not (probs >= threshold).any():
        return None
    size = probs.shape[0]
    padded = np.pad(probs, 1, constant_values=0.0)  # zeros all round: the surface closes at the boundary
    try:
        verts, faces, _, _ = marching_cubes(padded, level=float(threshold))
    except (ValueError, RuntimeError):  # e.g. every value ≥ threshold equals it exactly: no crossing
        return None
    mesh = trimesh.Trimesh((verts - 1.0 + 0.5) / size - 0.5, faces, process=True)
    if len(mesh.faces) and mesh.volume < 0:
        mesh.invert()
    return mesh


def _png_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(array).save(buffer, format="PNG")
    return buffer.getvalue()


def safe_names(paths: list[Path]) -> list[str]:
    """Output names: file stems with anything but ``[A-Za-z0-9_.-]`` → ``_``, repeats suffixed ``_2``, ``_3``."""
    names: list[str] = []
    seen: set[str] = set()
    for path in paths:
        base = re.sub(r"[^A-Za-z0-9_.\-]", "_", path.stem) or "image"
        name, n = base, 1
        while name.lower() in seen:  # case-insensitive file systems
            n += 1
            name = f"{base}_{n}"
        seen.add(name.lower())
        names.append(name)
    return names


class RrdWriter:
    """Per-image Rerun entities under ``predictions/<name>`` (frames as in :mod:`psvh.callbacks.rerun_logger`):
    ``camera`` (grid ← camera transform + Pinhole) with ``image`` and ``silhouette``, ``voxels`` (V⁺ ≥
    threshold as Points3D), ``mesh`` (Mesh3D). Written to a temp file, renamed on :meth:`close`."""

    def __init__(self, path: Path, threshold: float):
        import rerun as rr  # imported here, not at module level: predict runs without rerun-sdk (no .rrd)

        self.rr, self.path, self.threshold = rr, path, threshold
        self.tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        self.rec = rr.RecordingStream("psvh_predict")
        self.rec.save(self.tmp)

    def log(self, name: str, image: np.ndarray, silhouette: np.ndarray, probs: np.ndarray, mesh,
            K: np.ndarray, R: np.ndarray, t: np.ndarray) -> None:
        from psvh.callbacks.rerun_entities import SILHOUETTE_RGB, camera, grid_frame, silhouette_overlay, voxel_points

        rr, rec, root = self.rr, self.rec, f"predictions/{name}"
        grid_frame(rec, root)
        for part in camera(K, R, t, image.shape[1], image.shape[0]):
            rec.log(f"{root}/camera", part, static=True)
        rec.log(f"{root}/camera/image", rr.Image(to_uint8(image)), static=True)
        overlay = silhouette_overlay(silhouette, SILHOUETTE_RGB["silhouette_pred"])
        rec.log(f"{root}/camera/silhouette", rr.Image(overlay, draw_order=1.0), static=True)
        rec.log(f"{root}/voxels", voxel_points(probs, self.threshold), static=True)
        if mesh is not None:
            rec.log(f"{root}/mesh", rr.Mesh3D(vertex_positions=np.asarray(mesh.vertices, np.float32),
                                              triangle_indices=np.asarray(mesh.faces, np.uint32),
                                              vertex_normals=np.asarray(mesh.vertex_normals, np.float32)),
                    static=True)

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()  # writes the footer
        os.replace(self.tmp, self.path)


def write_outputs(out_dir: Path, name: str, prep: Prepared, probs: np.ndarray, silhouette: np.ndarray,
                  pose: np.ndarray, R: np.ndarray, t: np.ndarray, threshold: float, source: Path):
    """Write the five per-image files; returns the mesh (or None) and the number of occupied voxels."""
    mesh = probabilities_to_mesh(probs, threshold)
    if mesh is None or not len(mesh.faces):
        warnings.warn(f"{source}: no voxel reaches p ≥ {threshold}; {name}.obj is an empty mesh", stacklevel=2)
        atomic_write_text(out_dir / f"{name}.obj", f"# psvh: empty surface, no voxel with p >= {threshold}\n")
        mesh = None
    else:
        atomic_write_text(out_dir / f"{name}.obj", mesh.export(file_type="obj"))
    occupied = probs >= threshold
    write_binvox(out_dir / f"{name}.binvox", occupied, (-0.5, -0.5, -0.5), 1.0)
    buffer = io.BytesIO()
    np.save(buffer, probs.astype(np.float32))
    atomic_write_bytes(out_dir / f"{name}_voxels.npy", buffer.getvalue())
    atomic_write_bytes(out_dir / f"{name}_silhouette.png", _png_bytes(to_uint8(silhouette)))
    info = {"source": str(source), "euler_deg": [float(a) * 360.0 for a in pose[:3]],
            "euler_convention": "R = Rz(θ3)·Rx(θ2)·Ry(θ1), camera x right, y down, z forward (psvh.geometry)",
            "pose": [float(x) for x in pose], "R": R.tolist(), "t": t.tolist(), "K": prep.K.tolist(),
            "crop_box": prep.crop_box, "bbox": prep.bbox, "image_size": list(prep.size),
            "threshold": threshold, "occupied_voxels": int(occupied.sum()),
            "faces": 0 if mesh is None else int(len(mesh.faces))}
    atomic_write_text(out_dir / f"{name}_pose.json", json.dumps(info, indent=2, ensure_ascii=False))
    return mesh, int(occupied.sum())


# ------------------------------------------------------------------------------------------------ driver
def predict_images(paths: list[str | os.PathLike], model, out_dir: str | os.PathLike, *,
                   hull: str = "predicted", refine: bool = True,
                   bbox: tuple[int, int, int, int] | None = None, focal: float | None = None,
                   batch_size: int = 16, threshold: float = 0.4, category: int | None = None,
                   device: str | torch.device = "cpu", progress: bool | None = None) -> dict:
    """Reconstruct every image in ``paths`` with ``model`` (a :class:`psvh.model.PSVHModel`; ``hull``:
    ``predicted`` or ``none``, as the model was trained; ``refine``: V⁺, else V) into ``out_dir``. Returns ``{"written": {name: {"source", "faces", "voxels"}}, "failed": {path: reason},
    "rrd": path, or None without rerun-sdk}``; an unreadable image is reported in ``failed`` and the others
    are still done."""
    if batch_size < 1:
        raise ValueError(f"batch_size must be ≥ 1, got {batch_size}")
    paths = [Path(p) for p in paths]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if hull not in ("predicted", "none"):
        raise ValueError(f"hull={hull!r}: photos have no GT silhouette or pose; use 'predicted' (or 'none' for an "
                         "R-Net that reads V only)")
    model = model.to(device).eval()
    names = safe_names(paths)
    result: dict = {"written": {}, "failed": {}, "rrd": str(out_dir / "predictions.rrd")}
    try:
        rrd = RrdWriter(out_dir / "predictions.rrd", threshold)
    except ModuleNotFoundError as exc:  # a GPU node with torch alone: the reconstructions still get written
        if (exc.name or "").split(".")[0] != "rerun":
            raise
        warnings.warn("rerun-sdk is not installed: no predictions.rrd (pip install rerun-sdk for it)", stacklevel=2)
        rrd, result["rrd"] = None, None
    from tqdm import tqdm

    bar = tqdm(total=len(paths), unit="image", desc="psvh predict", file=sys.stderr,
               disable=(len(paths) <= batch_size) if progress is None else not progress)
    try:
        for start in range(0, len(paths), batch_size):
            chunk = []
            for path, name in zip(paths[start:start + batch_size], names[start:start + batch_size]):
                try:
                    chunk.append((path, name, load_image(path, bbox, focal)))
                except ImageError as exc:
                    result["failed"][str(path)] = str(exc)
                    print(f"error: {exc}", file=sys.stderr)
                    bar.update(1)
            if not chunk:
                continue
            batch = {"image": torch.stack([c[2].image for c in chunk]).to(device),
                     "K": torch.stack([c[2].K for c in chunk]).to(device)}
            if category is not None:
                batch["category"] = torch.full((len(chunk),), int(category), dtype=torch.long, device=device)
            with torch.inference_mode():
                out = model(batch["image"], batch["K"], batch.get("category"), hull=hull, refine=refine)
                logits = out.get("refined_logits", out["coarse_logits"])
                probs = torch.sigmoid(logits.float())[:, 0].cpu().numpy()
                sil = torch.sigmoid(out["silhouette_logits"].float())[:, 0].cpu().numpy()
                pose = out["pose"].float()
                R, t = pose_to_rt(pose, batch["K"].float())
                pose, R, t = pose.cpu().numpy(), R.cpu().numpy(), t.cpu().numpy()
            for n, (path, name, prep) in enumerate(chunk):
                mesh, voxels = write_outputs(out_dir, name, prep, probs[n], sil[n], pose[n], R[n], t[n],
                                             threshold, path)
                if rrd is not None:
                    rrd.log(name, prep.image.permute(1, 2, 0).numpy(), sil[n], probs[n], mesh, prep.K.numpy(),
                            R[n], t[n])
                result["written"][name] = {"source": str(path), "faces": 0 if mesh is None else len(mesh.faces),
                                           "voxels": voxels}
                bar.update(1)
    finally:
        bar.close()
        if rrd is not None:
            rrd.close()
    return result


def output_root() -> Path:
    return Path(os.environ.get("PSVH_OUTPUT_ROOT") or "outputs")


def default_checkpoint(root: Path | None = None) -> Path | None:
    """Newest ``final.ckpt`` of a finetune stage under ``root/stages`` (the full model's, as ``make run``
    trains it, before any ablation's), else of a refine stage, else None."""
    stages = (root or output_root()) / "stages"

    def is_full(ckpt: Path) -> bool:  # the stage folder's config.yaml names its ablation
        try:
            return "\n  name: full\n" in (ckpt.parent / "config.yaml").read_text()
        except OSError:
            return False

    for stage in ("finetune", "refine"):
        found = [p for p in stages.glob(f"{stage}-*/final.ckpt") if p.is_file()]
        if found:
            full = [p for p in found if is_full(p)]
            return max(full or found, key=lambda p: p.stat().st_mtime)
    return None


def expand_inputs(items: list[str]) -> list[Path]:
    """Files as given; a folder → its PNG/JPEG files, sorted."""
    paths: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            paths += sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES and q.is_file())
        else:
            paths.append(p)
    return paths


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m psvh.predict", description=__doc__.split("\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("images", nargs="+", metavar="IMAGE", help="PNG/JPEG files, or folders of them")
    parser.add_argument("--ckpt", type=Path, help="checkpoint (default: newest finetune, else refine, final.ckpt)")
    parser.add_argument("--out", type=Path, help="output folder (default: outputs/predictions/<timestamp>)")
    parser.add_argument("--bbox", type=int, nargs=4, metavar=("X0", "Y0", "X1", "Y1"),
                        help="object box in original pixels (x1, y1 exclusive), applied to every image")
    parser.add_argument("--focal", type=float, metavar="F",
                        help="focal length in pixels of the ORIGINAL image (default: training field of view)")
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--threshold", type=float, default=0.4, help="occupancy threshold for obj/binvox")
    parser.add_argument("--category", help="category name or index (models with per-category pose heads)")
    parser.add_argument("--device", default="auto", help="cpu, cuda, ... (default: cuda when available)")
    return parser


def _resolve_category(model, categories: list[str], value: str | None) -> int | None:
    heads = int(getattr(model.pnet, "num_categories", 1))
    if value is None:
        if heads > 1:
            raise SystemExit(f"this model has {heads} per-category pose heads: pass --category, one of "
                             f"{categories}")
        return None
    if value.isdigit() and int(value) < heads:
        return int(value)
    if value in categories and categories.index(value) < heads:
        return categories.index(value)
    raise SystemExit(f"--category {value}: expected an index < {heads} or one of {categories[:heads]}")


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.batch_size < 1 or not 0.0 < args.threshold < 1.0 or (args.focal is not None and args.focal <= 0):
        print("error: need --batch-size ≥ 1, 0 < --threshold < 1 and --focal > 0", file=sys.stderr)
        return 2
    ckpt = args.ckpt or default_checkpoint()
    if ckpt is None:
        print(NO_MODEL, file=sys.stderr)
        return 2
    if not Path(ckpt).is_file():
        print(f"error: --ckpt {ckpt} does not exist; give the path of a final.ckpt", file=sys.stderr)
        return 2
    from psvh.model import CheckpointError, load_model

    try:
        model, cfg, stage = load_model(ckpt)
    except CheckpointError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    hull = cfg.ablation.test_hull
    if hull == "gt":  # photos have no GT silhouette or pose: S-Net's and P-Net's hull, as in finetune
        print(f"note: {ckpt} was tested with the GT hull (ablation={cfg.ablation.name}); photos have no GT, so its "
              "hull comes from S-Net and P-Net", file=sys.stderr)
        hull = "predicted"
    categories = list(cfg.data.categories)
    try:
        category = _resolve_category(model, categories, args.category)
    except SystemExit as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    device = ("cuda" if torch.cuda.is_available() else "cpu") if args.device == "auto" else args.device
    if torch.device(device).type == "cuda" and not torch.cuda.is_available():
        print(f"error: --device {device} but this torch ({torch.__version__}) sees no CUDA device; use --device cpu",
              file=sys.stderr)
        return 2
    out_dir = args.out or output_root() / "predictions" / time.strftime("%Y-%m-%d_%H-%M-%S")
    paths = expand_inputs(args.images)
    if not paths:
        print("error: no PNG/JPEG files in the given folders", file=sys.stderr)
        return 1
    print(f"model: {ckpt}")
    started = time.perf_counter()
    result = predict_images(paths, model, out_dir, hull=hull, refine=stage != "coarse", bbox=args.bbox, focal=args.focal,
                            batch_size=args.batch_size, threshold=args.threshold, category=category, device=device)
    for name, info in result["written"].items():
        print(f"  {name}: {info['faces']} faces, {info['voxels']} voxels ≥ {args.threshold}  ({info['source']})")
    print(f"wrote {len(result['written'])} of {len(paths)} reconstructions to {out_dir} in "
          f"{time.perf_counter() - started:.1f} s (per image: .obj .binvox _voxels.npy _silhouette.png "
          f"_pose.json; all: {'predictions.rrd' if result['rrd'] else 'no .rrd, rerun-sdk absent'})")
    if result["failed"]:
        print(f"{len(result['failed'])} failed: " + ", ".join(result["failed"]), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
