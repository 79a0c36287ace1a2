"""Crop jitter: windows against brute-force references and analytic discs, poses against the GT hull."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from psvh.data.crop_jitter import draw_jitter, jitter_pose, jitter_window, window_fits
from psvh.data.datamodule import R2N2DataModule
from psvh.data.dataset import R2N2Views, build_index
from psvh.data.generate import generate_dataset
from psvh.data.r2n2 import scan_tree
from psvh.hull import visual_hull

FULL, SIZE = 137, 128
C = FULL / 2 - (FULL - SIZE) // 2  # the crop's principal point, 64.5


def _disc(cu: float, cv: float, radius: float, colour=(200, 40, 10)) -> np.ndarray:
    """A FULL² RGBA rendering of an opaque disc centred at rendering pixel coordinates (cu, cv)."""
    v, u = np.mgrid[0:FULL, 0:FULL] + 0.5
    inside = (u - cu) ** 2 + (v - cv) ** 2 <= radius ** 2
    rgba = np.zeros((FULL, FULL, 4), np.uint8)
    rgba[inside] = (*colour, 255)
    return rgba


def _centroid_and_area(alpha: np.ndarray) -> tuple[np.ndarray, float]:
    v, u = np.mgrid[0:alpha.shape[0], 0:alpha.shape[1]] + 0.5
    a = alpha[..., 0].astype(np.float64)
    return np.array([(u * a).sum(), (v * a).sum()]) / a.sum(), a.sum()


def test_a_plain_shift_inside_the_margin_is_the_slice():
    rng = np.random.default_rng(0)
    rgba = rng.integers(0, 256, (FULL, FULL, 4), dtype=np.uint8)
    for dx, dy in [(0, 0), (-4, 3), (4, -4)]:
        assert window_fits(FULL, SIZE, dx, dy, 1.0)
        rgb, alpha = jitter_window(rgba, SIZE, dx, dy, 1.0)
        window = rgba[4 + dy:4 + dy + SIZE, 4 + dx:4 + dx + SIZE]
        assert np.array_equal(rgb, window[..., :3].astype(np.float32) / 255)
        assert np.array_equal(alpha, window[..., 3:].astype(np.float32) / 255)


def test_a_shift_beyond_the_margin_sees_transparency_around_the_rendering():
    rng = np.random.default_rng(1)
    rgba = rng.integers(0, 256, (FULL, FULL, 4), dtype=np.uint8)
    rgba[..., 3] = 255  # opaque everywhere, so straight colour is recoverable exactly
    dx, dy = 9, -12
    assert not window_fits(FULL, SIZE, dx, dy, 1.0)
    rgba.setflags(write=False)  # as the memory-mapped cache is
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # e.g. torch's warning on non-writable arrays
        rgb, alpha = jitter_window(rgba, SIZE, dx, dy, 1.0)
    padded = np.pad(rgba, ((20, 20), (20, 20), (0, 0)))  # brute force: transparent border, then the slice
    window = padded[20 + 4 + dy:20 + 4 + dy + SIZE, 20 + 4 + dx:20 + 4 + dx + SIZE].astype(np.float32) / 255
    assert np.allclose(alpha, window[..., 3:], atol=1e-6)
    inside = window[..., 3] > 0
    assert np.allclose(rgb[inside], window[..., :3][inside], atol=1e-4)  # float32 sampling positions
    assert np.all(rgb[~inside] == 0)


@pytest.mark.parametrize("dx,dy,zoom", [(0, 0, 1.13), (5, -9, 0.88), (-11, 2, 1.0)])
def test_the_window_is_torch_grid_sample_of_premultiplied_colour(dx, dy, zoom):
    """Independent reference: torch's bilinear grid_sample (zeros outside) at the documented sample points."""
    rng = np.random.default_rng(4)
    rgba = rng.integers(0, 256, (FULL, FULL, 4), dtype=np.uint8)
    rgba[..., 3] = np.where(rng.random((FULL, FULL)) < 0.3, 0, rgba[..., 3])
    rgb, alpha = jitter_window(rgba, SIZE, dx, dy, zoom)
    offset = (FULL - SIZE) // 2
    out = torch.arange(SIZE, dtype=torch.float64) + 0.5
    u, v = (out - C) / zoom + C + offset + dx, (out - C) / zoom + C + offset + dy
    gv, gu = torch.meshgrid(2 * v / FULL - 1, 2 * u / FULL - 1, indexing="ij")
    image = torch.from_numpy(rgba.astype(np.float64) / 255).permute(2, 0, 1)
    image = torch.cat([image[:3] * image[3:], image[3:]])[None]
    ref = F.grid_sample(image, torch.stack([gu, gv], -1)[None], mode="bilinear", padding_mode="zeros",
                        align_corners=False)[0].permute(1, 2, 0).numpy()
    assert np.allclose(alpha[..., 0], ref[..., 3], atol=1e-5)
    assert np.allclose(rgb * alpha, ref[..., :3], atol=1e-5)


@pytest.mark.parametrize("dx,dy,zoom", [(0, 0, 1.15), (0, 0, 0.87), (3, -2, 1.1), (-6, 5, 0.9)])
def test_a_disc_moves_and_scales_as_the_pose_says(dx, dy, zoom):
    a, b, radius = 7.0, -5.0, 30.0  # the disc's centre, relative to the principal point, in rendering pixels
    offset = (FULL - SIZE) // 2
    rgba = _disc(C + offset + a, C + offset + b, radius)
    rgb, alpha = jitter_window(rgba, SIZE, dx, dy, zoom)
    centroid, area = _centroid_and_area(alpha)
    pose = jitter_pose(torch.tensor([0.1, 0.9, 0.5, a, b, 2.0]), dx, dy, zoom)
    # the disc's centre lands where the pose's (t_u, t_v) puts the object centre, its radius scales by zoom
    assert np.allclose(centroid, C + pose[3:5].numpy(), atol=0.05)
    assert area == pytest.approx(np.pi * (radius * zoom) ** 2, rel=0.01)
    assert pose[5].item() == pytest.approx(2.0 / zoom) and torch.equal(pose[:3], torch.tensor([0.1, 0.9, 0.5]))
    # premultiplied resampling: no dark fringe on the disc's rim
    rim = (alpha[..., 0] > 0.05) & (alpha[..., 0] < 0.95)
    assert rim.any() and np.allclose(rgb[rim], np.array([200, 40, 10]) / 255, atol=2 / 255)


def test_draw_jitter_ranges_and_no_draws_when_off():
    rng = np.random.default_rng(2)
    draws = [draw_jitter(rng, 6, 0.2) for _ in range(2000)]
    dx, dy, zoom = (np.array(x) for x in zip(*draws))
    assert dx.min() == -6 and dx.max() == 6 and dy.min() == -6 and dy.max() == 6
    assert zoom.min() >= 1 / 1.2 and zoom.max() <= 1.2 and zoom.min() < 0.85 and zoom.max() > 1.17
    assert abs(np.log(zoom).mean()) < 0.01  # log-uniform: magnifying and shrinking equally often
    before = np.random.default_rng(3)
    assert draw_jitter(before, 0, 0.0) == (0, 0, 1.0)
    assert before.random() == np.random.default_rng(3).random()  # nothing drawn: old streams unchanged


@pytest.fixture(scope="module")
def chair_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("jitter") / "r2n2"
    generate_dataset(root, models_per_category=1, seed=5, workers=1, categories=["chair"], progress=False,
                     views=4)
    return root


@pytest.fixture(scope="module")
def chair_index(chair_root):
    records, _ = scan_tree(chair_root, ["chair"])
    index, _ = build_index(records, {"03001627": 0})
    return index


def _hull_recall(item) -> float:
    hull = visual_hull(item["silhouette"][None], item["pose"][None], item["K"][None])
    return (hull[item["voxels"][None] > 0] >= 0.5).float().mean().item()


def test_jittered_items_keep_image_pose_and_voxels_consistent(chair_index):
    """The GT hull of a jittered item (its silhouette seen from its pose) still contains its voxels; the same
    silhouettes with the un-jittered poses do not. (The pose update is first-order: with the fixed K, a zoom
    of 1.15 costs the hull ~0.02 of recall by perspective; a near-identity zoom costs none.)"""
    still = R2N2Views(chair_index)
    jittered = R2N2Views(chair_index, crop_shift=8, crop_scale=0.15, seed=4)
    base = min(_hull_recall(still[i]) for i in range(4))
    recalls, stale = [], []
    for i in range(4):
        item = jittered[i]
        recalls.append(_hull_recall(item))
        stale.append(_hull_recall({**item, "pose": still[i]["pose"]}))
        assert not torch.equal(item["pose"], still[i]["pose"])
    assert min(recalls) >= base - 0.05
    assert np.mean(stale) < np.mean(recalls) - 0.1


def test_jitter_is_training_only_and_validated(chair_root, chair_index):
    with pytest.raises(ValueError, match="crop_shift"):
        R2N2Views(chair_index, crop_shift=-1)
    plain = R2N2Views(chair_index)[1]
    assert torch.equal(R2N2Views(chair_index, crop_scale=0.0)[1]["image"], plain["image"])
    # the data module jitters its train split only: val and test items are the plain centred crops
    dm = R2N2DataModule(str(chair_root), ["chair"], crop_shift=8, crop_scale=0.2, background_prob=0.0,
                        num_workers=0, splits="all", cache_dir=None)
    dm.setup()
    assert (dm.datasets["train"].crop_shift, dm.datasets["train"].crop_scale) == (8, 0.2)
    for split in ("val", "test"):
        assert (dm.datasets[split].crop_shift, dm.datasets[split].crop_scale) == (0, 0.0)
        assert torch.equal(dm.datasets[split][1]["pose"], plain["pose"])
