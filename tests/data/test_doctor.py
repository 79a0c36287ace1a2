"""psvh.data.doctor: the real tree is healthy, its GT hull recall matches an independent numpy implementation
of the SPEC §6 conventions, and a corrupted tree lists every bad file."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from psvh.data.doctor import main

CATEGORIES = {"02691156": "airplane", "02828884": "bench", "02958343": "car", "03001627": "chair",
              "03636649": "lamp", "04090263": "rifle", "04530566": "watercraft"}


@pytest.fixture(scope="module")
def real_report(real_r2n2_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("doctor") / "report.json"
    code = main([str(real_r2n2_root), "--json", str(out), "--quiet"])
    return code, json.loads(out.read_text())


# --------------------------------------------------------------------- independent numpy implementation
def _read_binvox_by_hand(path: Path) -> tuple[np.ndarray, np.ndarray, float]:
    """occupancy [x, y, z], translate, scale; run-length pairs stored x-z-y with y fastest."""
    raw = path.read_bytes()
    end = raw.index(b"data\n")
    header = dict(line.split(" ", 1) for line in raw[:end].decode().splitlines() if " " in line)
    dim = int(header["dim"].split()[0])
    translate = np.array([float(x) for x in header["translate"].split()])
    pairs = np.frombuffer(raw[end + 5:], dtype=np.uint8).reshape(-1, 2)
    flat = np.repeat(pairs[:, 0], pairs[:, 1].astype(np.int64))
    assert flat.size == dim**3
    return flat.reshape(dim, dim, dim).transpose(0, 2, 1) > 0, translate, float(header["scale"])


def _lookup(mask: np.ndarray, u: np.ndarray, v: np.ndarray, sampling: str) -> np.ndarray:
    """Read a binary mask at continuous pixel coordinates (pixel (r, c) centred at (c + .5, r + .5)), 0 outside."""
    H, W = mask.shape

    def at(r, c):
        ok = (r >= 0) & (r < H) & (c >= 0) & (c < W)
        return np.where(ok, mask[np.clip(r, 0, H - 1), np.clip(c, 0, W - 1)], 0.0)

    if sampling == "nearest":
        return at(np.floor(v).astype(int), np.floor(u).astype(int))
    x, y = u - 0.5, v - 0.5
    c0, r0 = np.floor(x).astype(int), np.floor(y).astype(int)
    wx, wy = x - c0, y - r0
    return ((1 - wx) * (1 - wy) * at(r0, c0) + wx * (1 - wy) * at(r0, c0 + 1)
            + (1 - wx) * wy * at(r0 + 1, c0) + wx * wy * at(r0 + 1, c0 + 1))


def _independent_recall(root: Path, synset: str, model: str, sampling: str) -> float:
    rendering = root / "ShapeNetRendering" / synset / model / "rendering"
    occupancy, translate, scale = _read_binvox_by_hand(root / "ShapeNetVox32" / synset / model / "model.binvox")
    dim = occupancy.shape[0]
    axis = translate.min() + scale * (np.arange(dim) + 0.5) / dim  # a cube: one low corner on every axis
    points = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1)[occupancy]  # world (N, 3)
    meta = np.loadtxt(rendering / "rendering_metadata.txt", ndmin=2)
    names = (rendering / "renderings.txt").read_text().split()
    recalls = []
    for name, (az, el, _, ratio, _) in zip(names, meta):
        alpha = np.asarray(Image.open(rendering / name))[..., 3]
        mask = (alpha > 127).astype(np.float64)
        W = mask.shape[1]
        a, e = math.radians(az), math.radians(el)
        centre = 1.75 * ratio * np.array([math.cos(e) * math.cos(a), math.sin(e), math.cos(e) * math.sin(a)])
        forward = -centre / np.linalg.norm(centre)
        right = np.cross(forward, [0.0, 1.0, 0.0])
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        cam = (points - centre) @ np.stack([right, down, forward]).T  # x right, y down, z forward
        f = 35.0 / 32.0 * W
        u = f * cam[:, 0] / cam[:, 2] + W / 2
        v = f * cam[:, 1] / cam[:, 2] + W / 2
        recalls.append(np.mean(_lookup(mask, u, v, sampling) >= 0.5))
    return float(np.mean(recalls))


# ------------------------------------------------------------------------------------------- the real tree
def test_real_tree_is_healthy(real_report):
    code, report = real_report
    assert code == 0
    assert report["problems"] == []
    assert len(report["models"]) == 7
    assert sum(m["views"] for m in report["models"]) == 168
    assert {m["synset"] for m in report["models"]} == set(CATEGORIES)
    assert all(c["models"] == 1 and c["views"] == 24 for c in report["categories"].values())
    recall = {CATEGORIES[m["synset"]]: m["hull_recall"] for m in report["models"]}
    assert recall["chair"] >= 0.95
    assert recall["airplane"] == pytest.approx(0.86, abs=0.03)
    assert all(0.6 < r <= 1.0 for r in recall.values())
    voxels = {CATEGORIES[m["synset"]]: m["voxels"] for m in report["models"]}
    assert voxels["chair"] == 1755 and voxels["airplane"] == 771
    # the voxel-cube test never counts fewer voxels than the centre test, and wings/legs are inside it
    voxel_recall = {CATEGORIES[m["synset"]]: m["hull_recall_voxel"] for m in report["models"]}
    assert all(voxel_recall[c] >= recall[c] for c in recall)
    assert voxel_recall["airplane"] >= 0.95 and voxel_recall["chair"] >= 0.99
    assert {c["mean_hull_recall_voxel"] for c in report["categories"].values()} <= set(voxel_recall.values())


@pytest.mark.parametrize("what, perturb", [
    ("azimuth +10°", lambda m: m[:, 0].__iadd__(10.0)),
    ("elevation +12°", lambda m: m[:, 1].__iadd__(12.0)),
    ("distance ×0.87", lambda m: m[:, 3].__imul__(0.87)),
])
def test_voxel_recall_still_catches_a_wrong_camera(real_r2n2_root, what, perturb):
    """The conservative 27-sample test must not hide disagreeing cameras: on the real airplane (thin wings)
    a camera a few degrees or 13 % off drops it from 0.99 to ≤ 0.93."""
    from psvh.data.doctor import gt_hull_recalls
    from psvh.data.r2n2 import load_model_views
    from psvh.data.r2n2 import scan_tree
    records, _ = scan_tree(real_r2n2_root)
    airplane = next(r for r in records if r.synset == "02691156")
    voxels, meta, rgba = load_model_views(airplane)
    (good,) = gt_hull_recalls(voxels, meta, rgba, samples_per_voxel=(27,))
    bad_meta = meta.copy()
    perturb(bad_meta)
    (bad,) = gt_hull_recalls(voxels, bad_meta, rgba, samples_per_voxel=(27,))
    assert good >= 0.98
    assert bad < good - 0.05, (what, good, bad)


def test_main_prints_summary(real_r2n2_root, capsys):
    assert main([str(real_r2n2_root), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "total" in out and " 7 " in out and "168" in out
    assert "0 problem(s)" in out
    assert "centre" in out and "voxel" in out
    chair_line = next(line for line in out.splitlines() if line.startswith("chair"))
    assert "03001627" in chair_line


@pytest.mark.parametrize("sampling", ["bilinear", "nearest"])
def test_recall_matches_independent_implementation(real_r2n2_root, real_report, sampling):
    _, report = real_report
    for m in report["models"]:
        mine = _independent_recall(real_r2n2_root, m["synset"], m["model"], sampling)
        assert mine == pytest.approx(m["hull_recall"], abs=0.03), (m["model"], sampling, mine)


def test_missing_root_exits_1(tmp_path, capsys):
    assert main([str(tmp_path / "nowhere"), "--quiet"]) == 1
    assert str(tmp_path / "nowhere") in capsys.readouterr().err


# -------------------------------------------------------------------------------------- corrupted tree
def test_corrupted_tree_lists_every_bad_file(real_r2n2_root, tmp_path):
    root = tmp_path / "r2n2"
    real = real_r2n2_root
    models = {name: next((real / "ShapeNetRendering" / s).iterdir()).name
              for s, name in CATEGORIES.items() if name in ("chair", "airplane", "car", "lamp", "bench")}
    paths = {}
    for name, model in models.items():
        synset = next(s for s, n in CATEGORIES.items() if n == name)
        for top in ("ShapeNetRendering", "ShapeNetVox32"):
            shutil.copytree(real / top / synset / model, root / top / synset / model)
        paths[name] = (root / "ShapeNetRendering" / synset / model / "rendering",
                       root / "ShapeNetVox32" / synset / model / "model.binvox")

    chair = paths["chair"][0]
    (chair / "00.png").write_bytes((chair / "00.png").read_bytes()[:300])  # truncated
    Image.open(chair / "01.png").convert("RGB").save(chair / "01.png")  # no alpha
    Image.open(chair / "02.png").resize((64, 64)).save(chair / "02.png")  # wrong size
    airplane_meta = paths["airplane"][0] / "rendering_metadata.txt"
    lines = airplane_meta.read_text().splitlines()
    airplane_meta.write_text("\n".join(lines[:5] + ["12.5 oops 0 0.7 25"] + lines[6:]) + "\n")
    lamp_meta = paths["lamp"][0] / "rendering_metadata.txt"
    lamp_meta.write_text("\n".join(lamp_meta.read_text().splitlines()[:12]) + "\n")
    paths["car"][1].unlink()  # missing voxels

    out = tmp_path / "report.json"
    assert main([str(root), "--json", str(out), "--quiet"]) == 1
    report = json.loads(out.read_text())
    expected = {str(chair / "00.png"), str(chair / "01.png"), str(chair / "02.png"), str(airplane_meta),
                str(lamp_meta), str(paths["car"][1])}
    assert {p["path"] for p in report["problems"]} == expected
    errors = {p["path"]: p["error"] for p in report["problems"]}
    assert "truncated" in errors[str(chair / "00.png")]
    assert "no alpha" in errors[str(chair / "01.png")]
    assert "64×64" in errors[str(chair / "02.png")]
    assert "line 6 is not numeric" in errors[str(airplane_meta)]
    assert "12 metadata lines for 24 renderings" in errors[str(lamp_meta)]
    assert "model.binvox" in errors[str(paths["car"][1])]
    # the healthy model is still checked
    assert [m["model"] for m in report["models"]] == [models["bench"]]
    assert report["models"][0]["hull_recall"] == pytest.approx(0.98, abs=0.02)
