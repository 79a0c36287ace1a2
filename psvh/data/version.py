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


def check_version(version) -> int:
    """``version`` as an int of :data:`VERSIONS`, else a ValueError naming ``data.generate.version``."""
    ok = isinstance(version, (int, str)) and not isinstance(version, bool) and str(version).strip().isdigit()
    if not ok or int(version) not in VERSIONS:
        raise ValueError(f"data.generate.version must be one of {list(VERSIONS)}, got {version!r}")
    return int(version)


def generator_tag(version) -> str:
    """What the version adds to a generated tree's folder name: "" for 1 (names as before versions existed),
    "-v2" for 2: ``synthetic-v2-n100-seed0``, so a version-2 tree never reuses version 1's cache."""
    v = check_version(version)
    return "" if v == 1 else f"-v{v}"


def register_resolvers() -> None:
    OmegaConf.register_new_resolver("psvh_generator_tag", generator_tag, replace=True)
