"""Appearance of generator version 2: materials, palettes, procedural textures and the shading that renders
them like ShapeNet's renderings in 3D-R2N2 (issue #14, item 1).

Version 1 (:func:`psvh.data.render.render_views` without ``appearance``) paints every part one saturated colour,
lit by one directional light plus ambient, Lambertian, flat face normals. Version 2 gives every part one of
:data:`MATERIALS` and shades it with

* an albedo drawn per colour group from what real objects of the category are made of (:data:`PALETTES`:
  car paint weighted like real car colours, white and grey airliners, wood, fabric and leather chairs and
  couches), modulated by a procedural texture evaluated at the 3-D hit point in the part's own frame (wood
  grain, fabric weave, brushed metal, leather grain);
* Blinn–Phong specular per material (:data:`FINISHES`: glossy paint, chrome and glass high, fabric none) and
  a Schlick-Fresnel mirror term reflecting a sky/ground environment (chrome, glass, clear-coated paint);
* three directional lights (key from the camera side and above, a weaker fill from the other side, a top/rim
  light from behind) plus a hemispheric ambient (sky above, darker ground below; a cheap stand-in for ambient
  occlusion: downward faces are darker);
* smooth normals on curved parts: per face corner, the area-weighted mean of the normals of the faces around
  the vertex within :attr:`Appearance.smooth_angle` degrees, interpolated barycentrically at the hit point;
  edges sharper than that (box edges, wing edges, cylinder caps) stay sharp;
* a per-view exposure and white balance, mild.

Colours are display values in [0, 1] (as version 1's). Frames: world frame of :mod:`psvh.geometry` (+y up).
Everything is deterministic given the numpy Generators passed in.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
import trimesh

from psvh import geometry

MATERIALS = ("paint", "metal", "chrome", "wood", "fabric", "leather", "plastic", "rubber", "glass")
WORLD_UP = np.array([0.0, 1.0, 0.0])


@dataclass(frozen=True)
class Finish:
    """How a material reflects light. diffuse: weight of the Lambertian term; specular, shininess: Blinn–Phong
    strength and exponent; reflect: Fresnel reflectance at normal incidence of the environment mirror term;
    metallic: highlights and reflections tinted by the albedo; texture: the procedural texture (or None)."""

    diffuse: float
    specular: float
    shininess: float
    reflect: float
    metallic: bool
    texture: str | None


FINISHES: dict[str, Finish] = {
    "paint": Finish(1.0, 0.45, 80.0, 0.06, False, None),
    "metal": Finish(0.75, 0.45, 30.0, 0.12, True, "brushed"),
    "chrome": Finish(0.25, 0.9, 150.0, 0.7, True, None),
    "wood": Finish(1.0, 0.12, 14.0, 0.0, False, "wood"),
    "fabric": Finish(1.0, 0.0, 1.0, 0.0, False, "fabric"),
    "leather": Finish(1.0, 0.2, 12.0, 0.02, False, "leather"),
    "plastic": Finish(1.0, 0.3, 40.0, 0.03, False, None),
    "rubber": Finish(1.0, 0.06, 8.0, 0.0, False, "leather"),
    "glass": Finish(0.6, 0.6, 200.0, 0.12, False, None),
}

_C = dict(white=(0.92, 0.92, 0.9), black=(0.07, 0.07, 0.075), grey=(0.46, 0.47, 0.49), silver=(0.72, 0.73, 0.75),
          light_grey=(0.78, 0.79, 0.8), dark_grey=(0.27, 0.27, 0.29), red=(0.62, 0.07, 0.07), blue=(0.1, 0.2, 0.5),
          navy=(0.14, 0.17, 0.3), green=(0.12, 0.3, 0.18), beige=(0.76, 0.69, 0.56), brown=(0.42, 0.31, 0.22),
          cream=(0.88, 0.85, 0.78), yellow=(0.88, 0.68, 0.12), oak=(0.72, 0.55, 0.36), walnut=(0.42, 0.27, 0.16),
          ebony=(0.22, 0.14, 0.09), honey=(0.62, 0.42, 0.22), tan=(0.6, 0.41, 0.26), chrome=(0.82, 0.82, 0.84),
          steel=(0.62, 0.63, 0.65), glass=(0.07, 0.08, 0.1), smoke_glass=(0.14, 0.16, 0.19), olive=(0.42, 0.42, 0.3))


def _palette(**weights: float) -> tuple[tuple[tuple[float, float, float], float], ...]:
    return tuple((_C[name], w) for name, w in weights.items())


_COMMON = {
    "chrome": _palette(chrome=1),
    "metal": _palette(steel=0.6, grey=0.25, dark_grey=0.15),
    "rubber": _palette(black=1),
    "glass": _palette(glass=0.6, smoke_glass=0.4),
    "plastic": _palette(black=0.45, dark_grey=0.2, white=0.2, grey=0.15),
    "wood": _palette(oak=0.3, walnut=0.3, honey=0.25, ebony=0.15),
    "leather": _palette(black=0.35, brown=0.3, tan=0.2, cream=0.15),
    "fabric": _palette(dark_grey=0.2, grey=0.2, beige=0.15, black=0.15, brown=0.12, navy=0.08, cream=0.05,
                       red=0.03, green=0.02),
    "paint": _palette(white=0.3, black=0.3, grey=0.25, red=0.08, blue=0.07),
}
PALETTES: dict[str, dict[str, tuple]] = {
    "*": _COMMON,
    # car colours roughly as sold: white, black, grey, silver first, then red and blue
    "car": {"paint": _palette(white=0.25, black=0.2, grey=0.17, silver=0.15, red=0.09, blue=0.08, green=0.02,
                              beige=0.02, yellow=0.02),
            "plastic": _palette(black=0.7, dark_grey=0.3)},
    "airplane": {"paint": _palette(white=0.5, light_grey=0.28, grey=0.15, dark_grey=0.07),
                 "livery": _palette(red=0.35, blue=0.35, navy=0.15, yellow=0.1, green=0.05),
                 "metal": _palette(silver=0.6, steel=0.4)},
    "chair": {"plastic": _palette(white=0.3, black=0.35, grey=0.2, red=0.08, blue=0.07)},
    "couch": {"fabric": _palette(grey=0.22, dark_grey=0.16, beige=0.18, cream=0.1, brown=0.14, navy=0.07,
                                 black=0.06, olive=0.04, red=0.03)},
}
JITTER = 0.03
"""A drawn colour lies within ±JITTER (per channel, before clipping to [0, 1]) of an entry of its palette."""


def palette(category: str, material: str) -> tuple:
    """((rgb, weight), ...) of ``material`` for ``category`` (a name such as "car"; unknown: the common ones)."""
    if material not in MATERIALS and material != "livery":
        raise ValueError(f"unknown material {material!r}; expected one of {list(MATERIALS)}")
    return PALETTES.get(category, {}).get(material) or _COMMON.get(material, _COMMON["paint"])


def draw_color(category: str, material: str, rng: np.random.Generator) -> np.ndarray:
    """One colour (3,) of ``material``'s palette for ``category``, weighted, with a ±JITTER jitter."""
    entries = palette(category, material)
    w = np.array([e[1] for e in entries], float)
    rgb = np.array(entries[int(rng.choice(len(entries), p=w / w.sum()))][0])
    return np.clip(rgb + rng.uniform(-JITTER, JITTER, 3), 0, 1)


# --------------------------------------------------------------------------------------------- part names
def _stem(name: str) -> str:
    """Part name without its index or side suffix: "leg3" → "leg", "wheel-11" → "wheel", "engine0.35-1" →
    "engine"."""
    return re.sub(r"[-+0-9.]+$", "", name)


def materials_from_names(category: str, names: list[str], rng: np.random.Generator) -> tuple[list[str], list[str]]:
    """Materials and colour groups for version 1's parts, from the names its generators give them
    (:mod:`psvh.data.shapes`): wheels rubber, car cabins dark glass, legs metal or wood, ... Styles are drawn
    from ``rng`` per object (a wooden chair, an office chair, a leather couch). Returns (materials, groups),
    one per part; parts of a group share a colour."""
    stems = [_stem(n) for n in names]
    r = rng.random(4)
    if category == "car":
        trim = "paint" if r[0] < 0.6 else "plastic"
        table = {"body": ("paint", "body"), "bedwall": ("paint", "body"), "tailgate": ("paint", "body"),
                 "cabin": ("glass", "cabin"), "wheel": ("rubber", "wheels"),
                 "mirror": (trim, "body" if trim == "paint" else "trim"),
                 "spoiler": (trim, "body" if trim == "paint" else "trim"), "spoiler_post": ("plastic", "trim"),
                 "rail": ("metal" if r[1] < 0.5 else "plastic", "rails")}
        default = ("paint", "body")
    elif category == "airplane":
        fin_group = "livery" if r[0] < 0.3 else "body"
        engines = ("paint", "body") if r[1] < 0.5 else ("metal", "engines")
        table = {"fin": ("paint", fin_group), "engine": engines, "pylon": engines, "propeller": ("plastic", "prop")}
        default = ("paint", "body")
    elif category == "chair":
        style = ["wood", "upholstered", "plastic", "office"][int(rng.choice(4, p=[0.35, 0.3, 0.2, 0.15]))]
        if style == "wood":
            seat = ("fabric" if r[0] < 0.3 else "wood", "seat" if r[0] < 0.3 else "frame")
            back, legs = ("wood", "frame"), ("wood", "frame")
        elif style == "upholstered":
            cover = "leather" if r[0] < 0.35 else "fabric"
            seat, back = (cover, "seat"), (cover, "seat")
            legs = ("wood", "legs") if r[1] < 0.4 else ("chrome" if r[2] < 0.3 else "metal", "legs")
        elif style == "plastic":
            seat, back = ("plastic", "seat"), ("plastic", "seat")
            legs = ("wood", "legs") if r[1] < 0.4 else ("metal", "legs") if r[2] < 0.5 else ("plastic", "seat")
        else:   # office: black covers, dark frame
            seat, back = ("leather" if r[0] < 0.4 else "fabric", "seat"), ("leather" if r[0] < 0.4 else "fabric", "seat")
            legs = ("plastic" if r[1] < 0.5 else "metal", "legs")
        table = {"seat": seat, "back": back, "post": back, "top_rail": back, "slat": back,
                 "leg": legs, "bar": legs, "arm": back if r[3] < 0.5 else legs, "arm_post": legs}
        default = seat
    elif category == "couch":
        cover = "leather" if r[0] < 0.25 else "fabric"
        legs = ("wood", "legs") if r[1] < 0.55 else ("metal", "legs") if r[1] < 0.8 else ("plastic", "legs")
        cushions = (cover, "frame" if r[2] < 0.7 else "cushions")
        table = {"cushion": cushions, "backcushion": cushions, "chaise_cushion": cushions, "leg": legs}
        default = (cover, "frame")
    else:
        table, default = {}, ("plastic", "body")
    picked = [table.get(s, default) for s in stems]
    return [m for m, _ in picked], [g for _, g in picked]


# --------------------------------------------------------------------------------------------- appearance
@dataclass
class Appearance:
    """What version 2 paints on a shape's parts (P parts).

    materials: P names of :data:`MATERIALS`. colors: (P, 3) albedo in [0, 1]. frames: (P, 3, 3) rotation of
    each part's texture frame (rows: texture axes in world coordinates; axis 0 is the wood grain and the
    brushing direction, along the part's longest extent). centers: (P, 3) texture-frame origins (world).
    scales: (P,) texture frequency multipliers. smooth_angle: faces meeting at less than this many degrees
    share smooth normals (0 = flat shading).
    """

    materials: list[str]
    colors: np.ndarray
    frames: np.ndarray
    centers: np.ndarray
    scales: np.ndarray
    smooth_angle: float = 50.0

    def __post_init__(self):
        bad = [m for m in self.materials if m not in FINISHES]
        if bad:
            raise ValueError(f"unknown materials {bad}; expected names of {list(MATERIALS)}")
        P = len(self.materials)
        for name, shape in (("colors", (P, 3)), ("frames", (P, 3, 3)), ("centers", (P, 3)), ("scales", (P,))):
            if np.shape(getattr(self, name)) != shape:
                raise ValueError(f"Appearance.{name} must have shape {shape}, got {np.shape(getattr(self, name))}")


def appearance_for(shape, category: str, rng: np.random.Generator, smooth_angle: float = 50.0) -> Appearance:
    """Draw the appearance of a :class:`psvh.data.shapes.Shape` of ``category`` (a name or synset): its
    ``materials`` and ``groups`` when set, else :func:`materials_from_names`; one colour per group."""
    from psvh.data.shapes import SYNSET_TO_NAME

    category = SYNSET_TO_NAME.get(category, category)
    mats, groups = materials_from_names(category, list(shape.names), rng)
    mats = list(shape.materials) if getattr(shape, "materials", None) is not None else mats
    groups = list(shape.groups) if getattr(shape, "groups", None) is not None else groups
    color_of: dict[str, np.ndarray] = {}
    colors = []
    for m, g in zip(mats, groups):
        if g not in color_of:   # a group's colour: the palette of its first part's material
            color_of[g] = draw_color(category, "livery" if g == "livery" else m, rng)
        colors.append(color_of[g])
    frames, centers = [], []
    for part in shape.parts:
        lo, hi = part.bounds
        order = np.argsort(-(hi - lo))               # longest extent first: the grain / brushing axis
        R = np.eye(3)[order]
        if np.linalg.det(R) < 0:
            R[2] = -R[2]
        tilt = trimesh.transformations.rotation_matrix(rng.uniform(-0.08, 0.08), R[2])[:3, :3]
        frames.append(R @ tilt.T)
        centers.append((lo + hi) / 2 + rng.uniform(-0.2, 0.2, 3))
    scales = rng.uniform(0.8, 1.25, len(mats))
    return Appearance(mats, np.asarray(colors, float).reshape(-1, 3), np.asarray(frames).reshape(-1, 3, 3),
                      np.asarray(centers).reshape(-1, 3), scales, smooth_angle)


# --------------------------------------------------------------------------------------------- lights
def random_lights(rng: np.random.Generator, azimuth: float, elevation: float) -> dict:
    """Version 2's lighting of one view (degrees): key light from the camera side and above, fill from the
    other side, top/rim light from behind; hemispheric ambient; exposure and white balance."""
    cam = geometry.camera_direction(azimuth, elevation)
    side = np.cross(WORLD_UP, cam)
    side /= np.linalg.norm(side)
    s = 1.0 if rng.random() < 0.5 else -1.0
    key = cam + WORLD_UP * rng.uniform(0.5, 1.2) + s * side * rng.uniform(0.2, 0.8) + rng.normal(0, 0.2, 3)
    fill = cam + WORLD_UP * rng.uniform(0.0, 0.4) - s * side * rng.uniform(0.6, 1.2)
    rim = -0.5 * cam + WORLD_UP * rng.uniform(1.6, 2.4)   # top/rim: steep, so flat roofs do not mirror it
    wb = 1 + rng.normal(0, 0.015, 3)
    return {"lights": [(key, rng.uniform(0.62, 0.75)), (fill, rng.uniform(0.2, 0.3)), (rim, rng.uniform(0.2, 0.3))],
            "ambient": float(rng.uniform(0.4, 0.5)), "exposure": float(rng.uniform(0.94, 1.06)),
            "white_balance": wb / wb.mean()}


def default_lights(azimuth: float, elevation: float) -> dict:
    """Fixed version-2 lighting (no random draws): key from the camera side, 0.8 up; fill; top."""
    cam = geometry.camera_direction(azimuth, elevation)
    side = np.cross(WORLD_UP, cam)
    side /= np.linalg.norm(side)
    return {"lights": [(cam + 0.8 * WORLD_UP + 0.4 * side, 0.7), (cam - side, 0.25), (-0.5 * cam + 2 * WORLD_UP, 0.25)],
            "ambient": 0.45, "exposure": 1.0, "white_balance": np.ones(3)}


# --------------------------------------------------------------------------------------------- normals
def corner_normals(mesh: trimesh.Trimesh, smooth_angle: float) -> np.ndarray:
    """Smooth normals (F, 3, 3) per face corner: the area-weighted mean of the normals of the faces around the
    corner's vertex whose normal is within ``smooth_angle`` degrees of the face's own (0: the face normal).
    Parts keep their own vertices when concatenated, so smoothing never crosses parts."""
    fn = np.asarray(mesh.face_normals, float)
    faces = np.asarray(mesh.faces)
    F = len(faces)
    if smooth_angle <= 0 or F == 0:
        return np.repeat(fn[:, None], 3, axis=1)
    area = np.asarray(mesh.area_faces, float)
    vert = faces.ravel()                                   # corner c = 3 f + k lies on vertex vert[c]
    order = np.argsort(vert, kind="stable")
    face_of = (order // 3)                                 # faces sorted by vertex
    counts = np.bincount(vert, minlength=len(mesh.vertices))
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    n_pairs = counts[vert]                                 # faces around each corner's vertex
    corner = np.repeat(np.arange(3 * F), n_pairs)
    offset = np.arange(len(corner)) - np.repeat(np.cumsum(n_pairs) - n_pairs, n_pairs)
    other = face_of[starts[vert[corner]] + offset]
    own = corner // 3
    keep = np.einsum("ij,ij->i", fn[own], fn[other]) >= np.cos(np.deg2rad(smooth_angle)) - 1e-9
    acc = np.zeros((3 * F, 3))
    np.add.at(acc, corner[keep], fn[other[keep]] * area[other[keep], None])
    norm = np.linalg.norm(acc, axis=1, keepdims=True)
    acc = np.where(norm > 1e-12, acc / np.maximum(norm, 1e-12), np.repeat(fn, 3, axis=0))
    return acc.reshape(F, 3, 3)


# --------------------------------------------------------------------------------------------- textures
_NOISE = np.random.default_rng(14).normal(size=(8, 3))   # fixed wave directions of the value-free noise


def _noise(q: np.ndarray, freq: float) -> np.ndarray:
    """Smooth pseudo-noise in about [-1, 1] at points q (N, 3): a sum of 8 plane waves of about ``freq``
    cycles per unit in fixed directions."""
    w = _NOISE * freq * 2 * np.pi
    return np.sin(q @ w.T + np.arange(8) * 1.7).sum(1) / np.sqrt(4.0)


def texture(kind: str | None, q: np.ndarray) -> np.ndarray:
    """Albedo multiplier (N,) around 1 at points q (N, 3) of the texture frame (axis 0: grain/brushing)."""
    if kind is None:
        return np.ones(len(q))
    if kind == "wood":     # growth rings around the grain axis, warped by noise, and fine fibres along it
        r = np.hypot(q[:, 1], q[:, 2]) * 40 + 1.2 * _noise(q * [0.3, 1, 1], 3.0)
        rings = (0.5 + 0.5 * np.sin(2 * np.pi * r)) ** 3
        return 1.04 - 0.2 * rings - 0.05 * _noise(q * [0.05, 1, 1], 60.0) / 2
    if kind == "fabric":   # weave finer than a pixel (grain, no moiré) plus a low-frequency mottle
        return 1 + 0.015 * _noise(q, 90.0) / 2 + 0.035 * _noise(q, 4.0)
    if kind == "brushed":  # streaks along axis 0: variation across it only
        return 1 + 0.05 * _noise(q * [0.0, 1, 1], 80.0) / 2
    if kind == "leather":
        return 1 + 0.04 * _noise(q, 35.0) + 0.03 * _noise(q, 5.0)
    raise ValueError(f"unknown texture {kind!r}")


def environment(r: np.ndarray) -> np.ndarray:
    """Radiance (N,) of the sky/ground environment in world directions r (N, 3): bright sky, a dark band just
    below the horizon, grey ground."""
    y = r[:, 1]
    sky = 0.75 + 0.2 * np.clip(y, 0, 1)
    ground = 0.22 + 0.12 * np.clip(-y, 0, 1)
    return np.where(y > 0, sky, ground) * (1 - 0.5 * np.exp(-(y / 0.08) ** 2))


# --------------------------------------------------------------------------------------------- shading
class Shader:
    """Version 2's shading of ray hits on a concatenated mesh; called by :func:`psvh.data.render.render_views`.

    mesh: the parts concatenated (F faces); face_part: (F,) part index per face; appearance: the P parts'
    :class:`Appearance`; lights: one :func:`random_lights` dict per view; centers: (V, 3) camera centres
    (world), the ray origins.
    """

    def __init__(self, mesh: trimesh.Trimesh, face_part: np.ndarray, appearance: Appearance, lights: list[dict],
                 centers: np.ndarray):
        self.face_part = np.asarray(face_part)
        self.app = appearance
        self.triangles = np.asarray(mesh.triangles, float)
        self.face_normals = np.asarray(mesh.face_normals, float)
        self.corner_normals = corner_normals(mesh, appearance.smooth_angle)
        self.centers = np.asarray(centers, float)
        self.light_dir = np.array([[np.asarray(d, float) / np.linalg.norm(d) for d, _ in li["lights"]]
                                   for li in lights])                                   # (V, L, 3)
        self.light_int = np.array([[float(i) for _, i in li["lights"]] for li in lights])  # (V, L)
        self.ambient = np.array([float(li["ambient"]) for li in lights])
        self.gain = np.array([float(li["exposure"]) * np.asarray(li["white_balance"], float) for li in lights])
        fin = [FINISHES[m] for m in appearance.materials]
        self.p_diffuse = np.array([f.diffuse for f in fin])
        self.p_spec = np.array([f.specular for f in fin])
        self.p_shin = np.array([f.shininess for f in fin])
        self.p_reflect = np.array([f.reflect for f in fin])
        self.p_metal = np.array([f.metallic for f in fin])
        self.p_texture = [f.texture for f in fin]

    def hit_normals(self, tri: np.ndarray, points: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Shading normals (N, 3) at hit points (N, 3) of faces tri (N,) seen along unit rays d (N, 3),
        facing the camera (two-sided)."""
        ng = self.face_normals[tri]
        flip = np.where(np.einsum("ij,ij->i", ng, d) > 0, -1.0, 1.0)[:, None]
        bary = trimesh.triangles.points_to_barycentric(self.triangles[tri], points)
        ns = np.einsum("nk,nkj->nj", bary, self.corner_normals[tri])
        ns /= np.maximum(np.linalg.norm(ns, axis=1, keepdims=True), 1e-12)
        ng, ns = ng * flip, ns * flip
        return np.where((np.einsum("ij,ij->i", ns, d) < 0)[:, None], ns, ng)

    def __call__(self, tri_idx: np.ndarray, ray_dirs: np.ndarray, view_idx: np.ndarray):
        """RGB (N, 3) in [0, 1] and hit mask (N,) of N rays (triangle index or -1, directions, view index)."""
        hit = tri_idx >= 0
        out = np.zeros((len(tri_idx), 3))
        tri, vh = tri_idx[hit], view_idx[hit]
        d = ray_dirs[hit] / np.linalg.norm(ray_dirs[hit], axis=1, keepdims=True)
        o = self.centers[vh]
        ng = self.face_normals[tri]
        t = np.einsum("ij,ij->i", self.triangles[tri, 0] - o, ng) / np.einsum("ij,ij->i", d, ng)
        p = o + t[:, None] * d                                  # hit points on the faces' planes (world)
        n = self.hit_normals(tri, p, d)
        part = self.face_part[tri]

        albedo = self.app.colors[part].copy()
        q = np.einsum("nij,nj->ni", self.app.frames[part], p - self.app.centers[part]) * self.app.scales[part, None]
        for kind in {k for k in self.p_texture if k is not None}:
            sel = np.array([self.p_texture[i] == kind for i in range(len(self.p_texture))])[part]
            if sel.any():
                albedo[sel] *= texture(kind, q[sel])[:, None]
        albedo = np.clip(albedo, 0, 1)

        view = -d
        up = n[:, 1]
        light = self.ambient[vh] * (0.8 + 0.2 * up)              # hemispheric ambient: sky above, ground below
        spec = np.zeros(len(tri))
        shin = self.p_shin[part]
        for k in range(self.light_dir.shape[1]):
            ld = self.light_dir[vh, k]
            ndl = np.einsum("ij,ij->i", n, ld)
            light = light + self.light_int[vh, k] * np.clip(ndl, 0, None)
            h = ld + view
            h /= np.maximum(np.linalg.norm(h, axis=1, keepdims=True), 1e-12)
            ndh = np.clip(np.einsum("ij,ij->i", n, h), 0, None)
            spec = spec + self.light_int[vh, k] * np.where(ndl > 0, ndh ** shin, 0.0) * (shin + 8) / (8 * 4)
        metal = self.p_metal[part][:, None]
        tint = np.where(metal, albedo, 1.0)
        cos = np.clip(np.einsum("ij,ij->i", n, view), 0, 1)
        f0 = self.p_reflect[part]
        fresnel = np.where(f0 > 0, f0 + (1 - f0) * (1 - cos) ** 5 * np.where(metal[:, 0], 0.3, 0.5), 0.0)
        r = 2 * cos[:, None] * n - view                         # mirror direction
        rgb = (albedo * (self.p_diffuse[part] * (1 - fresnel) * light)[:, None]
               + tint * (self.p_spec[part] * np.minimum(spec, 4.0))[:, None]
               + tint * (fresnel * environment(r))[:, None])
        out[hit] = rgb * self.gain[vh]
        return np.clip(out, 0, 1), hit
