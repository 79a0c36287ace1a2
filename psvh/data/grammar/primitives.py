"""Convex, watertight building blocks of the version-2 shape grammar, and the part collector.

Frame: the object's own frame before normalisation, +y up, front +x, widths along z (SPEC §6); lengths are
in *raw units* (a car is about 1 long, a chair seat about 0.45 high) — :class:`Builder` rescales the whole
object to bounding-box diagonal 1 at the end, so only proportions matter. Angles are in radians.

Every primitive is one convex hull (or a list of them, for tubes), so every part is watertight with outward
normals and has few face planes (the voxeliser's exact half-space test, :mod:`psvh.data.voxelize`). Parts
may overlap: keep them separate, the voxeliser ORs them. Curved, non-convex things (a tube sled, a shell
seat, a fuselage with an upswept tail) are chains of convex pieces.
"""

from __future__ import annotations

import numpy as np
import trimesh

from psvh.data import shapes as _v1
from psvh.data.shapes import Shape
from psvh.data.voxelize import normalize_parts

GREY = 0.6
"""Neutral grey of every part: appearance (palettes) is drawn later from ``materials`` and ``groups``."""


def hull(points) -> trimesh.Trimesh:
    """Convex hull of points (N, 3): watertight, outward normals."""
    return trimesh.convex.convex_hull(np.asarray(points, float))


def rot_z(angle: float) -> np.ndarray:
    """(3, 3) rotation about +z by ``angle`` (positive tips +y towards -x)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def rot_y(angle: float) -> np.ndarray:
    """(3, 3) rotation about +y by ``angle`` (positive turns +x towards -z)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


box = _v1.box  # version 1's box, one definition for both grammars

_OCTANT = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, 0, 1], [0, 1, 1], [1, 1, 1]], float)
_OCTANT /= np.linalg.norm(_OCTANT, axis=1, keepdims=True)


def rounded_box(center, extents, radius: float, rot: np.ndarray | None = None) -> trimesh.Trimesh:
    """Box with edges and corners rounded by ``radius`` (clipped to half the smallest extent), as the hull of
    coarse corner spheres."""
    e = np.asarray(extents, float) / 2
    r = float(min(radius, e.min() * 0.999))
    pts = [np.array(s) * (e - r) + np.array(s) * _OCTANT * r
           for s in np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T]
    p = np.concatenate(pts)
    if rot is not None:
        p = p @ np.asarray(rot).T
    return hull(p + np.asarray(center, float))


def section(x: float, y0: float, y1: float, half_width: float, z0: float = 0.0, roundness: float = 4.0,
            n: int = 12, top_narrow: float = 1.0) -> np.ndarray:
    """Points (n, 3) of a superellipse cross-section in the plane x = const, spanning y in [y0, y1] and z in
    ``z0 ± half_width``; ``roundness`` 2 = ellipse, large = box; ``top_narrow`` < 1 narrows the upper half
    (a car's tumblehome)."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False) + np.pi / n
    c, s = np.cos(a), np.sin(a)
    e = 2.0 / roundness
    yc, hy = (y0 + y1) / 2, (y1 - y0) / 2
    y = yc + hy * np.sign(s) * np.abs(s) ** e
    w = half_width * np.where(s > 0, 1 - (1 - top_narrow) * np.abs(s) ** e, 1.0)
    z = z0 + w * np.sign(c) * np.abs(c) ** e
    return np.c_[np.full(n, x), y, z]


def loft(sections) -> trimesh.Trimesh:
    """Convex hull of a sequence of cross-sections (each (k, 3) points): a lofted, convex solid."""
    return hull(np.concatenate([np.asarray(s, float) for s in sections]))


def ring(center, axis, radius: float, n: int = 8) -> np.ndarray:
    """Points (n, 3) on a circle of ``radius`` about ``center``, perpendicular to ``axis``."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    u = np.cross(axis, [0, 1.0, 0] if abs(axis[1]) < 0.9 else [1.0, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.asarray(center, float) + radius * (np.outer(np.cos(a), u) + np.outer(np.sin(a), v))


def rod(p0, p1, radius: float, n: int = 8, radius1: float | None = None) -> trimesh.Trimesh:
    """Cylinder (or cone frustum when ``radius1`` is given) from ``p0`` to ``p1``, an ``n``-gon in section."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    ax = p1 - p0
    return hull(np.concatenate([ring(p0, ax, radius, n), ring(p1, ax, radius if radius1 is None else radius1, n)]))


def ball(center, radius: float) -> trimesh.Trimesh:
    """Coarse sphere (80 faces)."""
    return ellipsoid(center, [radius] * 3)


def ellipsoid(center, radii, rot: np.ndarray | None = None) -> trimesh.Trimesh:
    """Coarse ellipsoid (80 faces) with semi-axes ``radii`` (3,), optionally rotated."""
    p = trimesh.creation.icosphere(subdivisions=1).vertices * np.asarray(radii, float)
    if rot is not None:
        p = p @ np.asarray(rot).T
    return hull(p + np.asarray(center, float))


def tube(points, radius: float, n: int = 8) -> list[trimesh.Trimesh]:
    """A tube along a polyline (K, 3): one rod per segment and a ball at each interior vertex (a chain of
    capsule-like pieces; bends stay closed)."""
    pts = np.asarray(points, float)
    out = [rod(a, b, radius, n) for a, b in zip(pts[:-1], pts[1:])]
    out += [ball(p, radius) for p in pts[1:-1]]
    return out


def arc(center, radius: float, a0: float, a1: float, k: int, plane: str = "xy") -> np.ndarray:
    """Points (k, 3) on a circular arc from angle ``a0`` to ``a1`` in the given coordinate plane."""
    a = np.linspace(a0, a1, k)
    i, j = {"xy": (0, 1), "xz": (0, 2), "zy": (2, 1)}[plane]
    p = np.zeros((k, 3)) + np.asarray(center, float)
    p[:, i] += radius * np.cos(a)
    p[:, j] += radius * np.sin(a)
    return p


def wing(root_le, span: float, root_chord: float, tip_chord: float, sweep: float, thickness: float,
         dihedral: float = 0.0, side: int = 1, axis: str = "z") -> trimesh.Trimesh:
    """A tapered, swept lifting surface: the hull of a root and a tip aerofoil section (rounded leading edge,
    thin trailing edge).

    root_le: (3,) root leading-edge point; the chord runs towards -x. span: tip distance along ``axis``
    (``"z"``: a wing or tailplane on ``side`` ±1; ``"y"``: a vertical fin going up). sweep: x set-back of the
    tip leading edge (may be negative). thickness: root thickness (the tip is 60 % of it, relative to chord).
    dihedral: tip rise along +y (wings) per unit span.
    """
    le = np.asarray(root_le, float)

    def foil(origin, chord, t):
        xs = np.array([0.0, 0.04, 0.3, 0.7, 1.0]) * -chord
        hs = np.array([0.15, 0.4, 0.5, 0.3, 0.05]) * t
        if axis == "z":
            up = [[x, h, 0] for x, h in zip(xs, hs)] + [[x, -h * 0.7, 0] for x, h in zip(xs, hs)]
        else:
            up = [[x, 0, h] for x, h in zip(xs, hs)] + [[x, 0, -h] for x, h in zip(xs, hs)]
        return origin + np.asarray(up)

    tip_t = thickness * 0.6 * max(tip_chord / max(root_chord, 1e-9), 0.35)
    if axis == "z":
        tip = le + [-sweep, dihedral * span, side * span]
    else:
        tip = le + [-sweep, span, 0.0]
    return hull(np.concatenate([foil(le, root_chord, thickness), foil(tip, tip_chord, tip_t)]))


def wheel(center, radius: float, width: float, n: int = 14) -> list[trimesh.Trimesh]:
    """A tyre with rounded shoulders (axis along z) and a hub disc on each side; [tyre, hub]."""
    c = np.asarray(center, float)
    h = width / 2
    tyre = hull(np.concatenate([ring(c + [0, 0, z], [0, 0, 1], radius * f, n)
                                for z, f in ((-h, 0.82), (-h * 0.6, 1.0), (h * 0.6, 1.0), (h, 0.82))]))
    hub = rod(c - [0, 0, h * 1.04], c + [0, 0, h * 1.04], radius * 0.55, n=10)
    return [tyre, hub]


class Builder:
    """Collects parts with a name, a material and a colour group each; :meth:`build` normalises them."""

    def __init__(self) -> None:
        self.parts: list[trimesh.Trimesh] = []
        self.names: list[str] = []
        self.materials: list[str] = []
        self.groups: list[str] = []

    def add(self, mesh, name: str, material: str, group: str | None = None) -> None:
        """Add one mesh, or a list of meshes named ``name0``, ``name1``, … (a tube's pieces)."""
        meshes = mesh if isinstance(mesh, list) else [mesh]
        for k, m in enumerate(meshes):
            self.parts.append(m)
            self.names.append(name if len(meshes) == 1 else f"{name}{k}")
            self.materials.append(material)
            self.groups.append(group or name)

    def build(self) -> Shape:
        """The normalised :class:`~psvh.data.shapes.Shape` (bbox centre 0, bbox diagonal 1), grey parts."""
        colors = np.full((len(self.parts), 3), GREY)
        return Shape(normalize_parts(self.parts), colors, list(self.names),
                     materials=list(self.materials), groups=list(self.groups))
