"""Airplane families: airliner, regional jet (T-tail, rear engines), light propeller plane, turboprop,
fighter (delta or trapezoid wings), glider.

Raw frame (:mod:`psvh.data.grammar.primitives`): fuselage about 1 long along x with the nose at +x, span
along z, +y up. Wings and tail surfaces are tapered, swept hulls of aerofoil sections 0.01–0.025 thick (1–2
voxels at 32³); engines are nacelle frusta on pylons or on the rear fuselage.
"""

from __future__ import annotations

import numpy as np

from psvh.data.grammar.primitives import Builder, box, loft, rod, section, wing


def fuselage(b: Builder, rng: np.random.Generator, r: float, nose: float, tail: float, up: float = 0.5,
             L: float = 1.0, flat: float = 1.0) -> tuple[float, float]:
    """Nose, cylindrical body and upswept tail cone along x (radius ``r``, nose at +L/2); ``nose`` and
    ``tail`` are lengths, ``up`` the tail's rise in radii, ``flat`` the height/width ratio. Returns the x of
    the body's front and rear ends."""
    xf, xr = L / 2 - nose, -L / 2 + tail
    hy = r * flat

    def sec(x, f, y=0.0):
        return section(x, y - hy * f, y + hy * f, r * f, roundness=2.2, n=12)

    b.add(loft([sec(L / 2, 0.08, -hy * 0.2), sec(L / 2 - nose * 0.4, 0.7, -hy * 0.1), sec(xf, 1.0)]),
          "nose", "paint", "body")
    b.add(loft([sec(xf, 1.0), sec(xr, 1.0)]), "fuselage", "paint", "body")
    b.add(loft([sec(xr, 1.0), sec(-L / 2 + tail * 0.4, 0.55, hy * up * 0.6),
                sec(-L / 2, rng.uniform(0.12, 0.3), hy * up)]), "tailcone", "paint", "body")
    b.add(loft([section(L / 2 - nose * 0.55, hy * 0.3, hy * 0.95, r * 0.55, roundness=2.5, n=8),
                section(L / 2 - nose * 0.95, hy * 0.4, hy * 1.05, r * 0.75, roundness=2.5, n=8)]),
          "cockpit", "glass", "glass")
    return xf, xr


def _wings(b, rng, x_le, y, span, root, taper, sweep, thick, dihedral, name="wing", group="wings"):
    for s in (-1, 1):
        b.add(wing([x_le, y, 0], span, root, root * taper, sweep, thick, dihedral, side=s), f"{name}{s:+d}",
              "paint", group)


def _tail(b, rng, r, up, t_tail=False, span=None, thick=0.015, twin=False, fin_h=None):
    """Tailplanes and fin(s) at the rear (fin on the tail cone's top)."""
    fin_h = fin_h or rng.uniform(0.12, 0.2)
    froot = rng.uniform(0.14, 0.22)
    y_top = r * up
    for k, z in enumerate([-r * 0.7, r * 0.7] if twin else [0.0]):
        fin = wing([-0.5 + froot, y_top, z], fin_h, froot, froot * rng.uniform(0.35, 0.7),
                   froot * rng.uniform(0.4, 0.9), thick, axis="y")
        b.add(fin, f"fin{k}", "paint", "fin")
    span = span or rng.uniform(0.12, 0.2)
    troot = rng.uniform(0.09, 0.14)
    y_t = y_top + fin_h * 0.9 if t_tail else y_top * 0.6
    x_t = -0.5 + froot * (0.45 if t_tail else 1.05) - (froot * 0.6 if t_tail else 0)
    _wings(b, rng, x_t + troot * 0.3 if not t_tail else x_t, y_t, span, troot, rng.uniform(0.4, 0.7),
           troot * rng.uniform(0.3, 0.8), thick * 0.8, 0.03, "tailplane", "wings")


def _nacelle(b, name, x, y, z, length, radius, pylon_to=None):
    b.add(rod([x + length * 0.5, y, z], [x - length * 0.5, y, z], radius, n=12, radius1=radius * 0.7),
          name, "metal", "engines")
    if pylon_to is not None:
        b.add(box([x, (y + pylon_to) / 2, z], [length * 0.5, abs(pylon_to - y), 0.008]), f"pylon_{name}",
              "paint", "engines")


def _propeller(b, rng, x, y, z, radius, name="prop"):
    n = int(rng.integers(2, 5))
    b.add(rod([x + 0.02, y, z], [x - 0.015, y, z], radius * 0.12, n=8, radius1=radius * 0.18), f"spinner_{name}",
          "metal", "props")
    a0 = rng.uniform(0, np.pi)
    for k in range(n):
        a = a0 + k * 2 * np.pi / n
        d = np.array([0, np.cos(a), np.sin(a)])
        c = np.array([x, y, z]) + d * radius * 0.5
        ext = np.abs(d) * radius * 0.95 + np.abs(np.array([0, -d[2], d[1]])) * 0.02 + [0.008, 0, 0]
        b.add(box(c, ext), f"blade_{name}{k}", "plastic", "props")


def airliner(b: Builder, rng: np.random.Generator) -> None:
    r = rng.uniform(0.04, 0.06)
    up = rng.uniform(0.3, 0.8)
    fuselage(b, rng, r, rng.uniform(0.08, 0.14), rng.uniform(0.18, 0.26), up)
    span, root = rng.uniform(0.32, 0.62), rng.uniform(0.14, 0.28)
    sweep, x_le, y_w = rng.uniform(0.12, 0.34), rng.uniform(0.08, 0.18), -r * rng.uniform(0.3, 0.7)
    dih, thick = rng.uniform(0.03, 0.12), rng.uniform(0.014, 0.025)
    _wings(b, rng, x_le, y_w, span, root, rng.uniform(0.2, 0.4), sweep, thick, dih)
    _tail(b, rng, r, up, t_tail=False, thick=thick * 0.8)
    er, el = rng.uniform(0.022, 0.038), rng.uniform(0.1, 0.17)
    stations = [rng.uniform(0.28, 0.4)] if rng.random() < 0.65 else [rng.uniform(0.24, 0.3), rng.uniform(0.55, 0.65)]
    for i, st in enumerate(stations):
        for s in (-1, 1):
            xw = x_le - sweep * st
            yw = y_w + dih * span * st
            _nacelle(b, f"engine{i}{s:+d}", xw + el * 0.2, yw - er * 1.4, s * span * st, el, er, pylon_to=yw)


def regional_jet(b: Builder, rng: np.random.Generator) -> None:
    r = rng.uniform(0.04, 0.055)
    up = rng.uniform(0.2, 0.6)
    fuselage(b, rng, r, rng.uniform(0.08, 0.13), rng.uniform(0.2, 0.28), up)
    span, root = rng.uniform(0.34, 0.48), rng.uniform(0.14, 0.22)
    sweep, x_le, y_w = rng.uniform(0.1, 0.25), rng.uniform(0.05, 0.15), -r * rng.uniform(0.4, 0.7)
    _wings(b, rng, x_le, y_w, span, root, rng.uniform(0.3, 0.5), sweep, rng.uniform(0.014, 0.022), rng.uniform(0.03, 0.1))
    _tail(b, rng, r, up, t_tail=True, fin_h=rng.uniform(0.13, 0.2))
    er, el = rng.uniform(0.022, 0.032), rng.uniform(0.1, 0.14)
    x_e = -0.5 + rng.uniform(0.28, 0.36)
    for s in (-1, 1):
        _nacelle(b, f"engine{s:+d}", x_e, r * 0.5, s * (r + er * 1.3), el, er)
        b.add(box([x_e, r * 0.5, s * (r + er * 0.4) / 1.0], [el * 0.5, 0.01, er * 1.6]), f"pylon{s:+d}", "paint", "engines")


def light_prop(b: Builder, rng: np.random.Generator) -> None:
    r = rng.uniform(0.05, 0.07)
    up = rng.uniform(0.2, 0.6)
    fuselage(b, rng, r, rng.uniform(0.12, 0.2), rng.uniform(0.3, 0.4), up, flat=rng.uniform(1.0, 1.3))
    span, root = rng.uniform(0.45, 0.6), rng.uniform(0.13, 0.19)
    high = rng.random() < 0.5
    y_w = r * (0.9 if high else -0.6)
    _wings(b, rng, rng.uniform(0.1, 0.2), y_w, span, root, rng.uniform(0.55, 1.0), rng.uniform(-0.02, 0.04),
           rng.uniform(0.016, 0.025), rng.uniform(0.0, 0.06))
    _tail(b, rng, r, up, t_tail=rng.random() < 0.2)
    _propeller(b, rng, 0.5 + 0.005, -r * 0.2, 0.0, rng.uniform(0.1, 0.15))
    if rng.random() < 0.6:  # fixed landing gear
        for k, (x, z) in enumerate([(0.32, 0.0), (0.05, -r * 1.5), (0.05, r * 1.5)]):
            b.add(rod([x, -r * 0.9, z], [x, -r * 1.9, z], 0.008, n=6), f"strut{k}", "metal", "gear")
            b.add(rod([x, -r * 1.9, z - 0.012], [x, -r * 1.9, z + 0.012], 0.022, n=10), f"gear_wheel{k}", "rubber", "gear")


def turboprop(b: Builder, rng: np.random.Generator) -> None:
    r = rng.uniform(0.045, 0.06)
    up = rng.uniform(0.3, 0.7)
    fuselage(b, rng, r, rng.uniform(0.08, 0.12), rng.uniform(0.22, 0.3), up)
    span, root = rng.uniform(0.45, 0.6), rng.uniform(0.12, 0.17)
    y_w, x_le = r * rng.uniform(0.6, 0.95), rng.uniform(0.08, 0.16)
    _wings(b, rng, x_le, y_w, span, root, rng.uniform(0.45, 0.75), rng.uniform(0.0, 0.05), rng.uniform(0.015, 0.022), 0.0)
    _tail(b, rng, r, up, t_tail=rng.random() < 0.5)
    er, el = rng.uniform(0.022, 0.032), rng.uniform(0.14, 0.2)
    st = rng.uniform(0.25, 0.4)
    for s in (-1, 1):
        _nacelle(b, f"engine{s:+d}", x_le - el * 0.15, y_w - er * 0.4, s * span * st, el, er)
        _propeller(b, rng, x_le + el * 0.38, y_w - er * 0.4, s * span * st, rng.uniform(0.07, 0.1), f"{s:+d}")


def fighter(b: Builder, rng: np.random.Generator) -> None:
    r = rng.uniform(0.04, 0.055)
    fuselage(b, rng, r, rng.uniform(0.18, 0.28), rng.uniform(0.08, 0.14), 0.1, flat=rng.uniform(0.8, 1.0))
    delta = rng.random() < 0.5
    root = rng.uniform(0.4, 0.55) if delta else rng.uniform(0.25, 0.35)
    span = rng.uniform(0.19, 0.33) if delta else rng.uniform(0.22, 0.36)
    taper = rng.uniform(0.05, 0.15) if delta else rng.uniform(0.2, 0.35)
    x_le = rng.uniform(0.0, 0.12)
    sweep = root * (1 - taper) * rng.uniform(0.85, 1.0) if delta else rng.uniform(0.15, 0.25)
    _wings(b, rng, x_le, 0.0, span, root, taper, sweep, rng.uniform(0.012, 0.02), rng.uniform(-0.05, 0.0))
    twin = rng.random() < 0.6
    if delta and rng.random() < 0.5:       # canards
        _wings(b, rng, x_le + rng.uniform(0.12, 0.2), r * 0.3, span * 0.35, 0.08, 0.4, 0.05, 0.012, 0.0, "canard")
        _tail(b, rng, r, 0.8, twin=twin, span=0.001 + span * 0.0, fin_h=rng.uniform(0.1, 0.15))
    else:
        _tail(b, rng, r, 0.8, twin=twin, span=span * rng.uniform(0.45, 0.6), fin_h=rng.uniform(0.1, 0.15))
    for s in (-1, 1):                    # side intakes
        b.add(loft([section(x_le + 0.02, -r * 0.7, r * 0.3, r * 0.35, s * r * 1.0, roundness=4, n=8),
                    section(x_le - root * 0.6, -r * 0.7, r * 0.3, r * 0.35, s * r * 0.8, roundness=4, n=8)]),
              f"intake{s:+d}", "metal", "engines")


def glider(b: Builder, rng: np.random.Generator) -> None:
    r = rng.uniform(0.03, 0.045)
    fuselage(b, rng, r, rng.uniform(0.15, 0.22), rng.uniform(0.45, 0.55), 0.6, flat=1.2)
    span, root = rng.uniform(0.7, 0.95), rng.uniform(0.07, 0.1)
    _wings(b, rng, rng.uniform(0.15, 0.22), r * 0.8, span, root, rng.uniform(0.35, 0.6), rng.uniform(0.0, 0.04),
           rng.uniform(0.012, 0.016), rng.uniform(0.02, 0.08))
    _tail(b, rng, r, 0.6, t_tail=rng.random() < 0.7, span=rng.uniform(0.1, 0.16))


FAMILIES = {  # name: (family function, weight)
    "airliner": (airliner, 2.0),
    "regional_jet": (regional_jet, 1.0),
    "light_prop": (light_prop, 1.0),
    "turboprop": (turboprop, 0.8),
    "fighter": (fighter, 1.5),
    "glider": (glider, 0.4),
}
