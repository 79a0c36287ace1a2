"""Reconstruct 3-D objects from your own photos: ``python -m psvh.predict IMAGE... [options]``.

Usage::

    python -m psvh.predict chair.jpg plane.png photos/ [--ckpt CKPT] [--out DIR] [--crop {auto,alpha,centre}]
                           [--bbox x0 y0 x1 y1] [--focal F] [--mesh-format obj[,glb,ply]] [--vertex-colors]
                           [--locator PATH|none] [--no-grabcut] [--matte FADE|--no-matte] [--batch-size 16]
                           [--threshold 0.4] [--category NAME] [--device auto]

A folder argument stands for the ``*.png``/``*.jpg``/``*.jpeg`` files in it. ``--ckpt`` defaults to the
newest ``final.ckpt`` under ``$PSVH_OUTPUT_ROOT/stages/finetune-*/`` (``outputs/`` when unset) whose stored
config is the full model (ablation ``full``), else the newest readable one of any ablation, else the same among
``refine-*`` (:func:`psvh.predict.checkpoint.default_checkpoint`). ``--out`` defaults to
``$PSVH_OUTPUT_ROOT/predictions/<timestamp>``. The checkpoint's own stored config builds the model; one tested
with the GT hull predicts photos with S-Net's and P-Net's hull, and says so on stderr.

Preprocessing (:mod:`psvh.predict.images`)
------------------------------------------
Any PIL-readable file (PNG, JPEG, ...); EXIF orientation is applied first, so ``--bbox`` and ``--focal``
refer to the image as a viewer shows it. RGBA / LA / palette-with-transparency images are composited on plain
white, as the training renderings are; grey and 16-bit images become 3 equal channels. The square fed to the
network is resized to 128×128 (bicubic, antialiased); parts of it outside the photo are white.

Which square (``crop_method`` in ``NAME_pose.json``; :mod:`psvh.predict.autocrop`, :mod:`~psvh.predict.window_search`)
----------------------------------------------------------------------------------------------------------------------
* ``bbox``: ``--bbox x0 y0 x1 y1`` (original pixels, x1/y1 exclusive) for every image, padded to a square
  around its centre, only the box's pixels kept; it overrides ``--crop``.
* ``--crop auto`` (the default) finds the object and crops the square it fills as an R2N2 object fills its
  view (its longer side spans 88/128 of the square: the median over real and generated R2N2 renderings,
  :data:`psvh.data.r2n2.R2N2_FILL`; centred 0.06 of that side above the box, as R2N2 centres its views), then
  runs the network on that square: ``alpha`` where the image has a meaningful alpha channel (the box of
  alpha > 127, the training silhouettes' rule); else ``locator``: the object locator trained beside the
  checkpoint (:mod:`psvh.predict.locator`; ``--locator PATH`` another) looks at the whole image padded to a
  square, then in the square with R2N2's margin around the largest component it found, whose silhouette seeds
  GrabCut (:mod:`psvh.predict.grabcut`; ``--no-grabcut`` keeps the silhouette's box); the cut is also the
  photo's matte: outside it the photo's background is faded half of the way to white before the square is cut
  out (``--matte FADE``: 1 plain white, as an image with alpha is composited; 0.5 the default, which keeps what
  the cut missed of the object in sight; ``--no-matte`` keeps the background; ``matte`` in ``NAME_pose.json``).
  Without a locator, images without alpha get ``centre``, and the command says how to train one.
  ``--locator none``: ``silhouette`` instead, S-Net on square windows of several sizes (the whole image padded to a
  square, and squares of 1, 0.7, 0.5, 0.35 × the shorter side on a grid of stride ≤ a third of their side, each
  resized to 128²), each silhouette scored by how much it looks like a training view (confident, its largest
  connected component's box spanning about 88/128 of the window, centred, not touching the border); the best
  window's box (p > 0.5, largest component), mapped back to the photo's pixels, looked at once more in the square
  with R2N2's margin around it — opt-in: the cpu preset's S-Net does not segment on backgrounds unlike training's,
  and on the authors' 8 demo inputs (already framed) the search picked a part of the image for most of them.
  Where the locator or the search finds no object: ``centre``, with a logged warning.
* ``--crop alpha``: ``alpha`` where the image has a meaningful alpha channel, else ``centre``.
* ``centre``: ``--crop centre``, the largest centred square (as before the automatic crop).

Camera assumption
-----------------
The network was trained on R2N2 renderings: f = 35/32·137 px on the 137² image, centre-cropped to 128², i.e.
``f = 149.84 px`` and principal point ``(64.5, 64.5)`` on the 128² input. **Without ``--focal`` the 128²
square is assumed to have exactly that field of view** (≈ 46° across), whatever the photo's size — the
object should fill the square about as much as a ShapeNet object fills an R2N2 view, as ``--crop auto`` arranges
(with ``--bbox`` or ``--crop centre`` it is up to you). With ``--focal F``
(pixels of the ORIGINAL image, principal point at its centre) K follows the crop and the resize
(:func:`psvh.geometry.crop_intrinsics`, :func:`psvh.geometry.resize_intrinsics`). K only enters the hull
(via the predicted pose) and the reported ``t``; the image networks see pixels alone.

Outputs per image ``NAME`` (file stem made path-safe, ``_2``, ``_3`` ... for repeats)
-------------------------------------------------------------------------------------
``NAME.obj``            surface of V⁺ at ``--threshold`` (marching cubes, closed), unit-grid frame; also or
                        instead ``NAME.glb`` / ``NAME.ply`` with ``--mesh-format obj,glb,ply`` (trimesh), whose
                        vertices carry the input view's colour where each projects with ``--vertex-colors``
                        (predicted pose and K; no visibility test; the OBJ stays geometry only)
``NAME.binvox``         V⁺ ≥ threshold, header translate −0.5, scale 1 (the unit grid)
``NAME_voxels.npy``     float32 (32, 32, 32) V⁺ probabilities indexed [x, y, z]
``NAME_silhouette.png`` S-Net probability, 8-bit grey 128²
``NAME_input.png``      the 128² network input as the nets saw it (the square, matted where it was)
``NAME_pose.json``      Euler angles (deg), 6-D pose, R, t (grid units), K, ``crop_box`` (the square),
                        ``crop_method`` (alpha, silhouette, bbox or centre), ``object_box`` (the box the square
                        was made around; null for centre), ``bbox`` (the ``--bbox`` given), ``matte``
                        (how far the background outside the object's matte was faded to white; 0: not matted)
``predictions.rrd``     Rerun recording of all images (``rerun predictions.rrd``), with the photo and the chosen
                        square and object box drawn on it (``input``, ``input/crop``); skipped, with a warning,
                        where rerun-sdk is not installed (e.g. a GPU node that only has torch)

Crop benchmark
--------------
``python -m psvh.predict.crop_bench --ckpt CKPT [--objects 80 --views 4 --out DIR]`` pastes test views small
and off-centre on held-out natural photos, reconstructs them with the automatic crop and compares the mean IoU
with the same views centred at R2N2's scale on the same background photo (the headline ratio), with those
through the same automatic crop (and its matte), and with them centred as in evaluation
(:mod:`psvh.predict.crop_bench`).

Modules
-------
:mod:`~psvh.predict.images` photos → 128² inputs and K; :mod:`~psvh.predict.autocrop` the object box and its
square (pure box arithmetic); :mod:`~psvh.predict.window_search` the windows, their scores and the search (pure
but for the S-Net call it is given); :mod:`~psvh.predict.reconstruct` the crop choice, the S-Net and model
forwards in batches and the loop; :mod:`~psvh.predict.prediction` one image's result and its surface;
:mod:`~psvh.predict.writers` one writer per output file; :mod:`~psvh.predict.checkpoint` the default model
(chosen by the config stored in each checkpoint); :mod:`~psvh.predict.cli` the command and its exit codes;
:mod:`~psvh.predict.crop_bench` (with :mod:`~psvh.predict.paste`) the crop benchmark.

Frames, voxel axes and the pose convention are those of :mod:`psvh.geometry` (``X = R q + t``).
"""

from psvh.predict.checkpoint import NO_MODEL, default_checkpoint
from psvh.predict.cli import main
from psvh.predict.images import (CROP_METHODS, IMAGE_SUFFIXES, INPUT_SIZE, ImageError, Photo, Prepared, expand_inputs,
                                 load_image, matte_on_white, prepare, read_photo, square_box, to_rgb_on_white,
                                 training_intrinsics)
from psvh.predict.prediction import Prediction, probabilities_to_mesh, sample_vertex_colors
from psvh.predict.reconstruct import CROPS, crop_photos, predict_images, predict_step, safe_names
from psvh.predict.writers import (MESH_FORMATS, BinvoxWriter, InputPngWriter, MeshWriter, ObjWriter, PoseJsonWriter,
                                  RerunWriter, SilhouettePngWriter, VoxelNpyWriter, Writer, default_writers, to_uint8)

__all__ = ["CROPS", "CROP_METHODS", "IMAGE_SUFFIXES", "INPUT_SIZE", "MESH_FORMATS", "NO_MODEL", "BinvoxWriter",
           "ImageError", "InputPngWriter", "MeshWriter", "ObjWriter", "Photo", "PoseJsonWriter", "Prediction",
           "Prepared", "RerunWriter", "SilhouettePngWriter", "VoxelNpyWriter", "Writer", "crop_photos",
           "default_checkpoint", "default_writers", "expand_inputs", "load_image", "main", "matte_on_white",
           "predict_images", "predict_step", "prepare", "probabilities_to_mesh", "read_photo", "safe_names",
           "sample_vertex_colors", "square_box", "to_rgb_on_white", "to_uint8", "training_intrinsics"]
