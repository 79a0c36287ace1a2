"""psvh.evaluation.evaluator: the F-score blocks of Evaluator.results (metrics.json's ``test``) are those of
fscore_per_sample computed directly, with the IoU blocks' layout; validation skips F-score; it can be off."""

from __future__ import annotations

import torch

from psvh.evaluation.evaluator import Evaluator
from psvh.evaluation.fscore import fscore_per_sample

CATS = ["car", "chair", "couch"]
THRESHOLDS = (0.3, 0.5)


def batch_and_probs(seed: int = 0, B: int = 5, D: int = 8) -> tuple[dict, dict]:
    """Blobby GT grids and noisy V / V⁺ probabilities; categories 0, 1, 0, 1, 0 (couch has no sample)."""
    g = torch.Generator().manual_seed(seed)
    base = torch.rand(B, 1, D, D, D, generator=g)
    voxels = (base > 0.55).float()
    coarse = ((base + 0.5 * torch.rand(B, 1, D, D, D, generator=g)) / 1.5).clamp(0, 1)
    refined = ((2 * base + 0.3 * torch.rand(B, 1, D, D, D, generator=g)) / 2.3).clamp(0, 1)
    batch = {"voxels": voxels, "silhouette": (torch.rand(B, 1, 16, 16, generator=g) > 0.5).float(),
             "pose": torch.rand(B, 6, generator=g), "K": torch.eye(3).expand(B, 3, 3) * 100,
             "category": torch.tensor([0, 1, 0, 1, 0])}
    probs = {"coarse": coarse, "refined": refined, "silhouette": torch.rand(B, 1, 16, 16, generator=g),
             "pose": torch.rand(B, 6, generator=g)}
    return probs, batch


def expected_blocks(probs: torch.Tensor, target: torch.Tensor, category: torch.Tensor) -> dict:
    """The blocks by hand from per-sample scores: per-category means, their mean, the per-sample mean."""
    f = fscore_per_sample(probs, target, THRESHOLDS)
    out = {}
    for j, t in enumerate(THRESHOLDS):
        per_category = {c: round(float(f[category == k, j].mean()), 4) if (category == k).any() else None
                        for k, c in enumerate(CATS)}
        means = [f[category == k, j].mean() for k in range(len(CATS)) if (category == k).any()]
        out[f"{t:.1f}"] = {"per_category": per_category, "mean": round(float(sum(means) / len(means)), 4),
                           "sample_mean": round(float(f[:, j].mean()), 4)}
    return out


def test_fscore_blocks_match_fscore_per_sample():
    probs, batch = batch_and_probs()
    evaluator = Evaluator(CATS, THRESHOLDS)
    evaluator.update({k: v[:2] for k, v in probs.items()}, {k: v[:2] for k, v in batch.items()})  # two batches
    evaluator.update({k: v[2:] for k, v in probs.items()}, {k: v[2:] for k, v in batch.items()})
    results = evaluator.results()
    cat = batch["category"]
    assert results["fscore_after"] == expected_blocks(probs["refined"], batch["voxels"], cat)
    assert "fscore_before" not in results                # a refined model: its output V⁺ only
    only_v = Evaluator(CATS, THRESHOLDS)                  # a coarse checkpoint: V is the output
    only_v.update({k: v for k, v in probs.items() if k != "refined"}, batch)
    v_results = only_v.results()
    assert v_results["fscore_before"] == expected_blocks(probs["coarse"], batch["voxels"], cat)
    assert v_results["fscore_before"] != results["fscore_after"]
    for name, r in (("fscore_before", v_results), ("fscore_after", results)):  # the IoU blocks' layout
        assert set(r[name]) == set(r["iou_before"]) == {"0.3", "0.5"}
        assert all(set(b) == {"per_category", "mean", "sample_mean"} for b in r[name].values())


def test_iou_blocks_do_not_change_with_fscore_and_validation_skips_it():
    probs, batch = batch_and_probs(seed=1)
    with_f, without = Evaluator(CATS, THRESHOLDS), Evaluator(CATS, THRESHOLDS, fscore=False)
    with_f.update(probs, batch)
    without.update(probs, batch)
    a, b = with_f.results(), without.results()
    assert {k: v for k, v in a.items() if not k.startswith("fscore")} == b
    assert "fscore_before" not in b and "fscore_after" not in b
    validating = Evaluator(CATS, THRESHOLDS)
    validating.update(probs, batch, fscore=False)                         # what validation_step asks for
    assert validating.results() == b and validating.fscore_refined.update_count == 0
    only_v = Evaluator(CATS, THRESHOLDS)                                  # a coarse checkpoint: V only
    only_v.update({k: v for k, v in probs.items() if k != "refined"}, batch)
    assert "fscore_before" in only_v.results() and "fscore_after" not in only_v.results()


def test_per_sample_rows_carry_the_fscore_at_0_4_of_the_model_output():
    probs, batch = batch_and_probs()
    batch = {**batch, "model_index": torch.arange(5), "view": torch.zeros(5, dtype=torch.long)}
    thresholds = (0.3, 0.4)
    for keys, output in ((("coarse", "refined", "silhouette", "pose"), "refined"),
                         (("coarse", "silhouette", "pose"), "coarse")):   # refined model: V⁺; coarse: V
        given = {k: probs[k] for k in keys}
        evaluator = Evaluator(CATS, thresholds)
        evaluator.update(given, batch)
        rows = evaluator.per_sample(given, batch)
        expected = fscore_per_sample(probs[output], batch["voxels"], thresholds)[:, 1].float()
        torch.testing.assert_close(rows["fscore"], expected)
        evaluator.update(given, batch, fscore=False)             # a batch not scored: NaN, never the last one's
        assert torch.isnan(evaluator.per_sample(given, batch)["fscore"]).all()
    off = Evaluator(CATS, thresholds, fscore=False)
    off.update(probs, batch)
    assert torch.isnan(off.per_sample(probs, batch)["fscore"]).all()
