"""The command line of :mod:`psvh.predict`: arguments, the checkpoint and its config, exit codes.

Exit codes: 0 every image reconstructed; 1 some image failed (the others are written) or no image found;
2 bad arguments (an unknown ``--mesh-format`` too), no or unreadable checkpoint, a missing ``--category``, or
CUDA asked for and absent.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

from psvh.compose import output_root
from psvh.predict.checkpoint import NO_MODEL, default_checkpoint
from psvh.predict.images import MATTE_FADE, expand_inputs
from psvh.predict.reconstruct import CROPS, predict_images
from psvh.predict.writers import MESH_FORMATS


def _fade(text: str) -> float:
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"{text}: a fade in [0, 1] (0: no matte, 1: plain white)")
    return value


def add_matte_options(parser: argparse.ArgumentParser) -> None:
    """``--matte FADE`` and ``--no-matte`` (FADE 0) into ``parser``'s ``matte``: how far the automatic crop fades
    the photo's background to white outside GrabCut's cut (:func:`psvh.predict.images.matte_on_white`)."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--matte", type=_fade, default=MATTE_FADE, metavar="FADE",
                       help="--crop auto: how far the photo's background outside GrabCut's cut of the object the "
                            f"locator found is faded to white, 0 to 1 (default {MATTE_FADE}: half of the way, so "
                            "what the cut missed is still seen; 1: plain white)")
    group.add_argument("--no-matte", dest="matte", action="store_const", const=0.0,
                       help="--crop auto: keep the photo's background (--matte 0)")


def _parser() -> argparse.ArgumentParser:
    import psvh.predict

    parser = argparse.ArgumentParser(prog="python -m psvh.predict", description=psvh.predict.__doc__.split("\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("images", nargs="+", metavar="IMAGE", help="PNG/JPEG files, or folders of them")
    parser.add_argument("--ckpt", type=Path, help="checkpoint (default: newest finetune, else refine, final.ckpt)")
    parser.add_argument("--out", type=Path, help="output folder (default: outputs/predictions/<timestamp>)")
    parser.add_argument("--bbox", type=int, nargs=4, metavar=("X0", "Y0", "X1", "Y1"),
                        help="object box in original pixels (x1, y1 exclusive), applied to every image; "
                             "overrides --crop")
    parser.add_argument("--crop", choices=CROPS, default="auto",
                        help="auto (default): a square with R2N2's margin around the object's alpha box, or, for "
                             "an image without alpha, around the box the object locator finds (the one trained "
                             "beside the checkpoint: python -m psvh.predict.locator), else the largest centred "
                             "square; alpha: the alpha box, else the largest centred square; centre: the largest "
                             "centred square")
    parser.add_argument("--locator", metavar="PATH",
                        help="object locator for --crop auto (default: the one trained beside the checkpoint); "
                             "none: S-Net's search over windows of several sizes instead (unreliable on "
                             "cluttered backgrounds)")
    parser.add_argument("--no-grabcut", dest="grabcut", action="store_false",
                        help="--crop auto: the locator's box as its silhouette gives it, without GrabCut's sharpening")
    add_matte_options(parser)
    parser.add_argument("--mesh-format", default="obj", metavar="FMT[,FMT]",
                        help=f"surface file formats, comma-separated from {','.join(MESH_FORMATS)} (default: obj)")
    parser.add_argument("--vertex-colors", action="store_true",
                        help="colour GLB/PLY vertices from the input view (projected with the predicted pose)")
    parser.add_argument("--focal", type=float, metavar="F",
                        help="focal length in pixels of the ORIGINAL image (default: training field of view)")
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--threshold", type=float, default=0.4, help="occupancy threshold for obj/binvox")
    parser.add_argument("--category", help="category name or index (models with per-category pose heads)")
    parser.add_argument("--device", default="auto", help="cpu, cuda, ... (default: cuda when available)")
    return parser


def resolve_category(model, categories: list[str], value: str | None) -> int | None:
    """P-Net head index for ``--category`` (an index or one of ``categories``); None for a one-head model.
    Raises SystemExit with the sentence to print when it is missing or unknown."""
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


def photo_hull(cfg, ckpt: Path) -> str:
    """The hull to predict photos with: the checkpoint's test hull, except that a GT hull (no GT for photos)
    becomes S-Net's and P-Net's, with a note on stderr saying so."""
    hull = cfg.ablation.test_hull
    if hull == "gt":
        print(f"note: {ckpt} was tested with the GT hull (ablation={cfg.ablation.name}); photos have no GT, so its "
              "hull comes from S-Net and P-Net", file=sys.stderr)
        hull = "predicted"
    return hull


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.batch_size < 1 or not 0.0 < args.threshold < 1.0 or (args.focal is not None and args.focal <= 0):
        print("error: need --batch-size ≥ 1, 0 < --threshold < 1 and --focal > 0", file=sys.stderr)
        return 2
    mesh_formats = [f.strip().lower().lstrip(".") for f in args.mesh_format.split(",") if f.strip()]
    if not mesh_formats or any(f not in MESH_FORMATS for f in mesh_formats):
        print(f"error: --mesh-format {args.mesh_format}: expected a comma-separated list of {','.join(MESH_FORMATS)}",
              file=sys.stderr)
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
    hull = photo_hull(cfg, ckpt)
    try:
        category = resolve_category(model, list(cfg.data.categories), args.category)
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
    locator, crop = None, args.crop
    if crop == "auto":
        from psvh.predict.locator import load_locator, resolve_locator

        try:
            found = resolve_locator(args.locator, ckpt)
        except FileNotFoundError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        if found is not None:
            locator = load_locator(found, device)
            print(f"automatic crop: object locator {found}")
        elif args.locator == "none":
            print("automatic crop: S-Net window search")
        else:  # S-Net's search is no default: on photos unlike its training views it picks wrong windows
            crop = "alpha"
            print(f"automatic crop: no object locator beside {ckpt} (train one: python -m psvh.predict.locator "
                  "--ckpt CKPT); images without alpha get the largest centred square")
    started = time.perf_counter()
    result = predict_images(paths, model, out_dir, hull=hull, refine=stage != "coarse", bbox=args.bbox,
                            focal=args.focal, crop=crop, batch_size=args.batch_size, threshold=args.threshold,
                            category=category, device=device, mesh_formats=mesh_formats,
                            vertex_colors=args.vertex_colors, locator=locator, grabcut=args.grabcut,
                            matte=args.matte)
    for name, info in result["written"].items():
        print(f"  {name}: {info['faces']} faces, {info['voxels']} voxels ≥ {args.threshold}, crop "
              f"{info['crop']} {info['crop_box']}  ({info['source']})")
    meshes = " ".join(f".{f}" for f in dict.fromkeys(mesh_formats))
    print(f"wrote {len(result['written'])} of {len(paths)} reconstructions to {out_dir} in "
          f"{time.perf_counter() - started:.1f} s (per image: {meshes} .binvox _voxels.npy _silhouette.png "
          f"_input.png _pose.json; all: {'predictions.rrd' if result['rrd'] else 'no .rrd, rerun-sdk absent'})")
    if result["failed"]:
        print(f"{len(result['failed'])} failed: " + ", ".join(result["failed"]), file=sys.stderr)
        return 1
    return 0
