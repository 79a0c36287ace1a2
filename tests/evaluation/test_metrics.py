"""Tests of psvh.evaluation.metrics: hand cases, naive loop references, accumulation and a 2-process DDP sync.

Run as a script (``python test_metrics.py PORT``) this file is the DDP check itself: it starts 2 gloo workers;
``test_ddp_sync_equals_single_process`` runs it in a subprocess, so that the spawned workers can import it.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from psvh.evaluation import PoseError, SilhouetteIoU, VoxelIoU, per_sample_iou, per_sample_voxel_iou
from psvh.geometry import euler_to_matrix, intrinsics_matrix

NAN = float("nan")
VOXEL_KEYS = {"per_category", "count", "mean", "sample_mean", "thresholds"}
SILHOUETTE_KEYS = {"per_category", "count", "mean", "sample_mean", "threshold"}
POSE_KEYS = {
    "rotation_category_mean_deg", "rotation_sample_mean_deg", "rotation_median_deg",
    "translation_category_mean_pct", "translation_sample_mean_pct", "translation_median_pct",
    "rotation_mean_deg_per_category", "rotation_median_deg_per_category",
    "translation_mean_pct_per_category", "translation_median_pct_per_category", "count",
}


# ------------------------------------------------------------------------------------ naive references
def naive_iou(probs: np.ndarray, target: np.ndarray, threshold: float) -> np.ndarray:
    """Loop over samples; (B, ...) → (B,)."""
    out = []
    for p, g in zip(probs, target):
        pred, gt = p >= threshold, g.astype(bool)
        union = np.logical_or(pred, gt).sum()
        out.append(1.0 if union == 0 else np.logical_and(pred, gt).sum() / union)
    return np.array(out)


def naive_category_means(values: np.ndarray, category: np.ndarray, num_categories: int) -> np.ndarray:
    return np.array([values[category == c].mean(0) if (category == c).any() else values[:1].mean(0) * NAN
                     for c in range(num_categories)])


def random_voxels(n: int, seed: int, size: int = 6) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    probs = torch.rand(n, 1, size, size, size, generator=g)
    target = (torch.rand(n, 1, size, size, size, generator=g) < 0.4).float()
    category = torch.randint(0, 3, (n,), generator=g)
    return probs, target, category


def random_poses(n: int, seed: int, num_categories: int = 3):
    g = torch.Generator().manual_seed(seed)
    angles = torch.rand(n, 3, generator=g)
    trans = torch.stack([torch.randn(n, generator=g) * 5, torch.randn(n, generator=g) * 5,
                         2 + torch.rand(n, generator=g)], -1)
    gt = torch.cat([angles, trans], -1)
    pred = gt + torch.randn(n, 6, generator=g) * torch.tensor([0.02, 0.02, 0.02, 2.0, 2.0, 0.05])
    K = intrinsics_matrix(torch.full((n,), 150.0), 128)
    category = torch.randint(0, num_categories, (n,), generator=g)
    return pred, gt, K, category


def pose_with(theta=(0.3, 0.95, 0.5), t=(0.0, 0.0, 2.0)) -> torch.Tensor:
    return torch.tensor([[*theta, *t]], dtype=torch.float64)


def assert_dict_close(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        torch.testing.assert_close(a[key], b[key], equal_nan=True, msg=lambda m, k=key: f"{k}: {m}")


# ------------------------------------------------------------------------------------------------- IoU
def test_iou_hand_case_2x2x2():
    probs = torch.tensor([0.9, 0.1, 0.5, 0.39, 0.4, 0.0, 0.0, 0.7]).reshape(1, 1, 2, 2, 2)
    target = torch.tensor([1, 1, 0, 0, 1, 0, 0, 0.0]).reshape(1, 1, 2, 2, 2)
    # t=0.2/0.3: pred {0,2,3,4,7} → ∩ {0,4} = 2, ∪ = 6; t=0.4: pred {0,2,4,7} → 2/5; t=0.5: pred {0,2,7} → 1/5
    iou = per_sample_iou(probs, target, [0.2, 0.3, 0.4, 0.5])
    torch.testing.assert_close(iou, torch.tensor([[1 / 3, 1 / 3, 2 / 5, 1 / 5]]))
    torch.testing.assert_close(per_sample_voxel_iou(probs, target), torch.tensor([2 / 5]))
    torch.testing.assert_close(per_sample_voxel_iou(probs[:, 0], target[:, 0], 0.5), torch.tensor([1 / 5]))


def test_iou_empty_cases():
    zeros, ones = torch.zeros(1, 2, 2, 2), torch.ones(1, 2, 2, 2)
    probs = torch.cat([zeros, zeros, ones, ones * 0.3])
    target = torch.cat([zeros, ones, zeros, ones])
    # empty/empty = 1; empty pred, full gt = 0; full pred, empty gt = 0; 0.3 < 0.4 → empty pred = 0
    torch.testing.assert_close(per_sample_voxel_iou(probs, target), torch.tensor([1.0, 0.0, 0.0, 0.0]))


@pytest.mark.parametrize("dtype", [torch.float16, torch.float32, torch.float64])
def test_iou_threshold_boundary_is_inclusive(dtype):
    target = torch.ones(2, 1, 1, 1, 1)
    probs = torch.tensor([0.4, 0.4], dtype=dtype)
    probs[1] = torch.nextafter(probs[1], torch.tensor(0.0, dtype=dtype))
    iou = per_sample_voxel_iou(probs.reshape(2, 1, 1, 1, 1), target, 0.4)
    torch.testing.assert_close(iou, torch.tensor([1.0, 0.0]))


def test_iou_matches_naive_loop():
    probs, target, _ = random_voxels(9, seed=0)
    for t in (0.2, 0.4, 0.5):
        expected = torch.from_numpy(naive_iou(probs.numpy(), target.numpy(), t)).float()
        torch.testing.assert_close(per_sample_voxel_iou(probs, target, t), expected)
    # bool targets count as {0, 1}
    torch.testing.assert_close(per_sample_voxel_iou(probs, target.bool()), per_sample_voxel_iou(probs, target))


def _voxels_with_iou(k_on: list[int]) -> tuple[torch.Tensor, torch.Tensor]:
    """2×2×2 samples with a full GT and k voxels predicted on: IoU = k/8."""
    probs = torch.zeros(len(k_on), 8)
    for i, k in enumerate(k_on):
        probs[i, :k] = 1.0
    return probs.reshape(-1, 1, 2, 2, 2), torch.ones(len(k_on), 1, 2, 2, 2)


def test_voxel_iou_mean_is_over_categories_not_samples():
    probs, target = _voxels_with_iou([8, 4, 0, 2])            # IoU 1, 0.5, 0 (cat 0); 0.25 (cat 1)
    metric = VoxelIoU(num_categories=3, thresholds=(0.4, 0.5))
    metric.update(probs, target, torch.tensor([0, 0, 0, 1]))
    out = metric.compute()
    assert set(out) == VOXEL_KEYS
    assert out["per_category"].shape == (3, 2)
    torch.testing.assert_close(out["per_category"][:2], torch.tensor([[0.5, 0.5], [0.25, 0.25]]))
    assert torch.isnan(out["per_category"][2]).all()           # absent category: NaN ...
    torch.testing.assert_close(out["mean"], torch.tensor([0.375, 0.375]))  # ... not in the mean
    torch.testing.assert_close(out["sample_mean"], torch.tensor([0.4375, 0.4375]))  # (1 + 0.5 + 0 + 0.25) / 4
    torch.testing.assert_close(out["count"], torch.tensor([3, 1, 0]))
    torch.testing.assert_close(out["thresholds"], torch.tensor([0.4, 0.5]))


def test_voxel_iou_matches_naive_reference():
    probs, target, category = random_voxels(20, seed=1)
    thresholds = (0.2, 0.3, 0.4, 0.5)
    metric = VoxelIoU(3, thresholds)
    metric.update(probs, target, category)
    out = metric.compute()
    per_sample = np.stack([naive_iou(probs.numpy(), target.numpy(), t) for t in thresholds], -1)
    expected = naive_category_means(per_sample, category.numpy(), 3)
    torch.testing.assert_close(out["per_category"], torch.from_numpy(expected).float())
    torch.testing.assert_close(out["mean"], torch.from_numpy(expected.mean(0)).float())
    torch.testing.assert_close(out["sample_mean"], torch.from_numpy(per_sample.mean(0)).float())


def test_voxel_iou_accumulates_across_updates():
    probs, target, category = random_voxels(13, seed=2)
    whole, parts = VoxelIoU(4), VoxelIoU(4)
    whole.update(probs, target, category)
    for sl in (slice(0, 5), slice(5, 6), slice(6, 13)):
        parts.update(probs[sl, 0], target[sl, 0], category[sl])   # also the (B, D, D, D) layout
    assert_dict_close(parts.compute(), whole.compute())
    assert torch.isnan(whole.compute()["per_category"][3]).all()


def test_silhouette_iou_per_category_and_layout():
    target = torch.zeros(3, 1, 4, 4)
    target[:, :, :2] = 1                                        # top half: 8 pixels
    probs = torch.zeros(3, 1, 4, 4)
    probs[0, :, :2] = 0.5                                       # exact: IoU 1 (0.5 ≥ 0.5)
    probs[1, :, :1] = 0.9                                       # 4 of 8: IoU 0.5
    probs[2, :, 1:3] = 0.7                                      # ∩ 4, ∪ 12: IoU 1/3
    metric = SilhouetteIoU(num_categories=3, threshold=0.5)
    metric.update(probs[:2], target[:2], torch.tensor([0, 0]))
    metric.update(probs[2:, 0], target[2:, 0], torch.tensor([2]))
    out = metric.compute()
    assert set(out) == SILHOUETTE_KEYS
    torch.testing.assert_close(out["per_category"], torch.tensor([0.75, NAN, 1 / 3]), equal_nan=True)
    torch.testing.assert_close(out["mean"], torch.tensor((0.75 + 1 / 3) / 2))
    torch.testing.assert_close(out["sample_mean"], torch.tensor((1 + 0.5 + 1 / 3) / 3))
    torch.testing.assert_close(out["count"], torch.tensor([2, 0, 1]))
    assert out["mean"].shape == () and float(out["threshold"]) == 0.5


def test_iou_input_checks():
    metric = VoxelIoU(2)
    probs, target = torch.rand(2, 1, 3, 3, 3), torch.ones(2, 1, 3, 3, 3)
    with pytest.raises(ValueError, match=r"shape \(B, 1, D, D, D\) or \(B, D, D, D\), got \(2, 3, 3\)"):
        metric.update(probs[:, 0, 0], target[:, 0, 0], torch.tensor([0, 1]))
    with pytest.raises(ValueError, match=r"shape \(B, 1, D, D, D\) or \(B, D, D, D\), got \(2, 2, 3, 3, 3\)"):
        metric.update(probs.expand(2, 2, 3, 3, 3), target.expand(2, 2, 3, 3, 3), torch.tensor([0, 1]))
    with pytest.raises(ValueError, match=r"target must have the shape of probs \(2, 1, 3, 3, 3\), got"):
        metric.update(probs, target[:1], torch.tensor([0, 1]))
    with pytest.raises(ValueError, match=r"category must have shape \(2,\), got \(3,\)"):
        metric.update(probs, target, torch.tensor([0, 1, 1]))
    with pytest.raises(TypeError, match="category must be an integer tensor"):
        metric.update(probs, target, torch.tensor([0.0, 1.0]))
    with pytest.raises(ValueError, match=r"category values must lie in \[0, 2\), got min 0 and max 2"):
        metric.update(probs, target, torch.tensor([0, 2]))
    with pytest.raises(ValueError, match=r"probs must lie in \[0, 1\], got min"):
        metric.update(probs + 1, target, torch.tensor([0, 1]))
    with pytest.raises(ValueError, match="target must be binary"):
        metric.update(probs, target * 0.5, torch.tensor([0, 1]))
    with pytest.raises(TypeError, match="probs must be a floating tensor"):
        per_sample_iou(target.long(), target, [0.4])
    with pytest.raises(TypeError, match="probs must be a floating tensor, got torch.int64"):
        metric.update(target.long(), target, torch.tensor([0, 1]))
    with pytest.raises(ValueError, match=r"shape \(B, 1, H, W\) or \(B, H, W\), got \(2, 1, 3, 3, 3\)"):
        SilhouetteIoU(2).update(probs, target, torch.tensor([0, 1]))
    with pytest.raises(ValueError, match="thresholds must be a non-empty sequence in"):
        VoxelIoU(2, thresholds=(0.4, 1.5))
    VoxelIoU(2, validate_args=False).update(probs + 1, target, torch.tensor([0, 1]))  # value checks skipped


# ------------------------------------------------------------------------------------------------ pose
def test_rotation_error_of_known_rotation():
    K = intrinsics_matrix(torch.tensor([150.0]), 128)
    metric = PoseError(1)
    metric.update(pose_with(theta=(0.3, 0.95, 0.5 + 1 / 12)), pose_with(), K, torch.tensor([0]))
    metric.update(pose_with(theta=(0.99, 0.95, 0.5)), pose_with(theta=(0.01, 0.95, 0.5)), K, torch.tensor([0]))
    rotation, translation, category = metric.per_sample()
    torch.testing.assert_close(rotation, torch.tensor([30.0, 7.2], dtype=torch.float64))  # 1/12 turn; wraps
    torch.testing.assert_close(translation, torch.zeros(2, dtype=torch.float64))
    torch.testing.assert_close(category, torch.tensor([0, 0]))


def test_translation_error_percent_hand_case():
    K = intrinsics_matrix(torch.full((3,), 100.0), 128)
    gt = pose_with(t=(0.0, 0.0, 2.0)).expand(3, 6)
    # t = [t_u/fx·t_Z, t_v/fy·t_Z, t_Z]: gt (0, 0, 2)
    pred = torch.cat([pose_with(t=(100.0, 0.0, 2.0)),      # (2, 0, 2): |(2, 0, 0)| / 2 = 100 %
                      pose_with(t=(0.0, 0.0, 2.1)),        # (0, 0, 2.1): 0.1 / 2 = 5 %
                      pose_with(t=(0.0, -30.0, 2.0))])     # (0, -0.6, 2): 0.6 / 2 = 30 %
    metric = PoseError(2)
    metric.update(pred, gt, K, torch.tensor([0, 1, 1]))
    out = metric.compute()
    assert set(out) == POSE_KEYS
    torch.testing.assert_close(metric.per_sample()[1], torch.tensor([100.0, 5.0, 30.0], dtype=torch.float64))
    torch.testing.assert_close(out["translation_sample_mean_pct"], torch.tensor(45.0))        # 135 / 3
    torch.testing.assert_close(out["translation_category_mean_pct"], torch.tensor(58.75))     # (100 + 17.5) / 2
    torch.testing.assert_close(out["translation_median_pct"], torch.tensor(30.0))
    torch.testing.assert_close(out["translation_mean_pct_per_category"], torch.tensor([100.0, 17.5]))
    torch.testing.assert_close(out["translation_median_pct_per_category"], torch.tensor([100.0, 17.5]))
    torch.testing.assert_close(out["rotation_sample_mean_deg"], torch.tensor(0.0))
    torch.testing.assert_close(out["rotation_category_mean_deg"], torch.tensor(0.0))
    torch.testing.assert_close(out["count"], torch.tensor([1, 2]))


def test_median_even_count_averages_middle_values():
    K = intrinsics_matrix(torch.full((4,), 150.0), 128)
    turns = torch.tensor([40.0, 10.0, 30.0, 20.0], dtype=torch.float64) / 360
    gt = pose_with().expand(4, 6)
    pred = gt.clone()
    pred[:, 2] += turns
    metric = PoseError(3)
    metric.update(pred, gt, K, torch.tensor([0, 0, 0, 2]))
    out = metric.compute()
    torch.testing.assert_close(out["rotation_median_deg"], torch.tensor(25.0))
    torch.testing.assert_close(out["rotation_median_deg_per_category"], torch.tensor([30.0, NAN, 20.0]),
                               equal_nan=True)
    torch.testing.assert_close(out["rotation_mean_deg_per_category"], torch.tensor([80 / 3, NAN, 20.0]),
                               equal_nan=True)
    # unbalanced (3 + 0 + 1 samples): the empty category is left out of the category mean
    torch.testing.assert_close(out["rotation_category_mean_deg"], torch.tensor((80 / 3 + 20) / 2))  # 23.33
    torch.testing.assert_close(out["rotation_sample_mean_deg"], torch.tensor(25.0))                 # 100 / 4


def test_pose_error_matches_naive_reference():
    pred, gt, K, category = random_poses(41, seed=3)
    metric = PoseError(3)
    metric.update(pred, gt, K, category)
    out = metric.compute()
    rot, trans = [], []
    for p, g, k in zip(pred.double().numpy(), gt.double().numpy(), K.double().numpy()):
        R = [Rotation.from_matrix(euler_to_matrix(torch.from_numpy(x[:3])).numpy()) for x in (p, g)]
        rot.append(np.degrees((R[0].inv() * R[1]).magnitude()))
        t = [np.array([x[3] / k[0, 0] * x[5], x[4] / k[1, 1] * x[5], x[5]]) for x in (p, g)]
        trans.append(np.linalg.norm(t[0] - t[1]) / np.linalg.norm(t[1]) * 100)
    rot, trans, cat = np.array(rot), np.array(trans), category.numpy()
    r, t, c = metric.per_sample()
    np.testing.assert_allclose(r.numpy(), rot, atol=1e-6)
    np.testing.assert_allclose(t.numpy(), trans, rtol=1e-9)
    assert torch.equal(c, category)
    for name, values in (("rotation", rot), ("translation", trans)):
        unit = "deg" if name == "rotation" else "pct"
        np.testing.assert_allclose(out[f"{name}_sample_mean_{unit}"], values.mean(), rtol=1e-5)
        np.testing.assert_allclose(out[f"{name}_category_mean_{unit}"],
                                   np.mean([values[cat == i].mean() for i in range(3)]), rtol=1e-5)
        np.testing.assert_allclose(out[f"{name}_median_{unit}"], np.median(values), rtol=1e-5)
        np.testing.assert_allclose(out[f"{name}_mean_{unit}_per_category"],
                                   [values[cat == i].mean() for i in range(3)], rtol=1e-5)
        np.testing.assert_allclose(out[f"{name}_median_{unit}_per_category"],
                                   [np.median(values[cat == i]) for i in range(3)], rtol=1e-5)


def test_pose_error_accumulates_across_updates():
    pred, gt, K, category = random_poses(17, seed=4, num_categories=4)
    whole, parts = PoseError(5), PoseError(5)
    whole.update(pred, gt, K, category)
    for sl in (slice(0, 1), slice(1, 10), slice(10, 17)):
        parts.update(pred[sl], gt[sl], K[sl], category[sl])
    assert_dict_close(parts.compute(), whole.compute())
    for a, b in zip(parts.per_sample(), whole.per_sample()):
        torch.testing.assert_close(a, b)
    assert torch.isnan(whole.compute()["rotation_median_deg_per_category"][4])


def test_pose_error_empty_and_input_checks():
    metric = PoseError(2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")                       # "compute called before update"
        out = metric.compute()
    assert all(torch.isnan(v).all() for k, v in out.items() if k != "count")
    assert [x.numel() for x in metric.per_sample()] == [0, 0, 0]
    pred, gt, K, category = random_poses(2, seed=5, num_categories=2)
    with pytest.raises(ValueError, match=r"pose_pred and pose_gt must have shape \(B, 6\), got \(2, 5\)"):
        metric.update(pred[:, :5], gt, K, category)
    with pytest.raises(ValueError, match=r"K must have shape \(2, 3, 3\), got \(3, 3\)"):
        metric.update(pred, gt, K[0], category)
    with pytest.raises(ValueError, match=r"category values must lie in \[0, 2\)"):
        metric.update(pred, gt, K, torch.tensor([0, 5]))


# ------------------------------------------------------------------------------------------------- DDP
DDP_SAMPLES, DDP_SPLIT = 12, 7          # uneven shards: rank 0 gets 7 samples, rank 1 gets 5


def _all_metrics():
    return VoxelIoU(3), SilhouetteIoU(3), PoseError(3)


def _update_all(metrics, sl: slice) -> None:
    probs, target, category = random_voxels(DDP_SAMPLES, seed=10)
    pred, gt, K, pose_category = random_poses(DDP_SAMPLES, seed=11)
    voxel, silhouette, pose = metrics
    voxel.update(probs[sl], target[sl], category[sl])
    silhouette.update(probs[sl, :, 0], target[sl, :, 0], category[sl])
    pose.update(pred[sl], gt[sl], K[sl], pose_category[sl])


def _ddp_worker(rank: int, port: int) -> None:
    torch.set_num_threads(1)
    reference = _all_metrics()
    _update_all(reference, slice(None))           # single process, all data (before the process group exists)
    expected = [m.compute() for m in reference] + [reference[2].per_sample()]

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    torch.distributed.init_process_group("gloo", rank=rank, world_size=2)
    try:
        metrics = _all_metrics()
        if rank == 0:                              # two updates on rank 0, one on rank 1
            _update_all(metrics, slice(0, 3))
            _update_all(metrics, slice(3, DDP_SPLIT))
        else:
            _update_all(metrics, slice(DDP_SPLIT, None))
        got = [m.compute() for m in metrics] + [metrics[2].per_sample()]
        for g, e in zip(got[:3], expected[:3]):
            assert_dict_close(g, e)
        for g, e in zip(got[3], expected[3]):
            torch.testing.assert_close(g, e)
        assert int(got[0]["count"].sum()) == DDP_SAMPLES
    finally:
        torch.distributed.destroy_process_group()


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.skipif(not (torch.distributed.is_available() and torch.distributed.is_gloo_available()),
                    reason="torch.distributed with the gloo backend is unavailable")
def test_ddp_sync_equals_single_process():
    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ, OMP_NUM_THREADS="1",
               PYTHONPATH=os.pathsep.join(filter(None, [str(root), os.environ.get("PYTHONPATH")])))
    result = subprocess.run([sys.executable, __file__, str(_free_port())], cwd=root, env=env,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, f"DDP workers failed:\n{result.stdout}\n{result.stderr}"


if __name__ == "__main__":
    # "fork": the workers inherit the imports of this fresh process (nothing has run threads yet), ~2× faster
    # than "spawn", which re-imports torch in every worker; "spawn" where fork does not exist.
    method = "fork" if "fork" in torch.multiprocessing.get_all_start_methods() else "spawn"
    torch.multiprocessing.start_processes(_ddp_worker, args=(int(sys.argv[1]),), nprocs=2, join=True,
                                          start_method=method)


def test_voxel_iou_two_means_unbalanced_hand_case():
    """Category 0: three samples of IoU 1; category 1: one sample of IoU 0. The paper's mean weighs the two
    categories equally, (1 + 0) / 2 = 0.5; the per-sample mean weighs the images, 3 / 4 = 0.75."""
    probs, target = _voxels_with_iou([8, 8, 8, 0])
    metric = VoxelIoU(num_categories=2, thresholds=(0.4,))
    metric.update(probs, target, torch.tensor([0, 0, 0, 1]))
    out = metric.compute()
    torch.testing.assert_close(out["mean"].reshape(-1), torch.tensor([0.5]))
    torch.testing.assert_close(out["sample_mean"].reshape(-1), torch.tensor([0.75]))


def test_two_means_coincide_with_one_category_and_are_nan_before_any_sample():
    probs, target = _voxels_with_iou([8, 4])
    metric = VoxelIoU(num_categories=1, thresholds=(0.4,))
    assert torch.isnan(metric.compute()["sample_mean"]).all()
    metric.update(probs, target, torch.tensor([0, 0]))
    out = metric.compute()
    torch.testing.assert_close(out["mean"], out["sample_mean"])
    torch.testing.assert_close(out["sample_mean"].reshape(-1), torch.tensor([0.75]))
