"""psvh.ablations.probe: the row it reads from three metrics.json, the table it keeps (a re-probe replaces its
row), and the arguments it refuses. The launches themselves are psvh.run's (tested there). The S-Net probe:
its IoU on constant predictions, its backgrounds, one tiny run end to end."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch

from psvh.ablations import probe


def metrics(iou: float, sil: float, rot: float, per_category: dict | None = None) -> dict:
    return {"test": {"iou_before": {"0.4": {"mean": iou, "per_category": per_category or {}}},
                     "silhouette_iou": {"mean": sil}, "pose": {"rotation_median_deg": rot}}}


def test_row_reads_each_evaluation_and_the_real_sample_per_category():
    runs = {"embedded": metrics(0.6, 0.94, 7.5), "real": metrics(0.3, 0.8, 20.0, {"car": 0.4, "chair": 0.2}),
            "photos": metrics(0.2, 0.5, 40.0)}
    r = probe.row("augment", ["data/augment=sim_to_real"], runs, 512.34, "Some CPU", "32-true")
    assert (r["embedded_iou"], r["embedded_sil"], r["embedded_rot_median"]) == (0.6, 0.94, 7.5)
    assert (r["real_iou"], r["real_sil"], r["photos_iou"], r["photos_sil"]) == (0.3, 0.8, 0.2, 0.5)
    assert r["real_iou_per_category"] == "car=0.4 chair=0.2"
    assert r["coarse_s"] == 512.3 and r["overrides"] == "data/augment=sim_to_real"
    assert probe.figures({"test": {}}) == {"iou": None, "sil": None, "rot_median": None}  # absent: None, no crash


def test_the_table_keeps_one_row_per_probe_in_order(tmp_path):
    runs = {s: metrics(0.5, 0.9, 5.0) for s in probe.SETS}
    probe.append_row(tmp_path, probe.row("baseline", [], runs, 1.0, "cpu", "32-true"))
    probe.append_row(tmp_path, probe.row("augment", ["a=1"], runs, 2.0, "cpu", "32-true"))
    rows = probe.append_row(tmp_path, probe.row("baseline", [], {**runs, "real": metrics(0.25, 0.9, 5.0)}, 3.0,
                                                "cpu", "32-true"))
    assert [r["name"] for r in rows] == ["augment", "baseline"]        # re-probed: its row replaced, last
    stored = list(csv.DictReader((tmp_path / "probe.csv").open()))
    assert [r["name"] for r in stored] == ["augment", "baseline"] and stored[1]["real_iou"] == "0.25"
    table = (tmp_path / "probe.md").read_text().splitlines()
    header = next(i for i, line in enumerate(table) if line.startswith("| probe"))
    assert table[header + 1].count("---") == table[header].count("|") - 1
    assert table[header + 3].startswith("| baseline | (defaults) | 0.500 | 0.900 | 5.000 | 0.250 |")


@pytest.mark.parametrize("given", ["+stage=refine", "experiment=smoke", "+test_data.root=/x"])
def test_the_probe_refuses_what_it_sets_itself(given, tmp_path):
    with pytest.raises(SystemExit, match="the probe sets these itself"):
        probe.main(["--out", str(tmp_path), given])


def test_the_probe_needs_a_real_tree(tmp_path):
    with pytest.raises(SystemExit, match="is absent"):
        probe.main(["--out", str(tmp_path), "--real-root", str(tmp_path / "nope")])


# ------------------------------------------------------------------ the S-Net probe


class _Constant(torch.nn.Module):
    """An S-Net stand-in predicting the same logit everywhere."""

    def __init__(self, logit: float):
        super().__init__()
        self.logit = logit

    def forward(self, image):
        return torch.full((image.shape[0], 1, *image.shape[2:]), self.logit)


def test_silhouette_iou_of_constant_predictions_is_known_by_construction(tiny_r2n2, compose_psvh):
    from hydra.utils import instantiate

    from psvh.ablations import snet_probe

    dm = instantiate(compose_psvh(f"data.root={tiny_r2n2}", "data.generate=null", "data.categories=[car,chair]",
                                  "data.num_workers=0").data)
    dm.setup()
    views = snet_probe.on_backgrounds(dm.datasets["test"], None, seed=0)
    items = np.arange(len(views))
    area = np.array([views[int(i)]["silhouette"].mean().item() for i in items])  # all-object: IoU = area share
    assert snet_probe.silhouette_iou(_Constant(10.0), views, items, batch=3) == pytest.approx(area.mean(), abs=1e-6)
    assert snet_probe.silhouette_iou(_Constant(-10.0), views, items) == 0.0
    photos = snet_probe.on_backgrounds(dm.datasets["test"], [np.zeros((160, 160, 3), np.uint8)], seed=0)
    x, y = views[0], photos[0]
    index = dm.datasets["test"].index
    opaque = torch.from_numpy(np.asarray(index.rgba[0, 0, 4:132, 4:132, 3]) == 255)
    assert torch.equal(x["image"][:, opaque], y["image"][:, opaque])      # the object is the same
    assert (y["image"][:, ~opaque] < x["image"][:, ~opaque]).any()        # black photo behind it, not white


def test_snet_probe_trains_measures_and_writes_its_row(tiny_overrides, tmp_path):
    from psvh.ablations import snet_probe

    overrides = [o for o in tiny_overrides if not o.startswith(("~callbacks", "+trainer", "callbacks."))]
    assert snet_probe.main(["--name", "tiny", "--steps", "2", "--images", "4", "--out", str(tmp_path),
                            "--real-root", str(tmp_path / "no_real_tree"), *overrides,
                            "data.num_workers=0"]) == 0
    row, = list(csv.DictReader((tmp_path / "snet_probe.csv").open()))
    assert row["name"] == "tiny" and row["steps"] == "2" and float(row["gflops"]) > 0
    assert all(0.0 <= float(row[s]) <= 1.0 for s in ("emb_white", "emb_train", "emb_heldout"))
    assert row["real_white"] == row["real_heldout"] == ""                  # no real tree: not measured
    assert "| tiny |" in (tmp_path / "snet_probe.md").read_text()


class _Full(torch.nn.Module):
    """A V-Net stand-in calling every voxel occupied."""

    def forward(self, image):
        return torch.full((image.shape[0], 1, 32, 32, 32), 10.0)


def test_vnet_probe_iou_of_an_all_occupied_grid_is_each_shapes_volume_share(tiny_r2n2, compose_psvh):
    from hydra.utils import instantiate

    from psvh.ablations import vnet_probe

    dm = instantiate(compose_psvh(f"data.root={tiny_r2n2}", "data.generate=null", "data.categories=[car,chair]",
                                  "data.num_workers=0").data)
    dm.setup()
    test = dm.datasets["test"]
    shares = {}  # category → each view's IoU: |GT| / 32³ when every voxel is predicted
    for i in range(len(test)):
        item = test[i]
        shares.setdefault(int(item["category"]), []).append(float((item["voxels"] >= 0.5).float().mean()))
    mean, per_category = vnet_probe.iou_on_test_split(_Full(), dm)
    by_hand = [float(np.mean(shares[c])) for c in sorted(shares)]
    assert per_category == pytest.approx(by_hand, abs=1e-6)
    assert mean == pytest.approx(float(np.mean(by_hand)), abs=1e-6)


def test_vnet_probe_trains_measures_and_writes_its_row(tiny_overrides, tmp_path):
    from psvh.ablations import vnet_probe

    overrides = [o for o in tiny_overrides if not o.startswith(("~callbacks", "+trainer", "callbacks."))]
    assert vnet_probe.main(["--name", "tiny", "--steps", "3", "--at", "2", "--out", str(tmp_path), *overrides,
                            "data.num_workers=0"]) == 0
    row, = list(csv.DictReader((tmp_path / "vnet_probe.csv").open()))
    assert row["name"] == "tiny" and row["steps"] == "3" and float(row["gflops"]) > 0
    assert 0.0 <= float(row["iou"]) <= 1.0 and row["curve"].startswith("2: ")
    assert row["per_category"].split()[0::2] == ["car", "chair"]
    assert "| tiny |" in (tmp_path / "vnet_probe.md").read_text()
    with pytest.raises(SystemExit):
        vnet_probe.main(["--steps", "3", "--at", "4", "--out", str(tmp_path), *overrides])


class _Loader(list):
    """Batches in a list, with the sampler hook ``train_alone`` calls each epoch."""

    class sampler:  # noqa: N801 (the DataLoader attribute's name)
        @staticmethod
        def set_epoch(epoch: int) -> None:
            pass


@pytest.mark.parametrize("schedule, lrs", [
    ("step", [1.0, 1.0, 0.1, 0.1]),               # the milestone at stage step 4 of 8, scaled to 2 of 4 steps
    ("cosine", [1.0, 0.1 + 0.45 * (1 + 0.5 ** 0.5), 0.55, 0.1 + 0.45 * (1 - 0.5 ** 0.5)]),
])
def test_train_alone_follows_the_stage_schedule(schedule, lrs):
    """A lone net trained as stage 1 would train it: with loss = w (gradient 1 at every step) Adam moves w by
    the step's lr each step, so after 4 steps w has moved by the sum of the schedule's lrs (by hand above)."""
    from omegaconf import OmegaConf

    from psvh.ablations.alone import train_alone

    cfg = OmegaConf.create({"training": {"coarse": {"max_steps": 8, "module": {
        "lr": {"vnet": 1.0}, "milestones": {"vnet": [4]}, "gamma": 0.1, "schedule": schedule}}}})
    net = torch.nn.Linear(1, 1, bias=False)
    torch.nn.init.zeros_(net.weight)
    dm = type("DataModule", (), {"train_dataloader": lambda self: _Loader([{}] * 3)})()
    train_alone(net, "vnet", cfg, dm, lambda n, batch: n.weight.sum(), steps=4)
    assert float(net.weight.detach()) == pytest.approx(-sum(lrs), rel=1e-6)
