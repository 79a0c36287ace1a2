"""The real psvh config (``conf/``) composed outside a Hydra app, as ``python -m psvh.run`` composes it: the
one way tools (bench, the net summary, the GPU check, tests) read config, never by merging YAML files by hand."""

from __future__ import annotations

import tempfile
from pathlib import Path

CONF_DIR = Path(__file__).resolve().parents[1] / "conf"


def compose_config(*overrides: str, output_root: str | Path | None = None):
    """The composed, unresolved config (an omegaconf ``DictConfig``) for ``overrides``.

    ``paths.output_dir`` interpolates ``${hydra:runtime.output_dir}``, which exists only inside a Hydra app, so it
    is set here (under ``output_root``, a temporary folder when None).
    """
    from hydra import compose, initialize_config_dir

    import psvh  # noqa: F401  registers psvh's resolvers

    root = Path(output_root) if output_root is not None else Path(tempfile.gettempdir()) / "psvh-compose"
    paths = [f"paths.output_root={root}", f"paths.output_dir={root / 'run'}"]
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose("config", overrides=[*paths, *overrides])
