"""Output files, one small writer each: ``write(name, prediction)`` per image, ``close()`` once at the end.

Per image ``NAME`` in ``out_dir`` (every file written atomically, :mod:`psvh.io`):

- :class:`MeshWriter`: ``NAME.obj`` (and/or ``NAME.glb``, ``NAME.ply``: ``formats``), the surface of ``probs`` at
  ``threshold`` (marching cubes, closed), unit grid; GLB/PLY with per-vertex colours from the input view when
  ``vertex_colors`` (:func:`psvh.predict.prediction.sample_vertex_colors`; OBJ stays geometry only);
  :class:`ObjWriter` is the OBJ-only one;
- :class:`BinvoxWriter`: ``NAME.binvox``, ``probs ≥ threshold``, header translate −0.5, scale 1 (the unit grid);
- :class:`VoxelNpyWriter`: ``NAME_voxels.npy``, float32 (D, D, D) probabilities indexed [x, y, z];
- :class:`SilhouettePngWriter`: ``NAME_silhouette.png``, S-Net's probability, 8-bit grey 128²;
- :class:`InputPngWriter`: ``NAME_input.png``, the 128² network input as the nets saw it (cropped, matted);
- :class:`PoseJsonWriter`: ``NAME_pose.json``, Euler angles (deg), 6-D pose, R, t (grid units), K, crop box, how
  it was chosen (``crop_method``) and the object box it was made around;
- :class:`RerunWriter`: ``predictions.rrd``, all images in one Rerun recording, renamed into place on close.
"""

from __future__ import annotations

import io
import json
import os
import warnings
from pathlib import Path

import numpy as np

from psvh.data.binvox import write_binvox
from psvh.io import atomic_write_bytes, atomic_write_png, atomic_write_text
from psvh.predict.prediction import Prediction

RRD_NAME = "predictions.rrd"
MESH_FORMATS = ("obj", "glb", "ply")


def to_uint8(x: np.ndarray) -> np.ndarray:
    """Values in [0, 1] (clipped) → uint8, rounded (as :func:`psvh.callbacks.rerun_entities.to_uint8`, which
    cannot be imported without rerun-sdk)."""
    return (np.clip(x, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


class Writer:
    """One kind of output. ``write`` is called once per image, ``close`` once after the last (also on error)."""

    def write(self, name: str, prediction: Prediction) -> None:
        raise NotImplementedError

    def close(self) -> None:
        pass


class MeshWriter(Writer):
    """``NAME.<fmt>`` for each of ``formats`` (:data:`MESH_FORMATS`): :meth:`Prediction.mesh` at ``threshold``
    (trimesh's exporters). With ``vertex_colors``, GLB and PLY carry RGBA per vertex from the input view. No
    voxel reaching ``threshold``: one warning; the OBJ is a one-line comment file, GLB/PLY an empty mesh."""

    def __init__(self, out_dir: str | os.PathLike, threshold: float, formats=("obj",), vertex_colors: bool = False):
        formats = tuple(formats)
        unknown = [f for f in formats if f not in MESH_FORMATS]
        if unknown or not formats:
            raise ValueError(f"mesh formats {list(formats)}: expected one or more of {list(MESH_FORMATS)}")
        self.out_dir, self.threshold = Path(out_dir), threshold
        self.formats, self.vertex_colors = tuple(dict.fromkeys(formats)), vertex_colors

    def write(self, name: str, prediction: Prediction) -> None:
        import trimesh

        mesh = prediction.mesh(self.threshold)
        if mesh is None:
            files = ", ".join(f"{name}.{f}" for f in self.formats)
            warnings.warn(f"{prediction.source}: no voxel reaches p ≥ {self.threshold}; {files} "
                          f"{'is an empty mesh' if len(self.formats) == 1 else 'are empty meshes'}", stacklevel=2)
        coloured = None
        for fmt in self.formats:
            path = self.out_dir / f"{name}.{fmt}"
            if fmt == "obj":
                atomic_write_text(path, f"# psvh: empty surface, no voxel with p >= {self.threshold}\n"
                                  if mesh is None else mesh.export(file_type="obj"))
                continue
            if mesh is None:
                atomic_write_bytes(path, trimesh.Trimesh().export(file_type=fmt))
                continue
            if self.vertex_colors and coloured is None:  # a copy: the cached mesh (and the OBJ) stay plain
                coloured = mesh.copy()
                coloured.visual = trimesh.visual.ColorVisuals(coloured, vertex_colors=prediction.vertex_colors(
                    self.threshold))
            atomic_write_bytes(path, (coloured if self.vertex_colors else mesh).export(file_type=fmt))


class ObjWriter(MeshWriter):
    """``NAME.obj`` only (:class:`MeshWriter` with ``formats=("obj",)``)."""

    def __init__(self, out_dir: str | os.PathLike, threshold: float):
        super().__init__(out_dir, threshold, ("obj",))


class BinvoxWriter(Writer):
    """``NAME.binvox``: occupancy ``probs ≥ threshold`` in the unit grid (translate −0.5, scale 1)."""

    def __init__(self, out_dir: str | os.PathLike, threshold: float):
        self.out_dir, self.threshold = Path(out_dir), threshold

    def write(self, name: str, prediction: Prediction) -> None:
        write_binvox(self.out_dir / f"{name}.binvox", prediction.occupied(self.threshold), (-0.5, -0.5, -0.5), 1.0)


class VoxelNpyWriter(Writer):
    """``NAME_voxels.npy``: the probabilities, float32 (D, D, D) [x, y, z]."""

    def __init__(self, out_dir: str | os.PathLike):
        self.out_dir = Path(out_dir)

    def write(self, name: str, prediction: Prediction) -> None:
        buffer = io.BytesIO()
        np.save(buffer, prediction.probs.astype(np.float32))
        atomic_write_bytes(self.out_dir / f"{name}_voxels.npy", buffer.getvalue())


class SilhouettePngWriter(Writer):
    """``NAME_silhouette.png``: S-Net's probability as 8-bit grey (p · 255, rounded), 128²."""

    def __init__(self, out_dir: str | os.PathLike):
        self.out_dir = Path(out_dir)

    def write(self, name: str, prediction: Prediction) -> None:
        atomic_write_png(self.out_dir / f"{name}_silhouette.png", to_uint8(prediction.silhouette))


def pose_record(prediction: Prediction, threshold: float) -> dict:
    """The contents of ``NAME_pose.json``: camera, crop and what ``threshold`` keeps, as plain JSON values.
    ``crop_box``: the square fed to the network, ``crop_method`` how it was chosen (alpha, silhouette, bbox,
    centre), ``object_box`` the box it was made around (None for centre), ``bbox`` the ``--bbox`` given; all in
    original pixels, x1/y1 exclusive; ``matte``: how far the background outside the object's matte was faded to
    white (0: not matted; :func:`psvh.predict.images.matte_on_white`)."""
    prep, pose = prediction.prep, prediction.pose
    mesh = prediction.mesh(threshold)
    return {"source": str(prediction.source), "euler_deg": [float(a) * 360.0 for a in pose[:3]],
            "euler_convention": "R = Rz(θ3)·Rx(θ2)·Ry(θ1), camera x right, y down, z forward (psvh.geometry)",
            "pose": [float(x) for x in pose], "R": prediction.R.tolist(), "t": prediction.t.tolist(),
            "K": prep.K.tolist(), "crop_box": prep.crop_box, "crop_method": prep.crop_method,
            "object_box": prep.object_box, "bbox": prep.bbox, "matte": float(prep.matte),
            "image_size": list(prep.size),
            "threshold": threshold, "occupied_voxels": int(prediction.occupied(threshold).sum()),
            "faces": 0 if mesh is None else int(len(mesh.faces))}


class InputPngWriter(Writer):
    """``NAME_input.png``: the network input (the prepared 128² RGB in [0, 1], after crop and matte) as 8-bit
    RGB."""

    def __init__(self, out_dir: str | os.PathLike):
        self.out_dir = Path(out_dir)

    def write(self, name: str, prediction: Prediction) -> None:
        pixels = to_uint8(prediction.prep.image.numpy().transpose(1, 2, 0))
        atomic_write_png(self.out_dir / f"{name}_input.png", pixels)


class PoseJsonWriter(Writer):
    """``NAME_pose.json``: :func:`pose_record`, indented, UTF-8."""

    def __init__(self, out_dir: str | os.PathLike, threshold: float):
        self.out_dir, self.threshold = Path(out_dir), threshold

    def write(self, name: str, prediction: Prediction) -> None:
        text = json.dumps(pose_record(prediction, self.threshold), indent=2, ensure_ascii=False)
        atomic_write_text(self.out_dir / f"{name}_pose.json", text)


class RerunWriter(Writer):
    """Per-image Rerun entities under ``predictions/<name>`` (frames as in :mod:`psvh.callbacks.rerun_logger`):
    ``camera`` (grid ← camera transform + Pinhole) with ``image`` and ``silhouette``, ``voxels`` (probs ≥
    threshold as Points3D), ``mesh`` (Mesh3D), and ``input``: the photo (its preview, longer side ≤ 512) with
    ``input/crop`` (Boxes2D, preview pixels): the square fed to the network, labelled with how it was chosen,
    and the object box it was made around. Recorded into a temp file, renamed to ``path`` on :meth:`close`.
    Raises ModuleNotFoundError (name ``rerun``) without rerun-sdk."""

    def __init__(self, path: str | os.PathLike, threshold: float):
        import rerun as rr  # imported here, not at module level: predict runs without rerun-sdk (no .rrd)

        self.rr, self.path, self.threshold = rr, Path(path), threshold
        self.tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        self.rec = rr.RecordingStream("psvh_predict")
        self.rec.save(self.tmp)

    def write(self, name: str, prediction: Prediction) -> None:
        from psvh.callbacks.rerun_entities import SILHOUETTE_RGB, camera, grid_frame, silhouette_overlay, voxel_points

        rr, rec, root = self.rr, self.rec, f"predictions/{name}"
        image = prediction.prep.image.permute(1, 2, 0).numpy()  # (128, 128, 3) in [0, 1]
        grid_frame(rec, root)
        for part in camera(prediction.prep.K.numpy(), prediction.R, prediction.t, image.shape[1], image.shape[0]):
            rec.log(f"{root}/camera", part, static=True)
        rec.log(f"{root}/camera/image", rr.Image(to_uint8(image)), static=True)
        overlay = silhouette_overlay(prediction.silhouette, SILHOUETTE_RGB["silhouette_pred"])
        rec.log(f"{root}/camera/silhouette", rr.Image(overlay, draw_order=1.0), static=True)
        rec.log(f"{root}/voxels", voxel_points(prediction.probs, self.threshold), static=True)
        self._log_crop(root, prediction.prep)
        mesh = prediction.mesh(self.threshold)
        if mesh is not None:
            rec.log(f"{root}/mesh", rr.Mesh3D(vertex_positions=np.asarray(mesh.vertices, np.float32),
                                              triangle_indices=np.asarray(mesh.faces, np.uint32),
                                              vertex_normals=np.asarray(mesh.vertex_normals, np.float32)),
                    static=True)

    def _log_crop(self, root: str, prep) -> None:
        """``input`` (the photo's preview) and ``input/crop``: the square and the object box, XYXY."""
        if prep.preview is None:
            return
        rr, s = self.rr, prep.preview_scale
        self.rec.log(f"{root}/input", rr.Image(prep.preview), static=True)
        boxes, labels, colours = [prep.crop_box], [f"crop ({prep.crop_method})"], [(255, 200, 0)]
        if prep.object_box is not None:
            boxes, labels, colours = boxes + [prep.object_box], labels + ["object"], colours + [(0, 200, 255)]
        self.rec.log(f"{root}/input/crop", rr.Boxes2D(array=np.asarray(boxes, np.float32) * s,
                                                      array_format=rr.Box2DFormat.XYXY, labels=labels,
                                                      colors=colours), static=True)

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()  # writes the footer
        os.replace(self.tmp, self.path)


def default_writers(out_dir: str | os.PathLike, threshold: float, mesh_formats=("obj",),
                    vertex_colors: bool = False) -> list[Writer]:
    """The six per-image writers (the mesh in ``mesh_formats``, :class:`MeshWriter`) and, where rerun-sdk is
    installed, :class:`RerunWriter` into ``out_dir/predictions.rrd`` (else a warning: a GPU node with torch
    alone still gets the reconstructions)."""
    out_dir = Path(out_dir)
    writers: list[Writer] = [MeshWriter(out_dir, threshold, mesh_formats, vertex_colors),
                             BinvoxWriter(out_dir, threshold), VoxelNpyWriter(out_dir), SilhouettePngWriter(out_dir),
                             InputPngWriter(out_dir), PoseJsonWriter(out_dir, threshold)]
    try:
        writers.append(RerunWriter(out_dir / RRD_NAME, threshold))
    except ModuleNotFoundError as exc:
        if (exc.name or "").split(".")[0] != "rerun":
            raise
        warnings.warn("rerun-sdk is not installed: no predictions.rrd (pip install rerun-sdk for it)", stacklevel=3)
    return writers
