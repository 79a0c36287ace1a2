"""Does the automatic crop rescue small, off-centre objects? The crop benchmark of issue #17.

Usage::

    python -m psvh.predict.crop_bench --ckpt CKPT [--objects 80] [--views 4] [--out DIR] [--frame 400 300]
                                      [--max-area 0.25] [--seed 0] [--batch-size 16] [--device auto]
                                      [--locator PATH] [--centre-offset DX DY] [--no-grabcut]
                                      [--matte FADE | --no-matte] [--test-data KEY=VALUE ...]

Test views come from the data the checkpoint's stored config points at (its ``data``, or ``test_data`` merged
over it, as :func:`psvh.pipeline.evaluation_datamodule` evaluates; ``--test-data KEY=VALUE ...`` sets fields of
that ``test_data``, e.g. ``root=../shared/data/r2n2_real 'categories=[car,airplane,chair]' test_split=all`` for
the real R2N2 sample, as ``+sweep/eval=sim_to_real`` does, categories in training order): ``--objects`` test
models spread evenly over
the test split (so over its categories) × ``--views`` views spread over each model's views. Each view is
measured six ways, IoU of V⁺ (V for a coarse checkpoint) at 0.4 against the GT 32³ voxels:

* ``centred``: the view as evaluation feeds it (the 137² rendering's centred 128², on the data's test
  background: white unless its ``test_background`` is ``images``);
* ``pasted_centred``, the reference: the same 128² view at R2N2's scale, centred on the same background photo
  as ``auto_crop``'s (its pixels under the square with R2N2's margin around the pasted box, resized to 128²
  behind the view: :func:`psvh.predict.paste.paste_centred`), saved as JPEG as those photos are, and
  reconstructed with the training camera; it differs from ``auto_crop`` only in the crop (and the object's
  resampling), so ``auto_crop / pasted_centred`` is what the crop costs;
* ``auto_crop``: the RGBA rendering resized so that its object box covers at most ``--max-area`` of a
  ``--frame`` photo and at least ~35 % of that (side factor 0.6–1), pasted off-centre (its centre in the outer
  30 % of the free range on both axes) on a held-out natural background (:mod:`psvh.data.backgrounds`, never
  seen in training), saved as JPEG (quality 95, so no alpha) and reconstructed by the predict path with the
  automatic crop (:func:`psvh.predict.reconstruct.predict_images`, ``crop="auto"``: the object locator trained
  beside the checkpoint, :mod:`psvh.predict.locator`, or ``--locator``; S-Net's window search without one);
* ``pasted_centred_auto``: the reference's photos through the automatic crop as ``auto_crop`` runs it (so with
  its matte), so that ``auto_crop / pasted_centred_auto`` is what the small, off-centre framing costs the same
  pipeline;
* ``centre_crop``: the same photos with the largest centred square (``--crop centre``), what the crop buys;
* ``oracle_box``: the same photos cropped around the box where the object was pasted, as the automatic crop
  crops around the box it finds (:func:`psvh.predict.autocrop.margin_squares`): what a perfect box would give,
  so that ``oracle_box / pasted_centred`` is what the framing costs and ``auto_crop / oracle_box`` what the
  found box costs.

``--centre-offset DX DY`` sets where the square around a box (found or oracle) is centred, in units of the
box's longer side (default :data:`psvh.data.r2n2.R2N2_CENTRE_OFFSET`, as ``python -m psvh.predict`` crops;
``0 0`` centres the box). ``--no-grabcut`` keeps the locator's box as its silhouette gives it
(:mod:`psvh.predict.grabcut`: by default GrabCut sharpens it); ``--matte FADE`` sets how far the automatic crop fades
the photo's background to white outside GrabCut's cut (default :data:`psvh.predict.images.MATTE_FADE`, half of
the way; 1 plain white; ``--no-matte`` keeps the background; :func:`psvh.predict.reconstruct.crop_photos`).

The photos are deterministic per ``--seed``. ``DIR/crop_bench.json`` holds the six means, ``ratio`` =
auto_crop / pasted_centred (the headline), ``ratio_same_pipeline`` = auto_crop / pasted_centred_auto,
``ratio_white`` = auto_crop / centred (which also counts the
background's effect), per-category means, how each crop was chosen, how close the found object box came to the
pasted one (box IoU, share within 4 px), per-image rows, the CPU (its model name, :func:`psvh.precision.cpu_name`) and the timings (with
``search_seconds_per_photo``: the auto crop's predict path less the centred square's, per photo);
``DIR/photos/`` keeps the pasted photos, ``DIR/centred/`` the references. ``DIR`` defaults to
``$PSVH_OUTPUT_ROOT/crop_bench/<timestamp>``.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from psvh.io import atomic_write_text
from psvh.precision import cpu_name
from psvh.data.r2n2 import R2N2_CENTRE_OFFSET
from psvh.predict.autocrop import box_iou, margin_squares
from psvh.predict.cli import add_matte_options
from psvh.predict.images import MATTE_FADE, Prepared, prepare, read_photo
from psvh.data.scenes import cover
from psvh.predict.paste import paste_centred, paste_view
from psvh.predict.writers import Writer

THRESHOLD = 0.4
RESULT_NAME = "crop_bench.json"
WAYS = ("centred", "pasted_centred", "auto_crop", "centre_crop", "oracle_box", "pasted_centred_auto")


def spread(total: int, n: int) -> np.ndarray:
    """``min(n, total)`` distinct indices spread evenly over ``range(total)`` (int64, ascending)."""
    return np.unique(np.linspace(0, total - 1, min(n, total)).round().astype(np.int64))


class Collector(Writer):
    """Keeps each prediction's probabilities and crop, by output name (the photo's stem)."""

    def __init__(self):
        self.seen: dict[str, dict] = {}

    def write(self, name, prediction) -> None:
        prep = prediction.prep
        self.seen[name] = {"probs": prediction.probs, "crop_method": prep.crop_method, "object_box": prep.object_box,
                           "crop_box": prep.crop_box, "matted": prep.matte > 0}


def _iou(probs: np.ndarray, voxels: torch.Tensor) -> float:
    from psvh.evaluation.iou import per_sample_voxel_iou

    return float(per_sample_voxel_iou(torch.from_numpy(np.asarray(probs, np.float32))[None], voxels[None], THRESHOLD))


def _mean(values) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None


def _per_category(rows: list[dict]) -> dict[str, dict]:
    """``{category: {"images", "iou_<way>" for each of WAYS}}`` means over ``rows``."""
    result = {}
    for category in dict.fromkeys(r["category"] for r in rows):
        chosen = [r for r in rows if r["category"] == category]
        result[category] = {"images": len(chosen), **{f"iou_{w}": _mean(r[f"iou_{w}"] for r in chosen) for w in WAYS}}
    return result


def summarise(rows: list[dict]) -> dict:
    """The figures over per-image ``rows`` (each with ``iou_<way>``, ``crop_method``, ``object_box``,
    ``pasted_box``, ``area_fraction``; ``box_iou`` and ``within_4px`` are added to each row)."""
    for r in rows:
        found = r["object_box"]
        r["box_iou"] = box_iou(found, r["pasted_box"])
        r["within_4px"] = found is not None and max(abs(a - b) for a, b in zip(found, r["pasted_box"])) <= 4
    means = {way: _mean(r[f"iou_{way}"] for r in rows) for way in WAYS}
    methods: dict[str, int] = {}
    for r in rows:
        methods[r["crop_method"]] = methods.get(r["crop_method"], 0) + 1
    return {"objects": len({r["model"] for r in rows}), "views": len({r["view"] for r in rows}), "images": len(rows),
            **{f"iou_{way}": means[way] for way in WAYS},
            "ratio": means["auto_crop"] / means["pasted_centred"] if means["pasted_centred"] else None,
            "ratio_white": means["auto_crop"] / means["centred"] if means["centred"] else None,
            "ratio_same_pipeline": (means["auto_crop"] / means["pasted_centred_auto"]
                                    if means["pasted_centred_auto"] else None),
            "ratio_oracle_box": means["oracle_box"] / means["pasted_centred"] if means["pasted_centred"] else None,
            "per_category": _per_category(rows), "crop_methods": methods,
            "matted": sum(bool(r.get("matted")) for r in rows),
            "box_iou_mean": _mean(r["box_iou"] for r in rows), "within_4px": _mean(float(r["within_4px"]) for r in rows),
            "area_fraction_mean": _mean(r["area_fraction"] for r in rows)}


def _groups(categories: list[int], heads: int) -> dict[int | None, list[int]]:
    """Row indices by P-Net head: one group (None) for a one-head model, else one per category index."""
    groups: dict[int | None, list[int]] = {}
    for n, c in enumerate(categories):
        groups.setdefault(c if heads > 1 else None, []).append(n)
    return groups


def run_crop_bench(ckpt: str | Path, out: str | Path, *, objects: int = 80, views: int = 4,
                   frame: tuple[int, int] = (400, 300), max_area: float = 0.25, seed: int = 0, batch_size: int = 16,
                   device: str | torch.device = "cpu", locator: str | Path | None = None,
                   centre_offset: tuple[float, float] = R2N2_CENTRE_OFFSET, grabcut: bool = True,
                   matte: float = MATTE_FADE, test_data: dict | None = None) -> dict:
    """The benchmark of the module docstring on checkpoint ``ckpt``, into folder ``out``; returns (and writes
    to ``out/crop_bench.json``) the summary. ``frame``: (W, H) of the photos in pixels. ``locator``: the object
    locator's ``final.ckpt`` the automatic crop uses (:mod:`psvh.predict.locator`); None: S-Net's window search.
    ``centre_offset``: where the square around a box is centred (:func:`psvh.predict.autocrop.margin_squares`);
    ``grabcut``: the locator's box sharpened by GrabCut (:func:`psvh.predict.locator.locate_photo`); ``matte``:
    how far the auto crop fades the photo's background to white outside GrabCut's cut
    (:func:`psvh.predict.reconstruct.crop_photos`);
    ``test_data``: fields set over the checkpoint's ``test_data`` (the data the views come from)."""
    from omegaconf import OmegaConf

    from psvh.data.backgrounds import load_backgrounds
    from psvh.model import load_model
    from psvh.pipeline import evaluation_datamodule, prepared_datamodule
    from psvh.predict.cli import photo_hull
    from psvh.predict.reconstruct import predict_images, predict_step

    started, out = time.perf_counter(), Path(out)
    (out / "photos").mkdir(parents=True, exist_ok=True)
    (out / "centred").mkdir(exist_ok=True)
    model, cfg, stage = load_model(ckpt)
    model = model.to(device).eval()
    locator_net = None
    if locator is not None:
        from psvh.predict.locator import load_locator

        locator_net = load_locator(locator, device)
    hull, refine = photo_hull(cfg, Path(ckpt)), stage != "coarse"
    if test_data:
        cfg.test_data = OmegaConf.merge(cfg.get("test_data") or {}, test_data)
    data = evaluation_datamodule(cfg, prepared_datamodule(cfg.data))
    test, width, height = data.datasets["test"], int(frame[0]), int(frame[1])
    index, rng = test.index, np.random.default_rng(seed)
    backgrounds = load_backgrounds(data.backgrounds_dir, min_side=64, max_side=2 * max(width, height),
                                   pool="heldout")
    rows, paths, references = [], [], []
    for m in spread(len(index), objects):
        for v in spread(index.views, views):
            m, v = int(m), int(v)
            background = cover(backgrounds[rng.integers(len(backgrounds))], width, height, rng)
            photo, box = paste_view(np.asarray(index.rgba[m, v]), background, rng, max_area)
            name = f"{len(rows):04d}_{index.names[m].replace('/', '_')}_v{v:02d}"
            paths.append(out / "photos" / f"{name}.jpg")
            Image.fromarray(photo).save(paths[-1], quality=95)
            references.append(out / "centred" / f"{name}.jpg")
            reference = paste_centred(np.asarray(index.rgba[m, v]), background, margin_squares(np.array([box]))[0])
            Image.fromarray(reference).save(references[-1], quality=95)
            rows.append({"name": name, "model": index.names[m], "view": v, "item": m * index.views + v,
                         "category": data.category_names[int(index.category[m])], "pasted_box": box,
                         "area_fraction": (box[2] - box[0]) * (box[3] - box[1]) / (width * height)})
    models = [r["item"] // index.views for r in rows]
    groups = _groups([int(index.category[m]) for m in models], int(getattr(model.pnet, "num_categories", 1)))
    voxels = [torch.from_numpy(np.asarray(index.voxels[m], np.float32)) for m in models]
    for category, members in groups.items():                       # centred, as evaluated
        for start in range(0, len(members), batch_size):
            chunk = members[start:start + batch_size]
            items = [test[rows[n]["item"]] for n in chunk]
            preps = [Prepared(it["image"], it["K"], [0, 0, 128, 128], (128, 128)) for it in items]
            preds = predict_step(model, preps, [paths[n] for n in chunk], hull=hull, refine=refine,
                                 category=category, device=device)
            for n, pred in zip(chunk, preds):
                rows[n]["iou_centred"] = _iou(pred.probs, voxels[n])
            oracle = [prepare(read_photo(paths[n]), tuple(int(v) for v in square), None) for n, square in
                      zip(chunk, margin_squares(np.array([rows[n]["pasted_box"] for n in chunk]),
                                                offset=centre_offset))]
            preds = predict_step(model, oracle, [paths[n] for n in chunk], hull=hull, refine=refine,
                                 category=category, device=device)
            for n, pred in zip(chunk, preds):
                rows[n]["iou_oracle_box"] = _iou(pred.probs, voxels[n])
    seconds: dict[str, float] = {}                                   # wall time of each predict_images way
    quiet = logging.getLogger("psvh.predict.reconstruct")
    level = quiet.level
    quiet.setLevel(logging.ERROR)                                    # fallbacks are counted, not printed
    try:
        for way, crop, files in (("pasted_centred", "centre", references), ("auto_crop", "auto", paths),
                                 ("centre_crop", "centre", paths), ("pasted_centred_auto", "auto", references)):
            way_started = time.perf_counter()
            for category, members in groups.items():
                collector = Collector()
                predict_images([files[n] for n in members], model, out / "predict", hull=hull, refine=refine,
                               crop=crop, batch_size=batch_size, threshold=THRESHOLD, category=category,
                               device=device, progress=False, writers=[collector], locator=locator_net,
                               centre_offset=centre_offset, grabcut=grabcut, matte=matte)
                for n in members:
                    seen = collector.seen[rows[n]["name"]]
                    rows[n][f"iou_{way}"] = _iou(seen["probs"], voxels[n])
                    if way == "auto_crop":
                        rows[n].update(crop_method=seen["crop_method"], object_box=seen["object_box"],
                                       crop_box=seen["crop_box"], matted=seen["matted"])
            seconds[way] = time.perf_counter() - way_started
    finally:
        quiet.setLevel(level)
    summary = {"checkpoint": str(ckpt), "stage": stage, "ablation": str(cfg.ablation.name), "hull": hull,
               "refined": refine, "data_root": str(data.root), "test_split": data.test_split,
               "categories": list(data.category_names),
               "test_background": data.test_background, "frame": [width, height], "max_area": max_area,
               "seed": seed, "threshold": THRESHOLD, "locator": None if locator is None else str(locator),
               "centre_offset": [float(v) for v in centre_offset], "grabcut": bool(grabcut), "matte": float(matte),
               **summarise(rows),
               "cpu": cpu_name(), "device": str(device), "torch": torch.__version__,
               "seconds": round(time.perf_counter() - started, 1),
               # what the automatic crop's search adds per photo: the same photos' predict path with the centred square
               "search_seconds_per_photo": round((seconds["auto_crop"] - seconds["centre_crop"]) / len(rows), 4),
               "per_image": rows}
    atomic_write_text(out / RESULT_NAME, json.dumps(summary, indent=2))
    return summary


def format_table(s: dict) -> str:
    """The summary's figures as a few lines of text."""
    def f(x):
        return "n/a" if x is None else f"{x:.3f}"

    methods = ", ".join(f"{n} {m}" for m, n in sorted(s["crop_methods"].items()))
    return "\n".join([
        f"crop benchmark: {s['objects']} objects × {s['views']} views = {s['images']} photos "
        f"{s['frame'][0]}×{s['frame'][1]} (object box ≤ {s['max_area']:.0%} of the frame, mean "
        f"{s['area_fraction_mean']:.0%}), IoU at {s['threshold']} vs GT 32³ ({'V⁺' if s['refined'] else 'V'})",
        f"  centred at R2N2 scale on the same background  {f(s['iou_pasted_centred'])}   (the reference)",
        f"  pasted, auto crop                             {f(s['iou_auto_crop'])}   ratio {f(s['ratio'])}",
        f"  pasted, centred square                        {f(s['iou_centre_crop'])}",
        f"  centred at R2N2 scale, through the auto crop  {f(s['iou_pasted_centred_auto'])}   auto crop ratio "
        f"{f(s['ratio_same_pipeline'])}",
        f"  pasted, cropped around the pasted box (oracle) {f(s['iou_oracle_box'])}   ratio "
        f"{f(s['ratio_oracle_box'])}   (square centre offset {s['centre_offset']} of the box's longer side)",
        f"  centred on the test background, as evaluated  {f(s['iou_centred'])}   auto crop ratio "
        f"{f(s['ratio_white'])}",
        f"  auto crop: {methods}, {s['matted']} matted; object box IoU {f(s['box_iou_mean'])}, "
        f"{s['within_4px']:.0%} within 4 px",
        f"  {s['cpu']}, {s['device']}, {s['seconds']} s; the auto crop adds {s['search_seconds_per_photo']:.3f} s "
        "per photo"])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m psvh.predict.crop_bench", description=__doc__.split("\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ckpt", type=Path, help="checkpoint (default: as python -m psvh.predict)")
    parser.add_argument("--objects", type=int, default=80, help="test models, spread over the test split")
    parser.add_argument("--views", type=int, default=4, help="views per model, spread over its views")
    parser.add_argument("--out", type=Path, help="output folder (default: outputs/crop_bench/<timestamp>)")
    parser.add_argument("--frame", type=int, nargs=2, default=(400, 300), metavar=("W", "H"), help="photo size")
    parser.add_argument("--max-area", type=float, default=0.25, help="largest share of the frame the object box covers")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--device", default="auto", help="cpu, cuda, ... (default: cuda when available)")
    parser.add_argument("--centre-offset", type=float, nargs=2, default=R2N2_CENTRE_OFFSET, metavar=("DX", "DY"),
                        help="centre of the square around a box from the box's, in units of its longer side "
                        f"(default R2N2's {R2N2_CENTRE_OFFSET}; 0 0 centres the box)")
    parser.add_argument("--locator", metavar="PATH", help="object locator for the automatic crop (default: the one "
                        "trained beside the checkpoint, if any, else S-Net's window search; none: the search)")
    parser.add_argument("--no-grabcut", dest="grabcut", action="store_false",
                        help="the locator's box as its silhouette gives it, without GrabCut's sharpening")
    add_matte_options(parser)
    parser.add_argument("--test-data", nargs="+", default=[], metavar="KEY=VALUE",
                        help="fields of the checkpoint's test_data for the views, e.g. root=../shared/data/r2n2_real "
                        "'categories=[car,airplane,chair]' test_split=all")
    args = parser.parse_args(argv)
    if min(args.objects, args.views, args.batch_size) < 1 or not 0 < args.max_area <= 1 or min(args.frame) < 16:
        print("error: need --objects, --views, --batch-size ≥ 1, 0 < --max-area ≤ 1, --frame ≥ 16 px", file=sys.stderr)
        return 2
    from psvh.compose import output_root
    from psvh.model import CheckpointError
    from psvh.predict.checkpoint import NO_MODEL, default_checkpoint

    ckpt = args.ckpt or default_checkpoint()
    if ckpt is None or not Path(ckpt).is_file():
        print(NO_MODEL if ckpt is None else f"error: --ckpt {ckpt} does not exist", file=sys.stderr)
        return 2
    device = ("cuda" if torch.cuda.is_available() else "cpu") if args.device == "auto" else args.device
    from omegaconf import OmegaConf

    if any("=" not in item for item in args.test_data):
        print(f"error: --test-data takes KEY=VALUE fields, got {args.test_data}", file=sys.stderr)
        return 2
    test_data = OmegaConf.to_container(OmegaConf.from_dotlist(args.test_data)) if args.test_data else None
    from psvh.predict.locator import resolve_locator

    try:
        locator = resolve_locator(args.locator, ckpt)
    except FileNotFoundError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"automatic crop: {'object locator ' + str(locator) if locator else 'S-Net window search'}")
    out = args.out or output_root() / "crop_bench" / time.strftime("%Y-%m-%d_%H-%M-%S")
    try:
        summary = run_crop_bench(ckpt, out, objects=args.objects, views=args.views, frame=tuple(args.frame),
                                 max_area=args.max_area, seed=args.seed, batch_size=args.batch_size, device=device,
                                 locator=locator, centre_offset=tuple(args.centre_offset), grabcut=args.grabcut,
                                 matte=args.matte, test_data=test_data)
    except CheckpointError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(format_table(summary))
    print(f"→ {Path(out) / RESULT_NAME}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
