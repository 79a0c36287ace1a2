"""Chair families: four-legged, cantilever (tube sled), swivel office chair, upholstered armchair, moulded
shell, stool.

Raw frame (:mod:`psvh.data.grammar.primitives`): metres-like units, floor at y = 0, seat about 0.45 high,
the open front at +x and the back at -x, width along z. Parts named ``seat`` and ``back*`` (tests read
them); legs, tubes and bars are 0.02–0.045 thick (1–3 voxels at 32³).
"""

from __future__ import annotations

import numpy as np

from psvh.data.grammar.primitives import Builder, ball, box, rod, rot_z, rounded_box, tube

LEG_MATERIALS = ("wood", "metal", "chrome", "plastic")
SEAT_MATERIALS = ("wood", "fabric", "leather", "plastic")


def _pick(rng, options):
    return options[int(rng.integers(len(options)))]


def _back(b: Builder, rng, x, y, W, Hb, tilt, t, mat, style=None, post=0.03):
    """A chair back rising from (x, y) at the rear, tilted back by ``tilt`` (radians), ``Hb`` tall."""
    R = rot_z(tilt)
    at = lambda local: np.array([x, y, 0.0]) + R @ np.asarray(local, float)
    style = style or _pick(rng, ("solid", "solid", "slats_v", "slats_h", "frame"))
    if style == "solid":
        b.add(rounded_box(at([0, Hb / 2, 0]), [t, Hb, W * rng.uniform(0.8, 1.0)], t * 0.45, R), "back", mat, "back")
        return
    for s in (-1, 1):
        b.add(box(at([0, Hb / 2, s * (W / 2 - post / 2)]), [post, Hb, post], R), f"back_post{s:+d}", mat, "back")
    rail = rng.uniform(0.04, 0.12)
    b.add(rounded_box(at([0, Hb - rail / 2, 0]), [t, rail, W], 0.01, R), "back_rail", mat, "back")
    if style == "slats_v":
        for k, z in enumerate(np.linspace(-W / 2, W / 2, int(rng.integers(3, 7)) + 2)[1:-1]):
            b.add(box(at([0, Hb / 2, z]), [t * 0.7, Hb - rail, rng.uniform(0.02, 0.04)], R), f"back_slat{k}", mat, "back")
    elif style == "slats_h":
        for k, yy in enumerate(np.linspace(0.05, Hb - rail, int(rng.integers(2, 4)) + 1)[:-1]):
            b.add(box(at([0, yy + 0.02, 0]), [t * 0.7, 0.035, W], R), f"back_slat{k}", mat, "back")


def four_leg(b: Builder, rng: np.random.Generator) -> None:
    W, D, H = rng.uniform(0.4, 0.6), rng.uniform(0.4, 0.56), rng.uniform(0.4, 0.5)
    t, leg = rng.uniform(0.03, 0.08), rng.uniform(0.022, 0.045)
    wood = _pick(rng, SEAT_MATERIALS)
    lm = wood if rng.random() < 0.5 else _pick(rng, LEG_MATERIALS)
    b.add(rounded_box([0, H - t / 2, 0], [D, t, W], rng.uniform(0.003, t / 2)), "seat", wood, "seat")
    splay, taper = rng.uniform(0, 0.06) * (rng.random() < 0.4), rng.uniform(0.5, 1.0)
    xs, zs = D / 2 - leg, W / 2 - leg
    for i, (sx, sz) in enumerate([(1, 1), (1, -1), (-1, 1), (-1, -1)]):
        top = np.array([sx * xs, H - t, sz * zs])
        b.add(rod(top + [sx * splay, -(H - t), sz * splay], top, leg / 2 * taper, n=8, radius1=leg / 2),
              f"leg{i}", lm, "legs")
    if rng.random() < 0.4:
        yb = rng.uniform(0.08, 0.2)
        for k, sz in enumerate((1, -1)):
            b.add(rod([xs, yb, sz * zs], [-xs, yb, sz * zs], leg * 0.35, n=6), f"stretcher{k}", lm, "legs")
    _back(b, rng, -D / 2 + 0.02, H, W, rng.uniform(0.3, 0.6), rng.uniform(0.0, 0.25), rng.uniform(0.025, 0.05), wood)
    if rng.random() < 0.3:
        ah = rng.uniform(0.18, 0.26)
        for s in (-1, 1):
            z = s * (W / 2 - 0.02)
            b.add(box([0, H + ah, z], [D * 0.9, 0.03, rng.uniform(0.03, 0.06)]), f"arm{s:+d}", wood, "arms")
            b.add(rod([D / 2 - 0.04, H - t, z], [D / 2 - 0.04, H + ah, z], 0.014, n=6), f"arm_post{s:+d}", lm, "arms")


def cantilever(b: Builder, rng: np.random.Generator) -> None:
    """Tube-sled chair: each side one bent tube from the floor runner up the front to the seat and back."""
    W, D, H = rng.uniform(0.42, 0.55), rng.uniform(0.42, 0.52), rng.uniform(0.42, 0.48)
    r = rng.uniform(0.011, 0.018)
    Hb, tilt = rng.uniform(0.32, 0.5), rng.uniform(0.05, 0.25)
    front = D / 2 + rng.uniform(-0.04, 0.04)
    for s in (-1, 1):
        z = s * W / 2
        path = [[-D / 2 + 0.02, r, z], [front, r, z], [front - rng.uniform(0.0, 0.05), H - 0.02, z],
                [-D / 2, H - 0.02, z], [-D / 2 - Hb * np.sin(tilt), H + Hb * np.cos(tilt), z]]
        b.add(tube(path, r), f"frame{s:+d}_", "chrome", "frame")
    mat = _pick(rng, ("leather", "fabric", "wood", "plastic"))
    t = rng.uniform(0.02, 0.05)
    b.add(rounded_box([0, H - 0.02 + t / 2, 0], [D * 0.95, t, W - 2 * r], t / 3), "seat", mat, "seat")
    R = rot_z(tilt)
    c = np.array([-D / 2, H, 0]) + R @ [0.01, Hb * 0.6, 0]
    b.add(rounded_box(c, [t, Hb * rng.uniform(0.45, 0.75), W - 2 * r], t / 3, R), "back", mat, "seat")


def swivel(b: Builder, rng: np.random.Generator) -> None:
    """Office chair: five-star base with casters, gas column, seat, back on a spine, optional arms."""
    H, W, D = rng.uniform(0.42, 0.52), rng.uniform(0.44, 0.56), rng.uniform(0.42, 0.52)
    arm_r, n = rng.uniform(0.25, 0.33), int(rng.choice([5, 5, 4]))
    a0 = rng.uniform(0, 2 * np.pi)
    for k in range(n):
        a = a0 + 2 * np.pi * k / n
        tip = np.array([arm_r * np.cos(a), 0.05, arm_r * np.sin(a)])
        b.add(rod([0, 0.08, 0], tip, 0.018, n=6, radius1=0.012), f"star{k}", "plastic", "base")
        b.add(ball(tip - [0, 0.027, 0], 0.026), f"caster{k}", "rubber", "base")
    b.add(rod([0, 0.06, 0], [0, H - 0.06, 0], rng.uniform(0.02, 0.03), n=10), "column", "chrome", "base")
    t = rng.uniform(0.05, 0.09)
    mat = _pick(rng, ("fabric", "leather", "plastic"))
    b.add(rounded_box([0, H - t / 2, 0], [D, t, W], t * 0.45), "seat", mat, "seat")
    Hb, tilt = rng.uniform(0.35, 0.7), rng.uniform(0.05, 0.25)
    b.add(box([-D / 2 - 0.01, H, 0], [0.03, 0.06, 0.06]), "spine", "plastic", "base")
    R = rot_z(tilt)
    c = np.array([-D / 2 - 0.02, H + 0.05, 0]) + R @ [0, Hb / 2, 0]
    b.add(rounded_box(c, [rng.uniform(0.04, 0.08), Hb, W * rng.uniform(0.8, 1.0)], 0.03, R), "back", mat, "seat")
    if rng.random() < 0.6:
        ah = rng.uniform(0.16, 0.24)
        for s in (-1, 1):
            z = s * (W / 2 + 0.01)
            b.add(tube([[0.05, H - t, z], [0.05, H + ah, z], [-D / 2 + 0.05, H + ah, z]], 0.014), f"arm{s:+d}_", "plastic", "arms")
            b.add(box([0.0, H + ah + 0.01, z], [D * 0.45, 0.025, 0.05]), f"armpad{s:+d}", "plastic", "arms")


def armchair(b: Builder, rng: np.random.Generator) -> None:
    """Upholstered club chair: a sofa with one seat."""
    W, D = rng.uniform(0.65, 0.95), rng.uniform(0.65, 0.9)
    leg_h, seat_h = rng.uniform(0.03, 0.15), rng.uniform(0.38, 0.46)
    arm_w, arm_h = rng.uniform(0.08, 0.2), seat_h + rng.uniform(0.12, 0.25)
    back_t, back_h = rng.uniform(0.1, 0.22), rng.uniform(0.7, 1.0)
    mat = _pick(rng, ("fabric", "leather"))
    rr = rng.uniform(0.01, 0.06)
    b.add(rounded_box([0, (leg_h + seat_h - 0.1) / 2, 0], [D, seat_h - 0.1 - leg_h, W], rr), "base", mat, "body")
    b.add(rounded_box([0.02, seat_h - 0.05, 0], [D - back_t, 0.1, W - 2 * arm_w], rr), "seat", mat, "cushions")
    tilt = rng.uniform(0, 0.2)
    R, lift = rot_z(tilt), back_t / 2 * np.sin(tilt)      # lift: the tilted back's rear corner stays up
    b.add(rounded_box(np.array([-D / 2 + back_t / 2, leg_h + lift, 0]) + R @ [0, (back_h - leg_h - lift) / 2, 0],
                      [back_t, back_h - leg_h - lift, W], rr * 2, R), "back", mat, "body")
    for s in (-1, 1):
        b.add(rounded_box([0, (leg_h + arm_h) / 2, s * (W - arm_w) / 2], [D, arm_h - leg_h, arm_w], min(rr * 3, arm_w / 2)),
              f"arm{s:+d}", mat, "body")
    lm = _pick(rng, ("wood", "metal"))
    for i, (sx, sz) in enumerate([(1, 1), (1, -1), (-1, 1), (-1, -1)]):
        x, z = sx * (D / 2 - 0.04), sz * (W / 2 - 0.04)
        b.add(rod([x, 0, z], [x, leg_h + 0.02, z], 0.02, n=8, radius1=0.025), f"leg{i}", lm, "legs")


def shell(b: Builder, rng: np.random.Generator) -> None:
    """Moulded shell seat curving up into the back, on four thin legs or a tulip pedestal."""
    H, W = rng.uniform(0.4, 0.48), rng.uniform(0.42, 0.56)
    D, Hb = rng.uniform(0.38, 0.48), rng.uniform(0.3, 0.45)
    t = rng.uniform(0.02, 0.035)
    bend = rng.uniform(0.06, 0.14)                       # radius of the seat-to-back curve
    mat = _pick(rng, ("plastic", "plastic", "wood", "fabric"))
    pts = [np.array([D / 2, H + rng.uniform(0.0, 0.03)]), np.array([-D / 2 + bend, H])]
    for a in np.linspace(0, np.pi / 2, 4)[1:]:
        pts.append(np.array([-D / 2 + bend - bend * np.sin(a), H + bend - bend * np.cos(a)]))
    pts.append(pts[-1] + [-Hb * rng.uniform(0.1, 0.3), Hb])
    wide = rng.uniform(0.85, 1.1)
    for k, (p, q) in enumerate(zip(pts[:-1], pts[1:])):
        d = q - p
        ang = np.arctan2(d[1], d[0])
        w = W * (1 if k < 2 else wide)
        b.add(rounded_box([(p[0] + q[0]) / 2, (p[1] + q[1]) / 2, 0], [np.linalg.norm(d) + t, t, w], t * 0.45, rot_z(ang)),
              "seat" if k == 0 else f"back{k}", mat, "shell")
    if rng.random() < 0.55:
        lm = _pick(rng, ("wood", "metal", "chrome"))
        for i, (sx, sz) in enumerate([(1, 1), (1, -1), (-1, 1), (-1, -1)]):
            top = np.array([sx * D * 0.3, H, sz * W * 0.3])
            b.add(rod(top + [sx * 0.05, -H, sz * 0.05], top, 0.011, n=6, radius1=0.016), f"leg{i}", lm, "legs")
    else:
        b.add(rod([0, 0.02, 0], [0, H, 0], rng.uniform(0.025, 0.04), n=10, radius1=0.06), "leg_column", "plastic", "legs")
        b.add(rod([0, 0, 0], [0, 0.025, 0], rng.uniform(0.2, 0.26), n=16, radius1=0.17), "leg_base", "plastic", "legs")


def stool(b: Builder, rng: np.random.Generator) -> None:
    """Backless stool: round or square seat on 3–4 splayed legs, maybe a foot ring; tall or low."""
    H = rng.uniform(0.45, 0.8)
    R_ = rng.uniform(0.16, 0.23)
    t = rng.uniform(0.03, 0.06)
    mat = _pick(rng, ("wood", "leather", "plastic", "metal"))
    if rng.random() < 0.6:
        b.add(rod([0, H - t, 0], [0, H, 0], R_, n=16), "seat", mat, "seat")
    else:
        b.add(rounded_box([0, H - t / 2, 0], [2 * R_, t, 2 * R_], 0.01), "seat", mat, "seat")
    n = int(rng.choice([3, 4, 4]))
    lm, spread = _pick(rng, LEG_MATERIALS), rng.uniform(1.0, 1.4)
    a0 = np.pi / 4 if n == 4 else 0.0
    feet = []
    for k in range(n):
        a = a0 + 2 * np.pi * k / n
        top = np.array([0.7 * R_ * np.cos(a), H - t, 0.7 * R_ * np.sin(a)])
        foot = np.array([spread * 0.8 * R_ * np.cos(a), 0, spread * 0.8 * R_ * np.sin(a)])
        b.add(rod(foot, top, 0.013, n=6, radius1=0.018), f"leg{k}", lm, "legs")
        feet.append((foot, top))
    if H > 0.6 and rng.random() < 0.7:
        f = 0.35
        ring = [foot + (top - foot) * f for foot, top in feet]
        for k in range(n):
            b.add(rod(ring[k], ring[(k + 1) % n], 0.01, n=6), f"footrest{k}", lm, "legs")


FAMILIES = {  # name: (family function, weight)
    "four_leg": (four_leg, 3.0),
    "cantilever": (cantilever, 0.7),
    "swivel": (swivel, 1.2),
    "armchair": (armchair, 1.0),
    "shell": (shell, 0.8),
    "stool": (stool, 0.4),
}
