"""Dataset generator: R2N2 layout, determinism across runs and workers, resumability, split protocol,
voxel/silhouette consistency with the R2N2 camera."""

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from psvh.data.binvox import read_binvox
from psvh.data.generate import (TMP_DIR, build_model, generate_dataset, main, metadata_text, model_id,
                                split_ids)
from psvh.data.render import project_points
from psvh.data.shapes import CATEGORIES
from psvh.data.voxelize import voxel_centers

VIEWS = 3
REAL = Path(__file__).resolve().parents[3] / "shared" / "data" / "r2n2_real"


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("clean")
    generate_dataset(root, 1, seed=3, workers=1, progress=False, views=VIEWS)
    return root


def test_model_id_is_deterministic_32_hex():
    a = model_id(0, "03001627", 5)
    assert re.fullmatch(r"[0-9a-f]{32}", a)
    assert a == model_id(0, "03001627", 5) != model_id(1, "03001627", 5) != model_id(0, "03001627", 6)


def test_layout_matches_r2n2(clean):
    for synset in CATEGORIES.values():
        (mid,) = [p.name for p in (clean / "ShapeNetRendering" / synset).iterdir()]
        rdir = clean / "ShapeNetRendering" / synset / mid / "rendering"
        names = (rdir / "renderings.txt").read_text().split()
        assert names == [f"{i:02d}.png" for i in range(VIEWS)]
        for n in names:
            im = Image.open(rdir / n)
            assert im.mode == "RGBA" and im.size == (137, 137)
            a = np.asarray(im)[..., 3]
            assert a[0, 0] == 0 and a.max() == 255
        lines = (rdir / "rendering_metadata.txt").read_text().splitlines()
        assert len(lines) == VIEWS
        for line in lines:
            az, el, ip, dr, fov = line.split(" ")
            assert 0 <= float(az) < 360 and 25 <= float(el) <= 30 and 0.65 <= float(dr) <= 0.95
            assert ip == "0" and fov == "25"
        vox = read_binvox(clean / "ShapeNetVox32" / synset / mid / "model.binvox")
        assert vox.occupancy.shape == (32, 32, 32) and vox.occupancy.any()
        assert vox.scale == pytest.approx(-2 * vox.translate.min(), rel=1e-5)   # centred: m = -s/2 (6 digits)
        ext = -2 * vox.translate
        assert np.linalg.norm(ext) == pytest.approx(1.0, rel=1e-5)            # bbox diagonal 1
        assert vox.scale == pytest.approx(ext.max(), rel=1e-5)  # header floats: 6 digits
    assert not (clean / TMP_DIR).exists()
    info = json.loads((clean / "dataset.json").read_text())
    assert info["seed"] == 3 and info["models_per_category"] == 1 and info["views"] == VIEWS


def test_metadata_format_like_real_files():
    text = metadata_text([(197.921409122, 26.0315051746, 0.658486712062)])
    assert text == "197.921409122 26.0315051746 0 0.658486712062 25\n"
    real = REAL / "ShapeNetRendering" / "03001627" / "real_chair_0" / "rendering" / "rendering_metadata.txt"
    if not real.is_file():
        pytest.skip(f"real R2N2 sample not found at {real}")
    pattern = re.compile(r"^[0-9.e+-]+ [0-9.e+-]+ 0 [0-9.e+-]+ 25$")
    assert all(pattern.match(line) for line in real.read_text().splitlines())
    assert pattern.match(text.strip())


V1_PIXELS_SHA256 = "7cdcc371a86257248268820de721d198037b377389a615a9bc45d1a488173ad8"
"""Pixels and text files of the ``clean`` tree (seed 3, one model per category, 3 views), generator version 1 as
it was before versions existed (commit 4ac7b7c): version 1 must stay byte-identical."""


def test_version_1_unchanged(clean):
    import hashlib

    h = hashlib.sha256()
    for p in sorted(clean.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(clean)).encode())
            h.update(np.asarray(Image.open(p)).tobytes() if p.suffix == ".png" else p.read_bytes())
    assert h.hexdigest() == V1_PIXELS_SHA256
    assert json.loads((clean / "dataset.json").read_text())["version"] == "1"


def test_byte_identical_across_runs_and_workers(clean, tmp_path):
    generate_dataset(tmp_path, 1, seed=3, workers=2, progress=False, views=VIEWS)
    assert _files(tmp_path) == _files(clean)


def test_different_seed_differs(clean, tmp_path):
    generate_dataset(tmp_path, 1, seed=4, workers=1, progress=False, views=VIEWS, categories="chair")
    (mid,) = [p.name for p in (tmp_path / "ShapeNetRendering" / "03001627").iterdir()]
    assert mid != model_id(3, "03001627", 0)


def test_resume_after_interruption(clean, tmp_path):
    root = tmp_path / "resume"
    shutil.copytree(clean, root)
    files = _files(clean)
    car, plane = "02958343", "02691156"
    car_id, plane_id = model_id(3, car, 0), model_id(3, plane, 0)
    # interrupted between the two renames: voxel folder in place, rendering folder missing
    shutil.rmtree(root / "ShapeNetRendering" / car / car_id)
    # interrupted while writing: partial temp folder, stale half-written final voxel folder
    (root / TMP_DIR / f"{plane}_{plane_id}" / "render" / "rendering").mkdir(parents=True)
    (root / TMP_DIR / f"{plane}_{plane_id}" / "render" / "rendering" / "00.png").write_bytes(b"partial")
    shutil.rmtree(root / "ShapeNetRendering" / plane / plane_id)
    (root / "ShapeNetVox32" / plane / plane_id / "model.binvox").write_bytes(b"garbage")
    (root / "split.json").unlink()
    chair = root / "ShapeNetRendering" / "03001627" / model_id(3, "03001627", 0) / "rendering" / "00.png"
    mtime = chair.stat().st_mtime_ns
    generate_dataset(root, 1, seed=3, workers=1, progress=False, views=VIEWS)
    assert _files(root) == files
    assert chair.stat().st_mtime_ns == mtime, "complete models must be skipped"


def test_other_parameters_in_same_root_rejected(clean, tmp_path):
    root = tmp_path / "r"
    shutil.copytree(clean, root)
    with pytest.raises(ValueError, match="other parameters"):
        generate_dataset(root, 1, seed=4, workers=1, progress=False, views=VIEWS)


def test_unknown_category_rejected(tmp_path):
    with pytest.raises(ValueError, match="unknown category 'lamp'"):
        generate_dataset(tmp_path, 1, categories="chair,lamp", progress=False)


def test_split_protocol():
    ids = {"b": [f"{i:02d}" for i in range(20)][::-1], "a": [f"{i:02d}" for i in range(8)], "c": ["x"],
           "d": ["p", "q"]}
    s = split_ids(ids)
    assert s["train"]["b"] == [f"{i:02d}" for i in range(15)]       # 80 % = 16, floor(10 % of 16) = 1 -> val
    assert s["val"]["b"] == ["15"] and s["test"]["b"] == [f"{i:02d}" for i in range(16, 20)]
    assert s["train"]["a"] == [f"{i:02d}" for i in range(5)] and s["val"]["a"] == ["05"]
    assert s["test"]["a"] == ["06", "07"]
    assert s["train"]["c"] == ["x"] and s["val"]["c"] == [] and s["test"]["c"] == []
    assert s["train"]["d"] == ["p"] and s["test"]["d"] == ["q"]
    for k in ids:
        parts = s["train"][k] + s["val"][k] + s["test"][k]
        assert sorted(parts) == sorted(ids[k]) and len(set(parts)) == len(parts)


def test_split_file(clean):
    split = json.loads((clean / "split.json").read_text())
    assert split["seed"] == 3 and "80%" in split["protocol"]
    for synset in CATEGORIES.values():
        assert split["train"][synset] == [model_id(3, synset, 0)]
        assert split["val"][synset] == [] and split["test"][synset] == []


def test_cli(tmp_path):
    main(["--root", str(tmp_path), "--models-per-category", "1", "--seed", "3", "--workers", "1",
          "--categories", "couch", "--views", "1", "--no-progress"])
    assert (tmp_path / "ShapeNetVox32" / "04256520" / model_id(3, "04256520", 0) / "model.binvox").is_file()


def _silhouette_agreement(synset, index, views=12):
    _, cams, images, (occ, translate, scale) = build_model(synset, index, seed=0, views=views)
    c = voxel_centers(translate, scale)
    centres = c[np.argwhere(occ)]
    h = scale / 32
    g = (-1, -1 / 3, 1 / 3, 1)
    corners = np.array([[a, b, d] for a in g for b in g for d in g]) * h / 2
    inside, covered = [], []
    for (az, el, dr), img in zip(cams, images):
        mask = img[..., 3] > 127
        uv = np.clip(np.floor(project_points(centres, az, el, dr)).astype(int), 0, 136)
        inside.append(mask[uv[:, 1], uv[:, 0]].mean())
        foot = np.zeros_like(mask)      # projected voxel footprints, sampled at 64 points per voxel
        for o in corners:
            q = np.clip(np.floor(project_points(centres + o, az, el, dr)).astype(int), 0, 136)
            foot[q[:, 1], q[:, 0]] = True
        covered.append((foot & mask).sum() / mask.sum())
    return float(np.mean(inside)), float(np.mean(covered))


@pytest.mark.parametrize("cat,min_inside", [("car", 0.95), ("couch", 0.95), ("chair", 0.8), ("airplane", 0.75)])
def test_voxels_agree_with_silhouettes(cat, min_inside):
    """Projected voxel centres fall inside the alpha mask (real R2N2: car 0.96, chair 0.97, airplane 0.86;
    thin parts push centres of surface voxels out) and voxel footprints cover the mask."""
    inside, covered = _silhouette_agreement(CATEGORIES[cat], 0)
    assert inside >= min_inside
    assert covered >= 0.99
