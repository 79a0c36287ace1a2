"""The sweep's figures, from the full model's ``per_sample.csv``: Fig. 5 (per-image IoU before vs after
refinement, ``iou_before_after.png``) and Fig. 8 (IoU gain vs rotation error, silhouette IoU and azimuth,
``gain_vs_pose.png``)."""

from __future__ import annotations

import csv
from pathlib import Path


def figures(sweep_dir: Path, results: dict[str, dict]) -> None:
    """Fig. 5 (per-image IoU before vs after refinement) and Fig. 8 (gain vs pose error, silhouette IoU,
    azimuth) from the full model's per_sample.csv."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    path = Path(results["full"]["run_dir"]) / "per_sample.csv"
    if not path.is_file():
        return
    rows = list(csv.DictReader(path.open()))
    get = lambda k: np.array([float(r[k]) for r in rows])  # noqa: E731
    before, after, cat = get("iou_before"), get("iou_after"), get("category").astype(int)
    names = results["full"]["protocol"]["categories"]
    fig, axes = plt.subplots(1, len(names), figsize=(4 * len(names), 4), squeeze=False)
    for i, name in enumerate(names):
        ax, sel = axes[0, i], cat == i
        ax.scatter(before[sel], after[sel], s=4, alpha=0.5)
        ax.plot([0, 1], [0, 1], "k--", lw=0.8)
        ax.set(title=f"{name}: {np.mean(after[sel] > before[sel]) * 100:.0f}% improved", xlabel="IoU before",
               ylabel="IoU after", xlim=(0, 1), ylim=(0, 1))
    fig.tight_layout()
    fig.savefig(sweep_dir / "iou_before_after.png", dpi=110)
    plt.close(fig)
    gain = after - before
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    for ax, key, label in zip(axes, ("rotation_error_deg", "silhouette_iou", "azimuth_deg"),
                              ("rotation error (°)", "silhouette IoU", "azimuth (°)")):
        x = get(key)
        ax.scatter(x, gain, s=4, alpha=0.4)
        edges = np.quantile(x, np.linspace(0, 1, 9))
        centers = 0.5 * (edges[1:] + edges[:-1])
        means = [gain[(x >= a) & (x <= b)].mean() if np.any((x >= a) & (x <= b)) else np.nan
                 for a, b in zip(edges[:-1], edges[1:])]
        ax.plot(centers, means, "r-o", ms=3, label="binned mean")
        ax.axhline(0, color="k", lw=0.8)
        ax.set(xlabel=label, ylabel="IoU gain from refinement")
        ax.legend()
    fig.tight_layout()
    fig.savefig(sweep_dir / "gain_vs_pose.png", dpi=110)
    plt.close(fig)
