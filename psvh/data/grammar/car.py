"""Car families: sedan, hatchback, wagon, SUV, pickup, van, sports coupe, rounded compact, jeep, open-wheel racer.

Raw frame (:mod:`psvh.data.grammar.primitives`): nose at +x, length about 1 along x, width along z, wheels on
y = 0. Every family draws a :class:`Profile` (body and greenhouse key points, continuous) and hands it to
:func:`assemble`, which builds the shared parts: a lofted upper body, a lower body cut around the wheels
(arches), a glass greenhouse, four wheels with hubs, lights, mirrors and bumpers. Families differ in the
profile and in their extras (a pickup's bed, a roof rack, a spoiler).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from psvh.data.grammar.primitives import Builder, ball, box, loft, rod, rounded_box, section, wheel


@dataclass
class Profile:
    """Side profile of a car (raw units, x forward, y up); see :func:`assemble`."""

    L: float            # overall length
    W: float            # body width (z)
    wr: float           # wheel radius
    wb: float           # wheelbase as a fraction of L
    belt: float         # belt-line height (top of the body)
    hood: float         # hood height at the nose
    deck: float         # rear deck height at the tail
    roof: float         # roof height
    a_base: float       # x of the windscreen base (fraction of L from the centre, + = forward)
    a_top: float        # x of the roof's front edge
    c_top: float        # x of the roof's rear edge
    c_base: float       # x of the rear window's base
    round: float        # cross-section roundness (2 = ellipse, 8 = box)
    tumble: float       # greenhouse top width / body width
    clearance: float    # body bottom height / wheel radius


def assemble(b: Builder, rng: np.random.Generator, p: Profile) -> Profile:
    """Body, greenhouse, wheels and trim of profile ``p``; returns ``p``."""
    L, W, hw = p.L, p.W, p.W / 2
    xf, xr = L / 2, -L / 2
    ax = p.wb * L / 2                                   # axle x positions ±ax
    y0 = p.wr * p.clearance                             # body bottom
    ymid = p.wr * rng.uniform(0.95, 1.25)               # bottom of the upper body (top of the arches)
    nose = rng.uniform(0.03, 0.09) * L
    tail = rng.uniform(0.02, 0.07) * L
    up = [section(xf, ymid + (p.hood - ymid) * 0.2, p.hood, hw * 0.92, roundness=p.round, n=10),
          section(xf - nose, ymid, p.hood + (p.belt - p.hood) * 0.25, hw, roundness=p.round, n=10),
          section(p.a_base * L, ymid, p.belt, hw, roundness=p.round, n=10),
          section(xr + tail, ymid, p.deck, hw, roundness=p.round, n=10),
          section(xr, ymid + (p.deck - ymid) * 0.25, p.deck - (p.deck - ymid) * 0.1, hw * 0.94, roundness=p.round, n=10)]
    b.add(loft(up), "body", "paint", "body")
    gap = p.wr * 1.12                                   # arch half-length around each axle
    lower = {"front": (ax + gap, xf - nose * 0.4), "sill": (-ax + gap, ax - gap), "rear": (xr + tail * 0.4, -ax - gap)}
    for name, (x0, x1) in lower.items():
        if x1 - x0 > 0.01:
            top = ymid + 0.01
            b.add(rounded_box([(x0 + x1) / 2, (y0 + top) / 2, 0], [x1 - x0, top - y0, W * 0.98], 0.02),
                  f"lower_{name}", "paint", "body")
    tw = hw * p.tumble
    green = [section(p.a_base * L, p.belt - 0.01, p.belt + 0.01, hw * 0.96, roundness=p.round, n=8),
             section(p.a_top * L, p.roof - 0.02, p.roof, tw, roundness=p.round, n=8),
             section(p.c_top * L, p.roof - 0.02, p.roof, tw, roundness=p.round, n=8),
             section(p.c_base * L, p.belt - 0.01, p.belt + 0.01, hw * 0.96, roundness=p.round, n=8)]
    b.add(loft(green), "greenhouse", "glass", "glass")
    b.add(loft([section(x * L, p.roof - 0.012, p.roof + 0.004, tw * 1.02, roundness=p.round, n=8)
                for x in (p.a_top - 0.02, p.c_top + 0.02)]), "roof", "paint", "body")
    ww = rng.uniform(0.045, 0.075)
    for sx in (-1, 1):
        for sz in (-1, 1):
            tyre, hub = wheel([sx * ax, p.wr, sz * (hw - ww / 2 + 0.012)], p.wr, ww)
            b.add(tyre, f"tyre{sx:+d}{sz:+d}", "rubber", "tyres")
            b.add(hub, f"hub{sx:+d}{sz:+d}", "chrome" if rng.random() < 0.5 else "metal", "hubs")
    for sz in (-1, 1):
        b.add(box([xf - 0.004, p.hood - 0.02, sz * hw * 0.7], [0.012, 0.025, hw * 0.35]), f"headlight{sz:+d}", "glass", "lights")
        b.add(box([xr + 0.004, p.deck - 0.03, sz * hw * 0.75], [0.012, 0.025, hw * 0.3]), f"taillight{sz:+d}", "plastic", "lights")
        b.add(box([p.a_base * L - 0.02, p.belt + 0.02, sz * (hw + 0.015)], [0.03, 0.025, 0.03]), f"mirror{sz:+d}", "paint", "body")
    if rng.random() < 0.6:
        for name, x in (("bumper_front", xf + 0.004), ("bumper_rear", xr - 0.004)):
            b.add(rounded_box([x, y0 + 0.035, 0], [0.03, 0.04, W * 0.96], 0.012), name, "plastic", "trim")
    return p


def _base(rng, L, W, wr, belt, roof, **kw) -> Profile:
    d = dict(L=L, W=W, wr=wr, wb=rng.uniform(0.56, 0.66), belt=belt, roof=roof, round=rng.uniform(2.6, 7.0),
             tumble=rng.uniform(0.72, 0.9), clearance=rng.uniform(0.35, 0.7))
    d.update(kw)
    hs, ws = rng.uniform(0.78, 1.28), rng.uniform(0.82, 1.2)     # whole-car stretch: height, width, length
    for k in ("belt", "hood", "deck", "roof", "wr"):
        d[k] *= hs
    d["W"] *= ws
    d["L"] *= rng.uniform(0.88, 1.18)
    d["wb"] *= rng.uniform(0.88, 1.1)
    return Profile(**d)


def sedan(b: Builder, rng: np.random.Generator) -> None:
    belt = rng.uniform(0.2, 0.26)
    assemble(b, rng, _base(rng, 1.0, rng.uniform(0.36, 0.44), rng.uniform(0.065, 0.085), belt,
                           belt + rng.uniform(0.1, 0.15), hood=belt - rng.uniform(0.02, 0.06),
                           deck=belt - rng.uniform(0.0, 0.04), a_base=rng.uniform(0.1, 0.2),
                           a_top=rng.uniform(-0.02, 0.06), c_top=rng.uniform(-0.22, -0.12),
                           c_base=rng.uniform(-0.36, -0.28)))


def hatchback(b: Builder, rng: np.random.Generator) -> None:
    belt = rng.uniform(0.21, 0.27)
    assemble(b, rng, _base(rng, rng.uniform(0.8, 0.95), rng.uniform(0.36, 0.44), rng.uniform(0.065, 0.085), belt,
                           belt + rng.uniform(0.12, 0.17), hood=belt - rng.uniform(0.02, 0.06), deck=belt,
                           a_base=rng.uniform(0.08, 0.18), a_top=rng.uniform(-0.04, 0.05),
                           c_top=rng.uniform(-0.38, -0.3), c_base=rng.uniform(-0.47, -0.42)))


def wagon(b: Builder, rng: np.random.Generator) -> None:
    belt = rng.uniform(0.2, 0.25)
    p = assemble(b, rng, _base(rng, rng.uniform(1.0, 1.1), rng.uniform(0.36, 0.43), rng.uniform(0.065, 0.085), belt,
                           belt + rng.uniform(0.11, 0.15), hood=belt - rng.uniform(0.02, 0.06), deck=belt,
                           a_base=rng.uniform(0.12, 0.2), a_top=rng.uniform(-0.02, 0.06),
                           c_top=rng.uniform(-0.47, -0.42), c_base=rng.uniform(-0.52, -0.48)))
    if rng.random() < 0.5:
        _roof_rails(b, p)


def suv(b: Builder, rng: np.random.Generator) -> None:
    wr = rng.uniform(0.085, 0.11)
    belt = rng.uniform(0.28, 0.36)
    p = assemble(b, rng, _base(rng, rng.uniform(0.9, 1.05), rng.uniform(0.4, 0.47), wr, belt,
                           belt + rng.uniform(0.13, 0.19), hood=belt - rng.uniform(0.0, 0.04), deck=belt,
                           a_base=rng.uniform(0.14, 0.24), a_top=rng.uniform(0.0, 0.1),
                           c_top=rng.uniform(-0.47, -0.4), c_base=rng.uniform(-0.5, -0.44),
                           round=rng.uniform(4.5, 9.0), clearance=rng.uniform(0.7, 1.0)))
    if rng.random() < 0.6:
        _roof_rails(b, p)


def pickup(b: Builder, rng: np.random.Generator) -> None:
    wr = rng.uniform(0.08, 0.105)
    belt = rng.uniform(0.27, 0.34)
    L, W = rng.uniform(1.05, 1.2), rng.uniform(0.4, 0.46)
    cab_rear = rng.uniform(-0.12, -0.02)
    p = _base(rng, L, W, wr, belt, belt + rng.uniform(0.12, 0.17), hood=belt - rng.uniform(0.0, 0.04),
              deck=belt, a_base=rng.uniform(0.14, 0.22), a_top=rng.uniform(0.04, 0.1), c_top=cab_rear + 0.01,
              c_base=cab_rear, round=rng.uniform(5.0, 9.0), clearance=rng.uniform(0.7, 1.0))
    assemble(b, rng, p)
    wall, wh = rng.uniform(0.012, 0.02), rng.uniform(0.04, 0.08)     # bed walls above the belt line
    L, W, belt = p.L, p.W, p.belt                                    # after the whole-car stretch
    x0, x1 = -L / 2, cab_rear * L - 0.01
    for s in (-1, 1):
        b.add(box([(x0 + x1) / 2, belt + wh / 2, s * (W / 2 - wall / 2)], [x1 - x0, wh, wall]), f"bedwall{s:+d}", "paint", "body")
    b.add(box([x0 + wall / 2, belt + wh / 2, 0], [wall, wh, W]), "tailgate", "paint", "body")


def van(b: Builder, rng: np.random.Generator) -> None:
    belt = rng.uniform(0.26, 0.32)
    assemble(b, rng, _base(rng, rng.uniform(0.95, 1.1), rng.uniform(0.4, 0.46), rng.uniform(0.07, 0.09), belt,
                           belt + rng.uniform(0.2, 0.28), hood=belt - rng.uniform(0.02, 0.08), deck=belt,
                           a_base=rng.uniform(0.32, 0.42), a_top=rng.uniform(0.18, 0.28),
                           c_top=rng.uniform(-0.5, -0.46), c_base=rng.uniform(-0.5, -0.47),
                           round=rng.uniform(5.0, 9.0), tumble=rng.uniform(0.85, 0.95)))


def coupe(b: Builder, rng: np.random.Generator) -> None:
    belt = rng.uniform(0.15, 0.2)
    p = assemble(b, rng, _base(rng, 1.0, rng.uniform(0.4, 0.47), rng.uniform(0.065, 0.085), belt,
                           belt + rng.uniform(0.07, 0.11), hood=belt - rng.uniform(0.03, 0.06),
                           deck=belt - rng.uniform(0.0, 0.02), a_base=rng.uniform(0.05, 0.16),
                           a_top=rng.uniform(-0.1, -0.02), c_top=rng.uniform(-0.25, -0.15),
                           c_base=rng.uniform(-0.45, -0.32), round=rng.uniform(2.4, 5.0),
                           clearance=rng.uniform(0.25, 0.45)))
    if rng.random() < 0.6:
        belt, x = p.deck, -p.L / 2 + 0.03
        sy = belt + rng.uniform(0.03, 0.06)
        b.add(box([x, sy, 0], [0.07, 0.012, p.W * 0.9]), "spoiler", "paint", "trim")
        for s in (-1, 1):
            b.add(box([x, (belt + sy) / 2, s * p.W * 0.3], [0.02, sy - belt + 0.01, 0.012]), f"spoiler_post{s:+d}", "paint", "trim")


def compact(b: Builder, rng: np.random.Generator) -> None:
    """Rounded small car (beetle / city car): short, tall, elliptical sections, a domed roof."""
    belt = rng.uniform(0.2, 0.25)
    c_top = rng.uniform(-0.3, -0.12)
    assemble(b, rng, _base(rng, rng.uniform(0.7, 0.85), rng.uniform(0.36, 0.42), rng.uniform(0.065, 0.085), belt,
                           belt + rng.uniform(0.12, 0.17), hood=belt - rng.uniform(0.03, 0.08),
                           deck=belt - rng.uniform(0.02, 0.08), a_base=rng.uniform(0.1, 0.22),
                           a_top=rng.uniform(-0.05, 0.08), c_top=c_top, c_base=rng.uniform(-0.48, c_top - 0.08),
                           round=rng.uniform(2.0, 3.0), tumble=rng.uniform(0.6, 0.8)))


def jeep(b: Builder, rng: np.random.Generator) -> None:
    """Boxy off-roader: upright windscreen, big wheels, high clearance, a spare wheel on the tailgate."""
    belt, L = rng.uniform(0.28, 0.34), rng.uniform(0.75, 0.9)
    a_base = rng.uniform(0.12, 0.22)
    p = assemble(b, rng, _base(rng, L, rng.uniform(0.4, 0.47), rng.uniform(0.095, 0.12), belt,
                               belt + rng.uniform(0.14, 0.2), hood=belt - rng.uniform(0.0, 0.03), deck=belt,
                               a_base=a_base, a_top=a_base - rng.uniform(0.01, 0.05), c_top=rng.uniform(-0.47, -0.42),
                               c_base=-0.48, round=rng.uniform(7.0, 10.0), clearance=rng.uniform(0.9, 1.2),
                               tumble=rng.uniform(0.9, 0.98)))
    ww = rng.uniform(0.05, 0.07)
    xr = -p.L / 2
    b.add(rod([xr, p.belt - 0.04, 0], [xr - ww, p.belt - 0.04, 0], p.wr * 0.95, n=14), "spare_tyre", "rubber", "tyres")


def racer(b: Builder, rng: np.random.Generator) -> None:
    """Open-wheel racing car: a narrow tub and nose, exposed wheels, front and rear wings, an airbox."""
    wr, bw = rng.uniform(0.06, 0.08), rng.uniform(0.07, 0.1)             # wheel radius, tub half-width
    track = rng.uniform(0.17, 0.21)                                      # wheel centre |z|
    y0 = wr * rng.uniform(0.3, 0.5)
    b.add(loft([section(0.5, y0 + 0.02, y0 + 0.05, 0.025, roundness=3, n=8),
                section(0.12, y0, y0 + rng.uniform(0.09, 0.12), bw, roundness=3, n=10)]), "nose", "paint", "body")
    top = y0 + rng.uniform(0.12, 0.16)
    b.add(loft([section(0.12, y0, top - 0.03, bw, roundness=4, n=10), section(-0.12, y0, top, bw * 1.3, roundness=4, n=10),
                section(-0.4, y0, y0 + 0.07, bw * 0.6, roundness=4, n=10)]), "tub", "paint", "body")
    for s in (-1, 1):
        b.add(rounded_box([-0.12, y0 + 0.04, s * bw * 1.5], [0.28, 0.08, bw * 0.9], 0.02), f"sidepod{s:+d}", "paint", "body")
    b.add(ball([0.02, top + 0.01, 0], 0.035), "helmet", "plastic", "driver")
    ww = rng.uniform(0.06, 0.08)
    for sx, x in ((1, rng.uniform(0.28, 0.33)), (-1, rng.uniform(-0.34, -0.28))):
        for sz in (-1, 1):
            tyre, hub = wheel([x, wr, sz * track], wr, ww)
            b.add(tyre, f"tyre{sx:+d}{sz:+d}", "rubber", "tyres")
            b.add(hub, f"hub{sx:+d}{sz:+d}", "metal", "hubs")
    b.add(box([0.45, y0 * 0.6, 0], [0.08, 0.012, 2 * track + ww]), "front_wing", "paint", "wings")
    ry = top + rng.uniform(0.02, 0.08)
    b.add(box([-0.46, ry, 0], [0.08, 0.015, 2 * track - ww]), "rear_wing", "paint", "wings")
    for s in (-1, 1):
        b.add(box([-0.46, (y0 + ry) / 2 + 0.02, s * (track - ww / 2)], [0.09, ry - y0, 0.01]), f"endplate{s:+d}", "paint", "wings")


def _roof_rails(b: Builder, p: Profile) -> None:
    x0, x1 = p.c_top * p.L + 0.03, p.a_top * p.L - 0.03
    for s in (-1, 1):
        b.add(box([(x0 + x1) / 2, p.roof + 0.012, s * p.W * p.tumble * 0.4], [x1 - x0, 0.014, 0.014]), f"rail{s:+d}",
              "metal", "trim")


FAMILIES = {  # name: (family function, weight)
    "sedan": (sedan, 1.2),
    "hatchback": (hatchback, 1.0),
    "wagon": (wagon, 0.6),
    "suv": (suv, 1.2),
    "pickup": (pickup, 0.8),
    "van": (van, 0.8),
    "coupe": (coupe, 1.0),
    "compact": (compact, 0.6),
    "jeep": (jeep, 0.8),
    "racer": (racer, 0.4),
}
