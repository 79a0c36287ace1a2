"""Version-2 procedural shapes: a grammar of *families* per category (issue #14 item 2).

Frame, as version 1 (:mod:`psvh.data.shapes`, SPEC §6): +y up, every category faces **+x** (car and airplane
noses, the open side of chairs and couches), widths and wing spans along z; every shape is centred (bounding
box centre 0) and scaled to bounding-box diagonal 1 by :func:`psvh.data.voxelize.normalize_parts`.

Layout:

* :mod:`.primitives` — convex watertight blocks (lofts of cross-sections, tapered swept wings, tubes along
  polylines, rounded boxes, wheels) and :class:`~.primitives.Builder`, which collects parts with a name, a
  material and a colour group, and normalises.
* :mod:`.car`, :mod:`.airplane`, :mod:`.chair`, :mod:`.couch` — one module per category; each *family* is a
  function ``family(b: Builder, rng: numpy.random.Generator) -> None`` that draws its continuous parameters
  from ``rng`` and adds parts to ``b``; the module's ``FAMILIES`` dict maps family name -> (function, weight).
* :data:`FAMILIES` below gathers them per category; :func:`generate_shape_v2` picks a family by weight and
  builds it.

**Adding a family**: write one function in the category's module (raw units, the frame above; thin parts
such as legs, wings and tubes 0.02–0.045 raw units wide, i.e. 1–3 voxels at 32³), give every part a
material from paint, metal, chrome, wood, fabric, leather, plastic, rubber, glass, and add one line
``"name": (function, weight)`` to that module's ``FAMILIES``. ``tests/data/test_grammar.py`` then checks it
(watertight, normalised, orientation, determinism) with no further change.
"""

from __future__ import annotations

import numpy as np

from psvh.data.grammar import airplane, car, chair, couch
from psvh.data.grammar.primitives import Builder
from psvh.data.materials import MATERIALS  # noqa: F401  the names a part may carry (Shape.materials)
from psvh.data.shapes import CATEGORIES, SYNSET_TO_NAME, Shape

FAMILIES = {
    "airplane": airplane.FAMILIES,
    "car": car.FAMILIES,
    "chair": chair.FAMILIES,
    "couch": couch.FAMILIES,
}
"""category name -> {family name: (family function, weight)}."""



def category_name(synset: str) -> str:
    """Category name of a synset id ("02958343") or name ("car"); ValueError for others."""
    name = SYNSET_TO_NAME.get(synset, synset)
    if name not in FAMILIES:
        raise ValueError(f"unknown category {synset!r}; expected one of {sorted(CATEGORIES)} "
                         f"or synsets {sorted(CATEGORIES.values())}")
    return name


def choose_family(name: str, rng: np.random.Generator) -> str:
    """A family of category ``name`` drawn by the registry weights (one draw from ``rng``)."""
    fams = FAMILIES[name]
    w = np.array([weight for _, weight in fams.values()], float)
    return list(fams)[int(rng.choice(len(fams), p=w / w.sum()))]


def generate_shape_v2(synset: str, rng: np.random.Generator, family: str | None = None) -> Shape:
    """One normalised version-2 object of category ``synset`` (synset id or name).

    The family is drawn from ``rng`` by weight unless ``family`` names one. Deterministic given the state of
    ``rng``. Returns a :class:`~psvh.data.shapes.Shape` with ``materials`` and ``groups`` per part and a
    neutral grey ``colors`` (palettes are drawn from materials and groups downstream).
    """
    name = category_name(synset)
    if family is None:
        family = choose_family(name, rng)
    elif family not in FAMILIES[name]:
        raise ValueError(f"unknown {name} family {family!r}; expected one of {sorted(FAMILIES[name])}")
    b = Builder()
    FAMILIES[name][family][0](b, rng)
    return b.build()
