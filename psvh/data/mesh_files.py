"""A user's mesh files, read by trimesh for :mod:`psvh.data.prepare`: which files (:func:`find_meshes`), the
rotation from a file's axes to the ShapeNet v1 frame of :mod:`psvh.data.shapes` (:func:`orientation`), every
triangle mesh with per-face colours (:func:`load_mesh`, :func:`face_colors`) and the solid parts the voxels are
made of (:func:`solid_parts`). A file that cannot be used raises :class:`MeshError`, whose message says why."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import trimesh

MESH_SUFFIXES = (".obj", ".glb", ".gltf", ".ply", ".stl", ".off")
DEFAULT_GREY = 0.7
_AXES = {"x": 0, "y": 1, "z": 2}


class MeshError(ValueError):
    """A mesh file that cannot be prepared; the message says why."""


def find_meshes(inputs) -> list[Path]:
    """Mesh files named in ``inputs`` (files, or folders searched recursively for MESH_SUFFIXES), sorted per
    folder, in the order given. A named file is kept whatever its suffix (it will fail to load if not a mesh)."""
    out: list[Path] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            out += sorted(f for f in p.rglob("*") if f.is_file() and f.suffix.lower() in MESH_SUFFIXES)
        else:
            out.append(p)
    return out


def parse_axis(text: str) -> np.ndarray:
    """``+y``, ``-z``, ``x`` … → unit vector (3,)."""
    m = re.fullmatch(r"\s*([+-]?)([xyzXYZ])\s*", text)
    if not m:
        raise ValueError(f"axis must be one of +x -x +y -y +z -z, got {text!r}")
    v = np.zeros(3)
    v[_AXES[m.group(2).lower()]] = -1.0 if m.group(1) == "-" else 1.0
    return v


def orientation(up: str = "+y", front: str | None = None) -> np.ndarray:
    """Rotation (3, 3) taking the file's ``up`` axis to +y and its ``front`` axis to +x (ShapeNet v1 frame as
    in :mod:`psvh.data.shapes`). ``front`` None: +x, or +z when ``up`` is ±x."""
    u = parse_axis(up)
    f = parse_axis(front) if front is not None else (np.array([0.0, 0, 1]) if u[0] else np.array([1.0, 0, 0]))
    if abs(float(u @ f)) > 0.5:
        raise ValueError(f"--up {up} and --front {front} must be different axes")
    return np.stack([f, u, np.cross(f, u)])   # rows: the file axes that become x, y, z


def load_mesh(path: Path) -> tuple[list[trimesh.Trimesh], list[np.ndarray]]:
    """Every triangle mesh of the file in its scene frame, with per-face RGB (F, 3) in [0, 1] each.
    Raises :class:`MeshError` when the file is empty, unreadable or holds no triangles."""
    if path.stat().st_size == 0:
        raise MeshError("empty file")
    try:
        scene = trimesh.load(str(path), force="scene", process=False)
        geoms = scene.dump(concatenate=False) if isinstance(scene, trimesh.Scene) else [scene]
    except Exception as exc:  # trimesh raises many types on bad files
        raise MeshError(f"cannot read it as a mesh ({type(exc).__name__}: {exc})") from exc
    meshes = [g for g in geoms if isinstance(g, trimesh.Trimesh) and len(g.faces)]
    if not meshes:
        raise MeshError("no triangles in the file")
    return meshes, [face_colors(m) for m in meshes]


def face_colors(mesh: trimesh.Trimesh) -> np.ndarray:
    """Per-face RGB (F, 3) in [0, 1] from the mesh's face/vertex colours, material colour or texture."""
    grey = np.full((len(mesh.faces), 3), DEFAULT_GREY)
    kind = getattr(mesh.visual, "kind", None)
    if kind is None:
        return grey
    try:
        visual = mesh.visual.to_color() if kind == "texture" else mesh.visual
        if visual.kind == "face":
            return np.asarray(visual.face_colors, float)[:, :3] / 255.0
        vc = np.asarray(visual.vertex_colors, float)[:, :3] / 255.0
        return vc[np.asarray(mesh.faces)].mean(axis=1)
    except Exception:  # a texture trimesh cannot sample: grey rather than no model
        return grey


def solid_parts(meshes: list[trimesh.Trimesh]) -> list[trimesh.Trimesh]:
    """Geometry only, welded by position, windings made consistent and outward, split into components."""
    parts = []
    for m in meshes:
        g = trimesh.Trimesh(np.asarray(m.vertices, float), np.asarray(m.faces), process=True)
        g.remove_unreferenced_vertices()
        for c in g.split(only_watertight=False):
            trimesh.repair.fix_normals(c)
            parts.append(c)
    return parts
