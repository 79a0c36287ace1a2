"""The occupancy threshold of each method chosen on the **val** split, then reported on test (issue #13): peers
report IoU at the threshold that suits their method (Pix2Vox: the best of 0.2–0.5), so a fixed 0.4 alone
compares methods at a threshold tuned for none of them. Choosing on val and reporting test keeps the test split
unseen by the choice; the paper's fixed 0.4 stays the default column beside it. IoU and F-score@1 % blocks have
the same layout, and each metric's threshold is chosen by its own val mean."""

from __future__ import annotations

from collections.abc import Mapping

PAPER_THRESHOLD = "0.4"


def choose_threshold(val_blocks: Mapping[str, Mapping]) -> str:
    """The threshold (a key of ``val_blocks``, e.g. ``"0.3"``) whose val ``mean`` (mean of the per-category means)
    is highest; ties go to the paper's 0.4, then to the lowest threshold. ``val_blocks``: ``{threshold:
    {"per_category", "mean", "sample_mean"}}`` as in metrics.json. Only val numbers are read."""
    scored = {t: b["mean"] for t, b in val_blocks.items() if b.get("mean") is not None}
    if not scored:
        raise ValueError("no val score (IoU or F-score) to choose a threshold from (empty val split?)")
    best = max(scored.values())
    tied = sorted(t for t, m in scored.items() if m == best)
    return PAPER_THRESHOLD if PAPER_THRESHOLD in tied else tied[0]


def val_chosen(val_blocks: Mapping[str, Mapping], test_blocks: Mapping[str, Mapping]) -> dict:
    """``{"threshold", "val_mean", "test": test_blocks[threshold]}``: the test block at the val-chosen threshold."""
    threshold = choose_threshold(val_blocks)
    return {"threshold": float(threshold), "val_mean": val_blocks[threshold]["mean"],
            "test": dict(test_blocks[threshold])}
