"""The model ``python -m psvh.predict`` uses without ``--ckpt``: each checkpoint's own stored config decides."""

from __future__ import annotations

import warnings
from pathlib import Path

from psvh.compose import output_root

NO_MODEL = "No trained model yet: run `make run` first to train one (or pass --ckpt PATH to a final.ckpt)."
FULL_MODEL = "full"      # the ablation name of the paper's model, as `make run` trains it
STAGES = ("finetune", "refine")  # searched in this order: the last stage of the full chain first


def stored_ablation(ckpt: Path) -> str:
    """The ablation name in the config stored inside ``ckpt`` (``psvh.config.ablation.name``).

    Raises :class:`psvh.model.CheckpointError` when the file cannot be read or stores no psvh config."""
    from psvh.model import CheckpointError, read_checkpoint

    stored = read_checkpoint(ckpt).get("psvh") or {}
    try:
        return str(stored["config"]["ablation"]["name"])
    except (KeyError, TypeError):
        raise CheckpointError(f"{ckpt}: no stored psvh config with an ablation name") from None


def default_checkpoint(root: Path | None = None) -> Path | None:
    """Newest ``final.ckpt`` of a finetune stage under ``root/stages`` whose stored config is the full model's,
    else the newest readable finetune one of any ablation; the same among refine stages when no finetune
    checkpoint can be read; None when there is none. A checkpoint that cannot be read is skipped with a warning
    naming it. ``root``: :func:`psvh.compose.output_root` (the config's ``paths.output_root``) when None."""
    from psvh.model import CheckpointError

    stages = (root or output_root()) / "stages"
    for stage in STAGES:
        found = sorted((p for p in stages.glob(f"{stage}-*/final.ckpt") if p.is_file()),
                       key=lambda p: p.stat().st_mtime, reverse=True)
        readable = []
        for ckpt in found:  # newest first: stop at the first full model, reading no more than needed
            try:
                ablation = stored_ablation(ckpt)
            except CheckpointError as exc:
                warnings.warn(f"skipping {ckpt}: {exc}", stacklevel=2)
                continue
            if ablation == FULL_MODEL:
                return ckpt
            readable.append(ckpt)
        if readable:
            return readable[0]
    return None
