"""The generator version (``data.generate.version``): which appearance and shapes :mod:`psvh.data.generate`
produces. 1: flat colours under one light, the generator as it was before versions existed (the default; its
files, ``dataset.json``, cache folder name and stage keys are unchanged). 2: materials, textures, specular
highlights, three lights and smooth normals (:mod:`psvh.data.materials`), and the version-2 shapes of
``psvh.data.grammar`` where that package exists.

Light on purpose (no rendering imports): ``import psvh`` registers :func:`generator_tag` as the OmegaConf
resolver ``psvh_generator_tag`` that ``conf/data/synthetic.yaml`` puts into the cache folder's name.
"""

from __future__ import annotations

from omegaconf import OmegaConf

VERSIONS = (1, 2)
DEFAULT_VERSION = 1
# ``data.generate.shapes``: None = the version's own shapes; "v1" = version 1's shapes under version 2's
# appearance, so that the appearance and the shapes can be measured as separate levers (issue #14 item 6)
SHAPES = (None, "v1")


def check_version(version) -> int:
    """``version`` as an int of :data:`VERSIONS`, else a ValueError naming ``data.generate.version``."""
    ok = isinstance(version, (int, str)) and not isinstance(version, bool) and str(version).strip().isdigit()
    if not ok or int(version) not in VERSIONS:
        raise ValueError(f"data.generate.version must be one of {list(VERSIONS)}, got {version!r}")
    return int(version)


def check_shapes(shapes, version) -> str | None:
    """``data.generate.shapes`` checked against the version: None, or "v1" with version 2 (version 1 has only
    its own shapes); else a ValueError naming the field."""
    if shapes not in SHAPES:
        raise ValueError(f"data.generate.shapes must be null (the version's own) or 'v1', got {shapes!r}")
    if shapes is not None and check_version(version) == 1:
        raise ValueError("data.generate.shapes=v1 needs data.generate.version=2: version 1 has only its own shapes")
    return shapes


def generator_tag(version, shapes=None) -> str:
    """What the version adds to a generated tree's folder name: "" for 1 (names as before versions existed),
    "-v2" for 2: ``synthetic-v2-n100-seed0``, so a version-2 tree never reuses version 1's cache;
    "-v2-v1shapes" for version 2 on version 1's shapes."""
    v = check_version(version)
    tag = "" if v == 1 else f"-v{v}"
    return tag + ("-v1shapes" if check_shapes(shapes, v) == "v1" else "")


def register_resolvers() -> None:
    OmegaConf.register_new_resolver("psvh_generator_tag", generator_tag, replace=True)
