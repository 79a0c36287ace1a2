"""The real psvh config (``conf/``) composed outside a Hydra app, as ``python -m psvh.run`` composes it: the
one way tools (bench, the net summary, the GPU check, tests) read config, never by merging YAML files by hand."""

from __future__ import annotations

from pathlib import Path

CONF_DIR = Path(__file__).resolve().parents[1] / "conf"


def compose_config(*overrides: str, output_root: str | Path | None = None):
    """The composed, unresolved config (an omegaconf ``DictConfig``) for ``overrides``.

    ``paths.output_dir`` interpolates ``${hydra:runtime.output_dir}``, which exists only inside a Hydra app, so it
    is set here, to ``<output root>/run``; ``output_root`` replaces ``paths.output_root`` (None keeps the
    configured one). Composing writes nothing.
    """
    from hydra import compose, initialize_config_dir

    import psvh  # noqa: F401  registers psvh's resolvers

    paths = ["paths.output_dir=${paths.output_root}/run"]
    if output_root is not None:
        paths.append(f"paths.output_root={Path(output_root)}")
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose("config", overrides=[*paths, *overrides])


def output_root() -> Path:
    """Where runs, stage checkpoints, sweeps and predictions go: the config's ``paths.output_root`` (the one
    setting; its default is ``$PSVH_OUTPUT_ROOT``, else ``outputs`` in the launch folder), for the CLIs that are
    not Hydra apps (``psvh.predict``, ``psvh.ablations``, ``psvh.run``'s pre-flight check)."""
    return Path(compose_config().paths.output_root)
