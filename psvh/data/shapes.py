"""Procedural ShapeNet-like objects: cars, airplanes, chairs and couches built from convex primitives.

Frame and orientation follow ShapeNet v1 as used by 3D-R2N2 (SPEC §6): +y up, every category faces **+x**
(car and airplane noses, the open side of chairs and couches point to +x), widths and wing spans lie along z.
Each object is centred (bounding-box centre at the origin) and scaled so that its bounding-box diagonal is 1.

A :class:`Shape` is a list of watertight parts (boxes, cylinders, capsules, ellipsoids, convex hulls) that
may overlap; keep them separate — :mod:`psvh.data.voxelize` tests each part and ORs the results, and
:mod:`psvh.data.render` concatenates them for ray casting. Thin parts (chair legs, wings, fins, pickup bed
walls) are 1–3 voxels wide at 32³ on purpose.

One module, above the 300-line guideline, because it is one concept: the procedural shape grammar. The
primitives and the part builder exist only for the four category generators (nothing outside this module uses
them), and the generators are one set of conventions — frame, proportions drawn from ``rng`` in a fixed order
(the generated tree's bytes depend on it), part names, thin-part widths — read and changed together; a module
per category would spread one grammar over five files. It is to be rewritten as a whole for issue #14 (an
embedded world whose training carries over to real renderings), so it is kept whole until then.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass

import numpy as np
import trimesh
from trimesh.transformations import rotation_matrix

from psvh.data.version import check_version
from psvh.data.voxelize import normalize_parts

CATEGORIES: dict[str, str] = {
    "airplane": "02691156",
    "car": "02958343",
    "chair": "03001627",
    "couch": "04256520",
}
"""Category name -> ShapeNet synset id."""
SYNSET_TO_NAME = {v: k for k, v in CATEGORIES.items()}


@dataclass
class Shape:
    """A generated object.

    parts: watertight meshes in the normalised world frame (+y up, front +x, bbox centre 0, bbox diagonal 1).
    colors: float array (P, 3), linear RGB in [0, 1], one row per part.
    names: part labels (for debugging and tests), one per part.
    materials: one material name per part (:data:`psvh.data.materials.MATERIALS`: paint, metal, chrome, wood,
        fabric, leather, plastic, rubber, glass) for generator version 2; None = derived from ``names``
        (:func:`psvh.data.materials.materials_from_names`). Version 1 ignores it.
    groups: colour group per part (parts of a group share a colour) for version 2; None = derived from
        ``names`` like ``materials``.
    """

    parts: list[trimesh.Trimesh]
    colors: np.ndarray
    names: list[str]
    materials: list[str] | None = None
    groups: list[str] | None = None

    def mesh(self) -> trimesh.Trimesh:
        """All parts concatenated into one mesh (for rendering only; overlaps are not resolved)."""
        return trimesh.util.concatenate(self.parts)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) joint axis-aligned bounding box [min, max]."""
        v = np.concatenate([p.vertices for p in self.parts])
        return np.stack([v.min(0), v.max(0)])


# --------------------------------------------------------------------------------------------- primitives
def box(center, extents, rot: np.ndarray | None = None) -> trimesh.Trimesh:
    """Axis-aligned box of ``extents`` at ``center``, optionally rotated (3×3) about its centre."""
    T = np.eye(4)
    if rot is not None:
        T[:3, :3] = rot
    T[:3, 3] = center
    return trimesh.creation.box(extents=np.asarray(extents, float), transform=T)


def _rod(p0, p1, radius: float, sections: int = 10) -> trimesh.Trimesh:
    """Cylinder between two points."""
    return trimesh.creation.cylinder(radius=radius, segment=np.array([p0, p1], float), sections=sections)


def _ellipsoid(center, radii, subdivisions: int = 2) -> trimesh.Trimesh:
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    m.apply_scale(np.asarray(radii, float))
    m.apply_translation(center)
    return m


def _capsule(p0, p1, radius: float) -> trimesh.Trimesh:
    """Capsule whose axis (end-cap centres) runs from p0 to p1."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    m = trimesh.creation.capsule(height=length, radius=radius, count=[12, 8])
    T = trimesh.geometry.align_vectors([0, 0, 1], axis / length)
    T[:3, 3] = (p0 + p1) / 2
    m.apply_transform(T)
    return m


def _hull(points) -> trimesh.Trimesh:
    """Convex hull of points (watertight, outward normals)."""
    return trimesh.convex.convex_hull(np.asarray(points, float))


def _extrude_z(profile_xy, z0: float, z1: float) -> trimesh.Trimesh:
    """Convex prism: a convex (x, y) profile extruded from z0 to z1."""
    p = np.asarray(profile_xy, float)
    pts = np.concatenate([np.c_[p, np.full(len(p), z0)], np.c_[p, np.full(len(p), z1)]])
    return _hull(pts)


def _slab(x_le, x_te, y, z, thick):
    """Four corner points of a wing section: leading/trailing edge × top/bottom at span station z."""
    h = thick / 2
    return [[x_le, y + h, z], [x_le, y - h, z], [x_te, y + h * 0.6, z], [x_te, y - h * 0.6, z]]


class _Builder:
    """Collects parts with colour groups; colours are drawn once per group."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self.parts: list[trimesh.Trimesh] = []
        self.names: list[str] = []
        self.groups: list[str] = []

    def add(self, mesh: trimesh.Trimesh, name: str, group: str | None = None) -> None:
        self.parts.append(mesh)
        self.names.append(name)
        self.groups.append(group or name)

    def build(self, palette: dict[str, np.ndarray] | None = None) -> Shape:
        palette = dict(palette or {})
        base = _random_color(self.rng)
        colors = []
        for g in self.groups:
            if g not in palette:
                # most groups share the base colour with a small jitter, some get their own
                palette[g] = (_random_color(self.rng) if self.rng.random() < 0.35
                              else np.clip(base + self.rng.normal(0, 0.04, 3), 0, 1))
            colors.append(palette[g])
        return _normalize(Shape(self.parts, np.asarray(colors, np.float64), self.names))


def _random_color(rng: np.random.Generator) -> np.ndarray:
    if rng.random() < 0.3:  # greys, like many ShapeNet materials
        return np.full(3, rng.uniform(0.25, 0.9))
    return rng.uniform(0.1, 0.95, 3)


def _normalize(shape: Shape) -> Shape:
    """Centre the joint bounding box at the origin and scale its diagonal to 1."""
    shape.parts = normalize_parts(shape.parts)
    return shape


# --------------------------------------------------------------------------------------------- chair
def _chair(rng: np.random.Generator) -> Shape:
    b = _Builder(rng)
    W, D = rng.uniform(0.42, 0.6), rng.uniform(0.4, 0.55)      # seat width (z), depth (x)
    H = rng.uniform(0.38, 0.5)                                    # seat top height
    t = rng.uniform(0.03, 0.08)                                   # seat thickness
    leg = rng.uniform(0.022, 0.045)                               # leg thickness
    round_legs = rng.random() < 0.4
    splay = rng.uniform(0.02, 0.08) if rng.random() < 0.35 else 0.0
    inset = rng.uniform(0.0, 0.04)
    seat_round = rng.random() < 0.12
    if seat_round:
        b.add(_rod([0, H - t, 0], [0, H, 0], radius=min(W, D) / 2 * 1.05, sections=24), "seat")
    else:
        b.add(box([0, H - t / 2, 0], [D, t, W]), "seat")

    # legs: (x, z) top positions, splayed outward at the floor
    xs, zs = D / 2 - inset - leg / 2, W / 2 - inset - leg / 2
    if seat_round:
        xs, zs = xs * 0.7, zs * 0.7
    tops = [(sx * xs, sz * zs) for sx in (-1, 1) for sz in (-1, 1)]
    for i, (x, z) in enumerate(tops):
        top = np.array([x, H - t, z])
        bot = np.array([x + np.sign(x) * splay, 0.0, z + np.sign(z) * splay])
        if round_legs:
            b.add(_rod(bot, top, leg / 2), f"leg{i}", "legs")
        else:
            h = leg / 2
            sq = np.array([[dx, 0, dz] for dx in (-h, h) for dz in (-h, h)])
            b.add(_hull(np.concatenate([top + sq, bot + sq])), f"leg{i}", "legs")
    if rng.random() < 0.4:  # cross-bars (stretchers)
        yb = rng.uniform(0.08, 0.2)
        f = yb / (H - t)
        r = leg * rng.uniform(0.3, 0.45)
        pos = [np.array([x + np.sign(x) * splay * (1 - f), yb, z + np.sign(z) * splay * (1 - f)]) for x, z in tops]
        pairs = [(0, 1), (2, 3)] if rng.random() < 0.5 else [(0, 1), (2, 3), (0, 2), (1, 3)]
        if rng.random() < 0.3:
            pairs = [(0, 2), (1, 3)]
        for k, (i, j) in enumerate(pairs):
            b.add(_rod(pos[i], pos[j], r, sections=8), f"bar{k}", "legs")

    # back, at -x, tilted backwards about z
    Hb = rng.uniform(0.35, 0.6)
    tilt = np.deg2rad(rng.uniform(0, 15))
    tb = rng.uniform(0.025, 0.06)
    back_x = -D / 2 + tb / 2
    R = rotation_matrix(tilt, [0, 0, 1])[:3, :3]   # +angle about z tips +y towards -x
    pivot = np.array([back_x, H, 0.0])

    def at(local):  # back-local (x, y-from-seat, z) -> world
        return pivot + R @ np.asarray(local, float)

    style = rng.choice(["solid", "slats_v", "slats_h", "frame"])
    if style == "solid":
        b.add(box(at([0, Hb / 2, 0]), [tb, Hb, W * rng.uniform(0.85, 1.0)], R), "back")
    else:
        post = max(leg, 0.03)
        for s in (-1, 1):
            b.add(box(at([0, Hb / 2, s * (W / 2 - post / 2)]), [post, Hb, post], R), f"post{s}", "back")
        rail = rng.uniform(0.04, 0.1)
        b.add(box(at([0, Hb - rail / 2, 0]), [tb, rail, W], R), "top_rail", "back")
        if style == "slats_v":
            n = int(rng.integers(2, 6))
            sw = rng.uniform(0.02, 0.05)
            for k, z in enumerate(np.linspace(-W / 2 + post, W / 2 - post, n + 2)[1:-1]):
                b.add(box(at([0, Hb / 2, z]), [tb * 0.7, Hb - rail, sw], R), f"slat{k}", "back")
        elif style == "slats_h":
            n = int(rng.integers(1, 4))
            for k, y in enumerate(np.linspace(0.05, Hb - rail, n + 1)[:-1]):
                b.add(box(at([0, y + 0.02, 0]), [tb * 0.7, 0.035, W], R), f"slat{k}", "back")

    if rng.random() < 0.3:  # arms
        ah = rng.uniform(0.18, 0.28)
        aw = rng.uniform(0.03, 0.07)
        for s in (-1, 1):
            z = s * (W / 2 - aw / 2)
            b.add(box([0, H + ah, z], [D, 0.03, aw]), f"arm{s}", "arms")
            b.add(box([D / 2 - 0.03, H + ah / 2, z], [0.03, ah, 0.03]), f"arm_post{s}", "arms")
    return b.build()


# --------------------------------------------------------------------------------------------- airplane
def _airplane(rng: np.random.Generator) -> Shape:
    b = _Builder(rng)
    kind = rng.choice(["airliner", "airliner", "fighter", "light"])
    L = 1.0
    r = rng.uniform(0.035, 0.06) if kind != "light" else rng.uniform(0.04, 0.06)
    # fuselage along x, nose at +x
    xf, xb = 0.28 * L, -0.3 * L
    b.add(_rod([xb, 0, 0], [xf, 0, 0], r, sections=16), "fuselage", "body")
    nose = rng.uniform(0.1, 0.22)
    b.add(_ellipsoid([xf, 0, 0], [nose, r, r]), "nose", "body")
    ring = lambda x, rr, y: [[x, y + rr * np.cos(a), rr * np.sin(a)] for a in np.linspace(0, 2 * np.pi, 12, endpoint=False)]
    tail_y = r * rng.uniform(0.2, 0.7)
    b.add(_hull(ring(xb, r, 0) + ring(-0.5 * L, r * rng.uniform(0.15, 0.4), tail_y)), "tailcone", "body")

    # main wings
    if kind == "fighter":
        span, root, taper, sweep = rng.uniform(0.25, 0.35), rng.uniform(0.35, 0.5), rng.uniform(0.1, 0.3), None
        x_root = rng.uniform(-0.05, 0.05)
    elif kind == "light":
        span, root, taper, sweep = rng.uniform(0.45, 0.6), rng.uniform(0.12, 0.18), rng.uniform(0.6, 1.0), rng.uniform(-0.02, 0.04)
        x_root = rng.uniform(0.05, 0.15)
    else:
        span, root, taper, sweep = rng.uniform(0.38, 0.55), rng.uniform(0.16, 0.28), rng.uniform(0.2, 0.45), rng.uniform(0.12, 0.32)
        x_root = rng.uniform(0.0, 0.12)
    if sweep is None:  # delta: tip trailing edge near root trailing edge
        sweep = root * (1 - taper) * rng.uniform(0.8, 1.0)
    tip = root * taper
    y_w = {"light": r * rng.uniform(0.5, 0.9), "fighter": rng.uniform(-0.3, 0.3) * r}.get(kind, -r * rng.uniform(0.3, 0.7))
    dihedral = np.tan(np.deg2rad(rng.uniform(0, 6) if kind != "fighter" else rng.uniform(-3, 2)))
    thick = rng.uniform(0.012, 0.025)
    for s in (-1, 1):
        pts = (_slab(x_root + root / 2, x_root - root / 2, y_w, 0.0, thick)
               + _slab(x_root + root / 2 - sweep, x_root + root / 2 - sweep - tip, y_w + dihedral * span, s * span, thick * 0.6))
        b.add(_hull(pts), f"wing{s}", "wings")

    # tailplanes
    if kind != "fighter" or rng.random() < 0.5:
        tspan, troot = span * rng.uniform(0.3, 0.45), root * rng.uniform(0.45, 0.7)
        x_t = -0.42 * L
        t_tail = rng.random() < 0.2 and kind == "airliner"
        fin_h = rng.uniform(0.12, 0.22)
        y_t = tail_y + fin_h * 0.95 if t_tail else tail_y
        tsweep = troot * rng.uniform(0.2, 0.7)
        for s in (-1, 1):
            pts = (_slab(x_t + troot / 2, x_t - troot / 2, y_t, 0.0, thick * 0.7)
                   + _slab(x_t + troot / 2 - tsweep, x_t - troot / 2 - tsweep * 0.5, y_t, s * tspan, thick * 0.5))
            b.add(_hull(pts), f"tailplane{s}", "wings")
    else:
        fin_h = rng.uniform(0.1, 0.16)
    # fin(s): vertical, swept back
    fin_root = root * rng.uniform(0.5, 0.8)
    x_fin = -0.4 * L
    fsweep = fin_root * rng.uniform(0.3, 0.8)
    fin_t = thick * 0.8
    twin = kind == "fighter" and rng.random() < 0.5
    for k, z in enumerate([-r * 0.8, r * 0.8] if twin else [0.0]):
        base = [[x_fin + fin_root / 2, tail_y, z + dz] for dz in (-fin_t / 2, fin_t / 2)] + \
               [[x_fin - fin_root / 2, tail_y, z + dz] for dz in (-fin_t / 2, fin_t / 2)]
        top_x = x_fin + fin_root / 2 - fsweep
        top = [[top_x, tail_y + fin_h, z + dz * 0.6] for dz in (-fin_t / 2, fin_t / 2)] + \
              [[top_x - fin_root * 0.45, tail_y + fin_h, z + dz * 0.6] for dz in (-fin_t / 2, fin_t / 2)]
        b.add(_hull(base + top), f"fin{k}", "fin")

    # engines under the wings
    if kind == "airliner":
        n = int(rng.choice([2, 2, 4]))
        er = rng.uniform(0.022, 0.04)
        el = rng.uniform(0.1, 0.18)
        stations = [0.35] if n == 2 else [0.28, 0.6]
        for st in stations:
            for s in (-1, 1):
                z = s * span * st
                x_le = x_root + root / 2 - sweep * st
                y = y_w + dihedral * span * st - thick / 2 - er * 1.3
                b.add(_rod([x_le - el * 0.6, y, z], [x_le + el * 0.4, y, z], er, sections=12), f"engine{st}{s}", "engines")
                b.add(box([x_le - el * 0.2, y + er * 0.9, z], [el * 0.6, er * 0.9, 0.008]), f"pylon{st}{s}", "engines")
    elif kind == "light":  # propeller blade
        b.add(box([xf + nose * 0.97, 0, 0], [0.01, rng.uniform(0.15, 0.22), 0.02]), "propeller", "engines")
    return b.build()


# --------------------------------------------------------------------------------------------- car
def _car(rng: np.random.Generator) -> Shape:
    b = _Builder(rng)
    kind = rng.choice(["sedan", "hatchback", "suv", "van", "pickup", "sports"])
    L = 1.0
    W = rng.uniform(0.38, 0.46) if kind != "van" else rng.uniform(0.4, 0.46)
    wr = rng.uniform(0.07, 0.1) * (1.15 if kind in ("suv", "pickup") else 1.0)
    ground = wr * rng.uniform(0.4, 0.8)
    body_h = {"sports": rng.uniform(0.1, 0.13), "suv": rng.uniform(0.17, 0.22), "pickup": rng.uniform(0.16, 0.2),
              "van": rng.uniform(0.16, 0.2)}.get(kind, rng.uniform(0.13, 0.17))
    y0, y1 = ground, ground + body_h
    fn, rn = rng.uniform(0.04, 0.1), rng.uniform(0.03, 0.08)   # front/rear chamfers
    body = [[L / 2, y0 + body_h * 0.25], [L / 2 - fn, y1], [-L / 2 + rn, y1], [-L / 2, y1 - body_h * 0.2],
            [-L / 2, y0 + body_h * 0.15], [-L / 2 + 0.03, y0], [L / 2 - 0.04, y0]]
    b.add(_extrude_z(body, -W / 2, W / 2), "body", "body")

    cab_h = {"sports": rng.uniform(0.08, 0.11), "suv": rng.uniform(0.16, 0.2), "van": rng.uniform(0.2, 0.26),
             "pickup": rng.uniform(0.14, 0.18)}.get(kind, rng.uniform(0.12, 0.15))
    ytop = y1 + cab_h
    if kind == "sedan":
        xb0, xb1, xt0, xt1 = -0.3, rng.uniform(0.15, 0.22), -0.18, rng.uniform(0.0, 0.06)
    elif kind == "hatchback":
        xb0, xb1, xt0, xt1 = -0.47, rng.uniform(0.15, 0.22), -0.4, rng.uniform(0.0, 0.06)
    elif kind == "suv":
        xb0, xb1, xt0, xt1 = -0.48, rng.uniform(0.12, 0.2), -0.47, rng.uniform(0.0, 0.06)
    elif kind == "van":
        xb0, xb1, xt0, xt1 = -0.49, rng.uniform(0.3, 0.4), -0.49, rng.uniform(0.15, 0.25)
    elif kind == "pickup":
        xb0, xb1, xt0, xt1 = -0.1, rng.uniform(0.18, 0.25), -0.1, rng.uniform(0.03, 0.08)
    else:  # sports
        xb0, xb1, xt0, xt1 = -0.3, rng.uniform(0.05, 0.15), -0.15, rng.uniform(-0.08, -0.02)
    tw = W * rng.uniform(0.8, 0.92)    # roof narrower than the body (tumblehome)
    cab = [[xb0, y1 - 0.01, -W / 2 * 0.97], [xb0, y1 - 0.01, W / 2 * 0.97], [xb1, y1 - 0.01, -W / 2 * 0.97],
           [xb1, y1 - 0.01, W / 2 * 0.97], [xt0, ytop, -tw / 2], [xt0, ytop, tw / 2], [xt1, ytop, -tw / 2], [xt1, ytop, tw / 2]]
    b.add(_hull(cab), "cabin", "cabin")

    if kind == "pickup":  # bed: thin side walls and tailgate behind the cab
        wall, wh = rng.uniform(0.015, 0.025), rng.uniform(0.05, 0.08)
        xlen = (xb0 - 0.01) - (-L / 2 + 0.01)
        xc = (xb0 - 0.01 + (-L / 2 + 0.01)) / 2
        for s in (-1, 1):
            b.add(box([xc, y1 + wh / 2, s * (W / 2 - wall / 2)], [xlen, wh, wall]), f"bedwall{s}", "body")
        b.add(box([-L / 2 + 0.01 + wall / 2, y1 + wh / 2, 0], [wall, wh, W]), "tailgate", "body")
    if kind == "sports" and rng.random() < 0.6:  # rear spoiler
        sy = y1 + rng.uniform(0.03, 0.06)
        b.add(box([-L / 2 + 0.05, sy, 0], [0.07, 0.012, W * 0.9]), "spoiler", "trim")
        for s in (-1, 1):
            b.add(box([-L / 2 + 0.05, (y1 + sy) / 2, s * W * 0.3], [0.02, sy - y1, 0.012]), f"spoiler_post{s}", "trim")
    if kind == "suv" and rng.random() < 0.5:  # roof rails
        for s in (-1, 1):
            b.add(box([(xt0 + xt1) / 2, ytop + 0.01, s * tw * 0.4], [(xt1 - xt0) * 0.9, 0.015, 0.012]), f"rail{s}", "trim")
    for s in (-1, 1):  # side mirrors
        b.add(box([xb1 - 0.03, y1 + 0.03, s * (W / 2 + 0.012)], [0.025, 0.025, 0.025]), f"mirror{s}", "trim")

    # wheels: cylinders along z
    ww = rng.uniform(0.05, 0.08)
    wb = rng.uniform(0.3, 0.36)
    for sx in (-1, 1):
        for sz in (-1, 1):
            zc = sz * (W / 2 - ww / 2 + 0.01)
            b.add(_rod([sx * wb, wr, zc - ww / 2], [sx * wb, wr, zc + ww / 2], wr, sections=16),
                  f"wheel{sx}{sz}", "wheels")
    dark = np.full(3, rng.uniform(0.05, 0.2))
    return b.build(palette={"wheels": dark, "cabin": np.clip(dark + rng.uniform(0, 0.35), 0, 1)})


# --------------------------------------------------------------------------------------------- couch
def _couch(rng: np.random.Generator) -> Shape:
    b = _Builder(rng)
    W, D = rng.uniform(1.2, 2.2), rng.uniform(0.75, 1.0)           # width (z), depth (x)
    leg_h = rng.uniform(0.03, 0.12)
    seat_h = rng.uniform(0.38, 0.48)
    cush_t = rng.uniform(0.08, 0.15)
    back_t = rng.uniform(0.12, 0.25)
    back_h = rng.uniform(0.7, 0.95)
    arm_w = rng.uniform(0.08, 0.25) if rng.random() < 0.85 else 0.0
    arm_h = seat_h + rng.uniform(0.08, 0.25)
    base_top = seat_h - cush_t
    b.add(box([0, (leg_h + base_top) / 2, 0], [D, base_top - leg_h, W]), "base", "frame")
    tilt = np.deg2rad(rng.uniform(0, 12))
    R = rotation_matrix(tilt, [0, 0, 1])[:3, :3]
    bc = np.array([-D / 2 + back_t / 2, leg_h, 0]) + R @ np.array([0, (back_h - leg_h) / 2, 0])
    b.add(box(bc, [back_t, back_h - leg_h, W], R), "back", "frame")
    if arm_w > 0:
        roll = rng.random() < 0.35
        for s in (-1, 1):
            z = s * (W / 2 - arm_w / 2)
            top = arm_h - (arm_w / 2 if roll else 0)
            b.add(box([0, (leg_h + top) / 2, z], [D, top - leg_h, arm_w]), f"arm{s}", "frame")
            if roll:
                b.add(_rod([-D / 2, top, z], [D / 2, top, z], arm_w / 2, sections=16), f"armroll{s}", "frame")
    # seat cushions between the arms
    inner = W - 2 * arm_w
    n = int(rng.integers(1, 4))
    gap = 0.01
    cw = (inner - gap * (n + 1)) / n
    cd = D - back_t - 0.02
    for k in range(n):
        z = -inner / 2 + gap + cw / 2 + k * (cw + gap)
        b.add(box([D / 2 - cd / 2, base_top + cush_t / 2, z], [cd, cush_t, cw]), f"cushion{k}", "cushions")
        if rng.random() < 0.6:  # back cushion
            bt = rng.uniform(0.08, 0.15)
            bh = rng.uniform(0.25, 0.4)
            b.add(box([-D / 2 + back_t + bt / 2, seat_h + bh / 2, z], [bt, bh, cw], R), f"backcushion{k}", "cushions")
    if rng.random() < 0.25:  # chaise extension on one side
        s = rng.choice([-1, 1])
        ext = rng.uniform(0.4, 0.7)
        cwid = min(W * 0.4, 0.7)
        z = s * (W / 2 - cwid / 2)
        b.add(box([D / 2 + ext / 2, (leg_h + base_top) / 2, z], [ext, base_top - leg_h, cwid]), "chaise", "frame")
        b.add(box([D / 2 + ext / 2, base_top + cush_t / 2, z], [ext, cush_t, cwid]), "chaise_cushion", "cushions")
    # short legs
    lt = rng.uniform(0.03, 0.06)
    nz = 3 if W > 1.8 else 2
    round_legs = rng.random() < 0.5
    for i, x in enumerate((-D / 2 + lt, D / 2 - lt)):
        for j, z in enumerate(np.linspace(-W / 2 + lt, W / 2 - lt, nz)):
            if round_legs:
                b.add(_rod([x, 0, z], [x, leg_h + 0.01, z], lt / 2), f"leg{i}{j}", "legs")
            else:
                b.add(box([x, (leg_h + 0.01) / 2, z], [lt, leg_h + 0.01, lt]), f"leg{i}{j}", "legs")
    return b.build()


_GENERATORS = {"chair": _chair, "airplane": _airplane, "car": _car, "couch": _couch}


def generate_shape(synset: str, rng: np.random.Generator, version: int = 1, grammar: bool = True) -> Shape:
    """Generate one normalised object of category ``synset`` (synset id like "03001627" or a name like "chair").

    version: the generator version (:data:`psvh.data.generate.VERSIONS`). 1: the grammar of this module.
        2: ``psvh.data.grammar.generate_shape_v2(synset, rng)`` where that package exists, else this module's
        grammar with ``materials`` and ``groups`` left None (the renderer derives them from the part names).
    grammar: False gives version 2 this module's shapes (``data.generate.shapes=v1``).
    Deterministic given the state of ``rng``.
    """
    name = SYNSET_TO_NAME.get(synset, synset)
    if name not in _GENERATORS:
        raise ValueError(f"unknown category {synset!r}; expected one of {sorted(CATEGORIES)} "
                         f"or synsets {sorted(CATEGORIES.values())}")
    version = check_version(version)
    if version == 2 and grammar and importlib.util.find_spec("psvh.data.grammar") is not None:
        from psvh.data.grammar import generate_shape_v2   # (an error inside the package is raised, not hidden)

        return generate_shape_v2(CATEGORIES[name], rng)
    return _GENERATORS[name](rng)
