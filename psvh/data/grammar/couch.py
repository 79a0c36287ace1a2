"""Couch families: straight sofa, loveseat, L-shaped sectional, chaise sofa, low modern sofa on tall legs,
curved sofa.

Raw frame (:mod:`psvh.data.grammar.primitives`): metres-like units, floor at y = 0, seat about 0.42 high,
the open front at +x and the back at -x, width along z. Most families share :func:`sofa`, which builds a
plinth, a back, two arms of one of several styles, seat and back cushions and legs over a (x, z) rectangle;
the sectional and chaise add a module in front of one end. Parts named ``back*``, ``cushion*`` and
``leg*`` (tests read them).
"""

from __future__ import annotations

import numpy as np

from psvh.data.grammar.primitives import Builder, loft, rod, rot_y, rot_z, rounded_box, section

ARM_STYLES = ("box", "roll", "slim", "slope", "none")


def _legs(b: Builder, rng, x0, x1, z0, z1, h, mat, tag=""):
    t = rng.uniform(0.025, 0.05)
    nz = 3 if z1 - z0 > 1.7 else 2
    for i, x in enumerate((x0 + t, x1 - t)):
        for j, z in enumerate(np.linspace(z0 + t, z1 - t, nz)):
            b.add(rod([x, 0, z], [x, h + 0.02, z], t * 0.35, n=8, radius1=t / 2), f"leg{tag}{i}{j}", mat, "legs")


def _cushions(b: Builder, rng, x0, x1, z0, z1, y, t, n, mat, tag=""):
    gap = 0.012
    w = (z1 - z0 - gap * (n + 1)) / n
    rr = rng.uniform(0.01, t / 2)
    for k in range(n):
        z = z0 + gap + w / 2 + k * (w + gap)
        b.add(rounded_box([(x0 + x1) / 2, y + t / 2, z], [x1 - x0, t, w], rr), f"cushion{tag}{k}", mat, "cushions")


def sofa(b: Builder, rng: np.random.Generator, W: float, D: float, arms=("drawn", "drawn"), low: bool = False,
         n_seats: int | None = None) -> dict:
    """A sofa of width ``W`` (z) and depth ``D`` (x), centred on x = z = 0; returns its dimensions."""
    mat = rng.choice(["fabric", "fabric", "leather"]).item()
    leg_h = rng.uniform(0.12, 0.25) if low else rng.uniform(0.02, 0.12)
    seat_h = rng.uniform(0.36, 0.46)
    cush_t = rng.uniform(0.07, 0.15)
    back_t = rng.uniform(0.1, 0.24)
    back_h = seat_h + (rng.uniform(0.15, 0.3) if low else rng.uniform(0.3, 0.55))
    rr = rng.uniform(0.01, 0.07)
    base_top = seat_h - cush_t
    b.add(rounded_box([0, (leg_h + base_top) / 2, 0], [D, base_top - leg_h, W], rr), "base", mat, "frame")
    tilt = rng.uniform(0, 0.2)
    R = rot_z(tilt)
    lift = back_t / 2 * np.sin(tilt)                   # keeps the tilted back's rear corner above the legs
    bc = np.array([-D / 2 + back_t / 2, leg_h + lift, 0]) + R @ [0, (back_h - leg_h - lift) / 2, 0]
    b.add(rounded_box(bc, [back_t, back_h - leg_h - lift, W], rr * 1.5, R), "back", mat, "frame")
    style = rng.choice(ARM_STYLES[:4]).item()
    arm_w = {"box": rng.uniform(0.12, 0.25), "roll": rng.uniform(0.12, 0.22), "slim": rng.uniform(0.04, 0.08),
             "slope": rng.uniform(0.12, 0.2)}[style]
    arm_h = seat_h + rng.uniform(0.08, 0.28)
    zl, zr = -W / 2, W / 2
    for s, which in zip((-1, 1), arms):
        if which != "drawn":
            continue
        z = s * (W / 2 - arm_w / 2)
        if style == "roll":
            b.add(rounded_box([0, (leg_h + arm_h) / 2, z], [D, arm_h - leg_h, arm_w * 0.8], rr), f"arm{s:+d}", mat, "frame")
            b.add(rod([-D / 2, arm_h, z + s * arm_w * 0.1], [D / 2, arm_h, z + s * arm_w * 0.1], arm_w * 0.55, n=12),
                  f"armroll{s:+d}", mat, "frame")
        elif style == "slope":
            drop = rng.uniform(0.03, 0.12)             # the arm slopes down towards the front
            b.add(loft([section(-D / 2, leg_h, arm_h, arm_w / 2, z, roundness=5, n=12),
                        section(D / 2, leg_h, arm_h - drop, arm_w / 2, z, roundness=5, n=12)]), f"arm{s:+d}", mat, "frame")
        else:
            b.add(rounded_box([0, (leg_h + arm_h) / 2, z], [D, arm_h - leg_h, arm_w], min(rr * 2, arm_w * 0.45)),
                  f"arm{s:+d}", mat, "frame")
        if s < 0:
            zl = -W / 2 + arm_w
        else:
            zr = W / 2 - arm_w
    n = n_seats or int(np.clip(round((zr - zl) / rng.uniform(0.5, 0.8)), 1, 4))
    _cushions(b, rng, -D / 2 + back_t, D / 2, zl, zr, base_top, cush_t, n, mat)
    if rng.random() < 0.65:
        bt, bh = rng.uniform(0.08, 0.16), (back_h - seat_h) * rng.uniform(0.6, 0.95)
        gap = 0.012
        w = (zr - zl - gap * (n + 1)) / n
        for k in range(n):
            z = zl + gap + w / 2 + k * (w + gap)
            c = np.array([-D / 2 + back_t + bt / 2, seat_h + bh / 2, z])
            b.add(rounded_box(c, [bt, bh, w], bt * 0.4, R), f"back_cushion{k}", mat, "cushions")
    lm = rng.choice(["wood", "metal", "plastic"]).item()
    _legs(b, rng, -D / 2, D / 2, -W / 2, W / 2, leg_h, lm)
    return dict(mat=mat, leg_h=leg_h, base_top=base_top, cush_t=cush_t, lm=lm, rr=rr)


def straight(b: Builder, rng: np.random.Generator) -> None:
    sofa(b, rng, rng.uniform(1.6, 2.5), rng.uniform(0.8, 1.05))


def loveseat(b: Builder, rng: np.random.Generator) -> None:
    sofa(b, rng, rng.uniform(1.1, 1.5), rng.uniform(0.75, 0.95), n_seats=int(rng.integers(1, 3)))


def _front_module(b, rng, d, D, W, side, length, width, arm):
    """A seat module in front of one end (x > D/2): the sectional's return or the chaise's lounge."""
    z = side * (W / 2 - width / 2)
    x0, x1 = D / 2 - 0.01, D / 2 + length
    mid = (x0 + x1) / 2
    b.add(rounded_box([mid, (d["leg_h"] + d["base_top"]) / 2, z], [x1 - x0, d["base_top"] - d["leg_h"], width], d["rr"]),
          "module_base", d["mat"], "frame")
    _cushions(b, rng, x0, x1, z - width / 2, z + width / 2, d["base_top"], d["cush_t"], 1, d["mat"], "_module")
    _legs(b, rng, x0 + 0.05, x1, z - width / 2, z + width / 2, d["leg_h"], d["lm"], "_module")
    if arm:
        h = d["base_top"] + d["cush_t"] + rng.uniform(0.1, 0.25)
        zs = z + side * (width / 2 - 0.07)
        b.add(rounded_box([mid, (d["leg_h"] + h) / 2, zs], [x1 - x0, h - d["leg_h"], 0.14], 0.04), "module_arm",
              d["mat"], "frame")


def sectional(b: Builder, rng: np.random.Generator) -> None:
    """L-shaped sectional: a long sofa with a return along +x at one end."""
    W, D = rng.uniform(1.9, 2.7), rng.uniform(0.8, 1.0)
    side = int(rng.choice([-1, 1]))
    arms = ("drawn", "drawn") if rng.random() < 0.5 else (("none", "drawn") if side < 0 else ("drawn", "none"))
    d = sofa(b, rng, W, D, arms=arms)
    _front_module(b, rng, d, D, W, side, rng.uniform(0.6, 1.0), D * rng.uniform(0.9, 1.05), arm=True)


def chaise(b: Builder, rng: np.random.Generator) -> None:
    """Sofa with a chaise longue extension (a long cushion, no back) at one end."""
    W, D = rng.uniform(1.6, 2.4), rng.uniform(0.8, 1.0)
    d = sofa(b, rng, W, D)
    _front_module(b, rng, d, D, W, int(rng.choice([-1, 1])), rng.uniform(0.35, 0.7), rng.uniform(0.55, 0.8), arm=False)


def low_modern(b: Builder, rng: np.random.Generator) -> None:
    """Mid-century sofa: low back, slim arms, tall tapered legs."""
    sofa(b, rng, rng.uniform(1.3, 2.3), rng.uniform(0.7, 0.9), low=True)


def curved(b: Builder, rng: np.random.Generator) -> None:
    """Curved sofa: segments of seat and back along an arc around a centre in front (+x)."""
    Rc, D = rng.uniform(1.1, 2.0), rng.uniform(0.75, 0.95)
    n, half = int(rng.integers(4, 7)), rng.uniform(0.35, 0.7)         # segments, half-angle of the arc
    mat = rng.choice(["fabric", "leather"]).item()
    seat_h, back_h = rng.uniform(0.38, 0.45), rng.uniform(0.7, 0.9)
    leg_h, back_t = rng.uniform(0.02, 0.1), rng.uniform(0.1, 0.2)
    seg = 2 * Rc * np.sin(half / n) * 1.04
    for k, a in enumerate(np.linspace(-half, half, n + 1)[:-1] + half / n):
        Ry = rot_y(a)
        centre = np.array([Rc - Rc * np.cos(a), 0, Rc * np.sin(a)])    # on the arc, centre of curvature at +x
        at = lambda local: centre + Ry @ np.asarray(local, float)
        b.add(rounded_box(at([0, (leg_h + seat_h) / 2, 0]), [D, seat_h - leg_h, seg], 0.03, Ry), f"seat{k}", mat, "frame")
        b.add(rounded_box(at([-D / 2 + back_t / 2, (seat_h + back_h) / 2, 0]), [back_t, back_h - seat_h, seg], 0.04, Ry),
              f"back{k}", mat, "frame")
        b.add(rounded_box(at([0.02, seat_h + 0.03, 0]), [D - back_t, 0.06, seg * 0.97], 0.02, Ry), f"cushion{k}", mat, "cushions")
    for s in (-1, 1):
        a = s * half
        Ry = rot_y(a)
        centre = np.array([Rc - Rc * np.cos(a), 0, Rc * np.sin(a)])
        b.add(rounded_box(centre + Ry @ [0, (leg_h + seat_h + 0.2) / 2, 0], [D, seat_h + 0.2 - leg_h, 0.12], 0.04, Ry),
              f"arm{s:+d}", mat, "frame")


FAMILIES = {  # name: (family function, weight)
    "straight": (straight, 2.0),
    "loveseat": (loveseat, 1.0),
    "sectional": (sectional, 1.0),
    "chaise": (chaise, 0.8),
    "low_modern": (low_modern, 0.8),
    "curved": (curved, 0.4),
}
