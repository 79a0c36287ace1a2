"""Reconstruct 3-D objects from your own photos: ``python -m psvh.predict IMAGE... [options]``.

Usage::

    python -m psvh.predict chair.jpg plane.png photos/ [--ckpt CKPT] [--out DIR] [--bbox x0 y0 x1 y1]
                           [--focal F] [--batch-size 16] [--threshold 0.4] [--category NAME] [--device auto]

A folder argument stands for the ``*.png``/``*.jpg``/``*.jpeg`` files in it. ``--ckpt`` defaults to the
newest ``final.ckpt`` under ``$PSVH_OUTPUT_ROOT/stages/finetune-*/`` (``outputs/`` when unset) whose stored
config is the full model (ablation ``full``), else the newest readable one of any ablation, else the same among
``refine-*`` (:func:`psvh.predict.checkpoint.default_checkpoint`). ``--out`` defaults to
``$PSVH_OUTPUT_ROOT/predictions/<timestamp>``. The checkpoint's own stored config builds the model; one tested
with the GT hull predicts photos with S-Net's and P-Net's hull, and says so on stderr.

Preprocessing (:func:`psvh.predict.images.load_image`)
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

Modules
-------
:mod:`~psvh.predict.images` photos → 128² inputs and K; :mod:`~psvh.predict.reconstruct` the batched model
forward and the loop; :mod:`~psvh.predict.prediction` one image's result and its surface;
:mod:`~psvh.predict.writers` one writer per output file; :mod:`~psvh.predict.checkpoint` the default model
(chosen by the config stored in each checkpoint); :mod:`~psvh.predict.cli` the command and its exit codes.

Frames, voxel axes and the pose convention are those of :mod:`psvh.geometry` (``X = R q + t``).
"""

from psvh.predict.checkpoint import NO_MODEL, default_checkpoint
from psvh.predict.cli import main
from psvh.predict.images import (CROP_METHODS, IMAGE_SUFFIXES, INPUT_SIZE, ImageError, Photo, Prepared, expand_inputs,
                                 load_image, prepare, read_photo, square_box, to_rgb_on_white, training_intrinsics)
from psvh.predict.prediction import Prediction, probabilities_to_mesh, sample_vertex_colors
from psvh.predict.reconstruct import CROPS, crop_photos, predict_images, predict_step, safe_names
from psvh.predict.writers import (MESH_FORMATS, BinvoxWriter, MeshWriter, ObjWriter, PoseJsonWriter, RerunWriter,
                                  SilhouettePngWriter, VoxelNpyWriter, Writer, default_writers, to_uint8)

__all__ = ["CROPS", "CROP_METHODS", "IMAGE_SUFFIXES", "INPUT_SIZE", "MESH_FORMATS", "NO_MODEL", "BinvoxWriter",
           "ImageError", "MeshWriter", "ObjWriter", "Photo", "PoseJsonWriter", "Prediction", "Prepared", "RerunWriter",
           "SilhouettePngWriter", "VoxelNpyWriter", "Writer", "crop_photos", "default_checkpoint", "default_writers",
           "expand_inputs", "load_image", "main", "predict_images", "predict_step", "prepare",
           "probabilities_to_mesh", "read_photo", "safe_names", "sample_vertex_colors", "square_box",
           "to_rgb_on_white", "to_uint8", "training_intrinsics"]
