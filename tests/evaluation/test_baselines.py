"""psvh.evaluation.baselines and baseline_runner: each baseline on inputs whose answer is known by construction,
and against brute-force loops."""

from __future__ import annotations

import math

import pytest
import torch

from psvh.evaluation import VoxelIoU, per_sample_voxel_iou
from psvh.evaluation.baseline_runner import BASELINES, run_baselines
from psvh.evaluation.baselines import (category_prior, hull_predictions, iou_blocks, nearest_features,
                                       nearest_shapes, predicted_silhouette_and_pose, prior_predictions,
                                       vnet_features)
from psvh.geometry import intrinsics_matrix, unit_grid_centers

D = 8
CATS = ["car", "chair"]


def _random_grids(n: int, seed: int, density: float = 0.3) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(n, D, D, D, generator=g) < density


def _box(lo: int, hi: int) -> torch.Tensor:
    grid = torch.zeros(D, D, D, dtype=torch.bool)
    grid[lo:hi, lo:hi, lo:hi] = True
    return grid


# ------------------------------------------------------------------------------------------- category prior
def test_prior_of_identical_shapes_is_that_shape():
    shape = _box(2, 6)
    prior = category_prior(shape.expand(3, D, D, D), torch.zeros(3, dtype=torch.long), 1)
    assert prior.shape == (1, D, D, D) and prior.dtype == torch.float32
    torch.testing.assert_close(prior[0], shape.float())
    blocks = iou_blocks(prior_predictions(prior, torch.zeros(2, dtype=torch.long)), shape.expand(2, D, D, D),
                        torch.zeros(2, dtype=torch.long), ["car"])
    assert set(blocks) == {"0.2", "0.3", "0.4", "0.5"}
    assert all(b["mean"] == b["sample_mean"] == b["per_category"]["car"] == 1.0 for b in blocks.values())


def test_prior_of_two_disjoint_shapes_is_one_half_on_their_union():
    a, b = _box(0, 3), _box(5, 8)
    prior = category_prior(torch.stack([a, b]), torch.tensor([1, 1]), 2)
    assert torch.isnan(prior[0]).all()  # no training shapes for category 0
    expected = 0.5 * (a | b).float()
    torch.testing.assert_close(prior[1], expected)
    # p = 0.5 ≥ t for t ≤ 0.5 (the metric's ≥): the union is predicted at 0.4 and at 0.5, nothing at 0.6
    blocks = iou_blocks(prior_predictions(prior, torch.tensor([1])), a[None], torch.tensor([1]), CATS,
                        thresholds=(0.4, 0.5, 0.6))
    union_iou = round(a.sum().item() / (a | b).sum().item(), 4)
    assert blocks["0.4"]["per_category"] == {"car": None, "chair": union_iou}
    assert blocks["0.5"]["mean"] == blocks["0.5"]["sample_mean"] == union_iou == 0.5
    assert blocks["0.6"]["mean"] == 0.0


def test_prior_checks_inputs():
    with pytest.raises(ValueError, match=r"train_voxels must have shape \(N, D, D, D\), got \(2, 8, 8\)"):
        category_prior(torch.zeros(2, D, D, dtype=torch.bool), torch.zeros(2, dtype=torch.long), 1)
    with pytest.raises(ValueError, match=r"train_category must have shape \(2,\), got \(3,\)"):
        category_prior(_random_grids(2, 0), torch.zeros(3, dtype=torch.long), 1)
    with pytest.raises(ValueError, match=r"must lie in \[0, 2\), got min 0 and max 2"):
        category_prior(_random_grids(2, 0), torch.tensor([0, 2]), 2)
    prior = category_prior(_random_grids(2, 0), torch.tensor([1, 1]), 2)
    with pytest.raises(ValueError, match=r"no training shapes for category id\(s\) \[0\]"):
        prior_predictions(prior, torch.tensor([1, 0]))


# ------------------------------------------------------------------------------------- nearest-shape oracle
def test_oracle_picks_the_exact_copy():
    train = _random_grids(10, 1)
    test = torch.cat([train[[7, 2]], torch.zeros(1, D, D, D, dtype=torch.bool)])
    train = torch.cat([train, torch.zeros(1, D, D, D, dtype=torch.bool)])  # an empty shape matches an empty GT
    index, iou = nearest_shapes(test, train)
    assert index.tolist() == [7, 2, 10]
    assert iou.dtype == torch.float64 and iou.tolist() == [1.0, 1.0, 1.0]


@pytest.mark.parametrize("chunk", [3, 512])
def test_oracle_matches_brute_force_loop(chunk):
    train, test = _random_grids(23, 2, 0.4), _random_grids(9, 3, 0.4)
    train[11] = train[4]  # a tie: the lowest index wins, also across chunks
    index, iou = nearest_shapes(test, train, chunk=chunk)
    for m in range(test.shape[0]):
        ious = per_sample_voxel_iou(train.float(), test[m].expand_as(train).float(), 0.5).double()
        best = int(torch.argmax(ious))  # the first maximum
        assert index[m].item() == best
        assert iou[m].item() == pytest.approx(ious[best].item(), abs=1e-6)


def test_oracle_checks_inputs():
    with pytest.raises(ValueError, match=r"query and database grids differ: \(8, 8, 8\) vs \(4, 4, 4\)"):
        nearest_shapes(_random_grids(2, 0), torch.zeros(3, 4, 4, 4))
    with pytest.raises(ValueError, match="the database holds no shapes"):
        nearest_shapes(_random_grids(2, 0), torch.zeros(0, D, D, D))


# ------------------------------------------------------------------------------------------ image retrieval
def test_retrieval_of_copies_of_training_images_returns_their_shapes():
    g = torch.Generator().manual_seed(4)
    train_images = torch.rand(12, 3, 16, 16, generator=g)
    train_shape = torch.arange(12) // 3  # 4 models × 3 views
    shapes = _random_grids(4, 5)
    order = torch.tensor([5, 0, 11, 7])
    identity = lambda images: images.flatten(1)  # noqa: E731
    for metric in ("cosine", "l2"):
        nearest = nearest_features(identity(train_images[order]), identity(train_images), metric)
        assert nearest.tolist() == order.tolist()
        assert torch.equal(shapes[train_shape[nearest]], shapes[train_shape[order]])


@pytest.mark.parametrize("metric", ["cosine", "l2"])
def test_retrieval_matches_brute_force_loop(metric):
    g = torch.Generator().manual_seed(6)
    query, database = torch.randn(7, 5, generator=g), torch.randn(30, 5, generator=g)
    database[17] = database[4]  # a tie for both metrics: the lowest index wins, also across chunks
    query[2] = database[4] * 1.01
    nearest = nearest_features(query, database, metric, chunk=3)
    for q in range(7):
        if metric == "cosine":
            scores = [torch.nn.functional.cosine_similarity(query[q].double(), d.double(), dim=0) for d in database]
            best = max(range(30), key=lambda i: (round(float(scores[i]), 12), -i))
        else:
            best = min(range(30), key=lambda i: (float(torch.dist(query[q].double(), database[i].double())), i))
        assert nearest[q].item() == best, q
    assert nearest[2].item() == 4


def test_retrieval_checks_inputs():
    with pytest.raises(ValueError, match="metric must be 'cosine' or 'l2', got 'dot'"):
        nearest_features(torch.zeros(2, 3), torch.zeros(4, 3), "dot")
    with pytest.raises(ValueError, match=r"shapes \(Q, F\) and \(P, F\), got \(2, 3\) and \(4, 5\)"):
        nearest_features(torch.zeros(2, 3), torch.zeros(4, 5))


def _tiny_vnet():
    from psvh.nets import VNet

    encoder = {"stem_channels": 4, "stem_kernel": 3, "stem_stride": 2, "stem_convs": 0,
               "stage_channels": [4, 8, 8, 8, 8], "stage_kinds": ["none", "conv", "conv", "conv", "conv"]}
    return VNet(encoder, feature_dim=6, decoder_channels=[8, 4, 4, 4], block_convs=[1, 1, 1], head_channels=0,
                head_convs=0)


def test_vnet_features_are_the_encoder_feature_and_keep_the_mode():
    torch.manual_seed(0)
    vnet = _tiny_vnet().train()
    images = torch.rand(3, 3, 128, 128)
    feats = vnet_features(vnet)(images)
    assert feats.shape == (3, 6) and not feats.requires_grad
    torch.testing.assert_close(feats, vnet.encoder(images).feature.detach())
    assert vnet.training  # restored
    holder = torch.nn.Module()
    holder.vnet = vnet  # a PSVHModel-like holder: its vnet is used
    torch.testing.assert_close(vnet_features(holder)(images), feats)


# --------------------------------------------------------------------------------------------- visual hull
@pytest.mark.parametrize("shape", ["sphere", "box"])
def test_hull_of_gt_silhouette_contains_the_shape(shape):
    """Camera on the grid's axis at distance d (tests/hull conventions): the silhouette of each occupied voxel
    centre is rasterised conservatively (every pixel within √2 of a projected point), so H ≥ 0.5 on every
    occupied voxel: recall 1 at every threshold ≤ 0.5."""
    width, f, d, res = 64, 70.0, 2.0, 16
    K = intrinsics_matrix(f, width, dtype=torch.float64)[None]
    q = unit_grid_centers(res, dtype=torch.float64)  # (N, 3), rows in [x, y, z] order of the grid
    inside = q.norm(dim=1) < 0.3 if shape == "sphere" else (q.abs() < 0.2).all(1)
    pose = torch.tensor([[0.0, 0.0, 0.5, 0.0, 0.0, d]], dtype=torch.float64)  # R = Rz(π): in-plane flip
    X = q[inside] * torch.tensor([-1.0, -1.0, 1.0], dtype=torch.float64) + torch.tensor([0.0, 0.0, d])
    uv = X[:, :2] / X[:, 2:] * f + width / 2
    centres = torch.arange(width, dtype=torch.float64) + 0.5
    v, u = torch.meshgrid(centres, centres, indexing="ij")
    pix = torch.stack([u.flatten(), v.flatten()], 1)
    S = (torch.cdist(pix, uv).min(1).values <= math.sqrt(2)).reshape(1, 1, width, width).to(torch.float64)
    from psvh.hull import VisualHull

    H = hull_predictions(S, pose, K, VisualHull(resolution=res))
    gt = inside.reshape(1, res, res, res)
    assert H.shape == (1, res, res, res) and gt.sum() > 20
    assert bool((H[gt] >= 0.5).all())  # recall 1
    metric = VoxelIoU(1, (0.5,))
    metric.update(H, gt.float(), torch.zeros(1, dtype=torch.long))
    blocks = iou_blocks(torch.zeros(0), torch.zeros(0), torch.zeros(0, dtype=torch.long), ["car"], metric=metric)
    expected = gt.sum().item() / ((H >= 0.5) | gt).sum().item()  # recall 1 ⇒ IoU = |GT| / |{H ≥ t}|
    assert 0 < blocks["0.5"]["mean"] == round(expected, 4) < 1  # a cone, larger than the shape


# ------------------------------------------------------------------------------------------------- runner
@pytest.fixture(scope="module")
def all_split_datamodule(tiny_r2n2):
    """Every model of the tiny tree in train and test (splits=all): test images are exact copies of the clean
    training views."""
    from psvh.data.datamodule import R2N2DataModule

    dm = R2N2DataModule(str(tiny_r2n2), CATS, splits="all", background_prob=0.5, views=2, num_workers=0,
                        eval_batch_size=4)
    dm.setup("test")
    return dm


def test_run_baselines_known_answers(all_split_datamodule):
    dm = all_split_datamodule
    test = dm.datasets["test"]
    gt_by_position = iter([test[i] for i in range(len(test))])

    def gt_predictor(images, category):  # a perfect S-Net/P-Net: the GT of the same images, in loader order
        rows = [next(gt_by_position) for _ in range(images.shape[0])]
        assert all(torch.equal(r["image"], im) for r, im in zip(rows, images))
        return torch.stack([r["silhouette"] for r in rows]), torch.stack([r["pose"] for r in rows])

    res = run_baselines(dm, features=lambda images: images.flatten(1), silhouette_and_pose=gt_predictor,
                        batch_size=3)
    assert set(res.iou) == set(res.seconds) == set(res.fscore) == set(BASELINES)
    assert all(s >= 0 for s in res.seconds.values())
    for name in ("nearest_shape_oracle", "image_retrieval"):  # the test shapes are training shapes
        for block in [*res.iou[name].values(), *res.fscore[name].values()]:   # identical grids: IoU = F = 1
            assert block["mean"] == block["sample_mean"] == 1.0 and set(block["per_category"].values()) == {1.0}
    # retrieval found the very model of each test image (identity features on identical images)
    assert res.retrieved.tolist() == [i // 2 for i in range(len(test))]
    assert res.iou["hull_predicted"] == res.iou["hull_gt"] and res.fscore["hull_predicted"] == res.fscore["hull_gt"]
    # the prior: the brute-force mean of each category's grids, scored per object
    voxels = torch.from_numpy(test.index.voxels.copy())
    category = torch.from_numpy(test.index.category.copy())
    for c in range(len(CATS)):
        prior = voxels[category == c].float().mean(0)
        ious = [per_sample_voxel_iou(prior[None], v[None].float(), 0.4).item() for v in voxels[category == c]]
        assert res.iou["category_prior"]["0.4"]["per_category"][CATS[c]] == round(sum(ious) / len(ious), 4)


def test_a_given_retrieval_database_is_used_not_recomputed(all_split_datamodule):
    """baseline_metrics computes the database once and gives it to the test and the val runs: run_baselines
    then reads only the query images (the test split) through ``features``."""
    from psvh.evaluation.baseline_runner import retrieval_database

    dm = all_split_datamodule
    seen = []

    def features(images):
        seen.append(images.shape[0])
        return images.flatten(1)

    database = retrieval_database(features, dm.datasets["train"], batch_size=3)
    assert sum(seen) == len(dm.datasets["train"])
    seen.clear()
    given = run_baselines(dm, features=features, baselines=("image_retrieval",), database=database, batch_size=3)
    assert sum(seen) == len(dm.datasets["test"])  # the queries only
    computed = run_baselines(dm, features=lambda images: images.flatten(1), baselines=("image_retrieval",),
                             batch_size=3)
    assert given.iou == computed.iou and torch.equal(given.retrieved, computed.retrieved)


def test_run_baselines_leaves_out_what_it_has_no_callable_for(all_split_datamodule):
    res = run_baselines(all_split_datamodule, baselines=("category_prior", "image_retrieval", "hull_predicted"))
    assert list(res.iou) == list(res.fscore) == ["category_prior"] and res.retrieved.numel() == 0
    assert run_baselines(all_split_datamodule, baselines=("category_prior",), fscore=False).fscore == {}
    with pytest.raises(ValueError, match="unknown baselines \\['prior'\\]"):
        run_baselines(all_split_datamodule, baselines=("prior",))


def test_predicted_silhouette_and_pose_reads_snet_and_pnet():
    class Fake(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.w = torch.nn.Parameter(torch.zeros(()))
            self.snet = lambda im: im[:, :1] * 0 + self.w  # logits 0 → S = 0.5
            self.pnet = lambda im, cat: cat[:, None].float().expand(-1, 6) + self.w

    s, pose = predicted_silhouette_and_pose(Fake())(torch.rand(2, 3, 128, 128), torch.tensor([0, 1]))
    assert s.shape == (2, 1, 128, 128) and bool((s == 0.5).all()) and not s.requires_grad
    assert pose.tolist() == [[0.0] * 6, [1.0] * 6]
