"""The memory-mapped rendering cache against the in-memory reference, :func:`build_index`."""

from __future__ import annotations

import os
import pickle
import re
import shutil
import threading

import numpy as np
import pytest
import torch
from PIL import Image

from psvh.data.backgrounds import load_backgrounds
from psvh.data.dataset import ARRAY_FIELDS, R2N2Views, build_index
from psvh.data.r2n2 import R2N2Error, scan_tree
from psvh.data.view_cache import cache_key, cached_index

CATEGORY_OF = {"02958343": 0, "03001627": 1}  # car, chair: the tiny_r2n2 tree


@pytest.fixture
def tree(tiny_r2n2, tmp_path):
    """A private copy of the tiny tree (tests edit it)."""
    root = tmp_path / "tree"
    shutil.copytree(tiny_r2n2, root)
    return root


def _assert_same_index(a, b):
    for name in ARRAY_FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y), name
    assert a.names == b.names


def test_cache_is_bit_identical_to_the_in_memory_index(tree, tmp_path):
    records, _ = scan_tree(tree, list(CATEGORY_OF))
    ref, ref_problems = build_index(records, CATEGORY_OF, views=3, on_bad_file="skip")
    index, problems = cached_index(tree, records, CATEGORY_OF, 3, tmp_path / "cache")
    assert isinstance(index.rgba, np.memmap) and not index.rgba.flags.writeable
    _assert_same_index(ref, index)
    assert problems == ref_problems == []
    photos = load_backgrounds()
    for kwargs in ({"crop_shift": 4, "background_prob": 0.5, "backgrounds": photos, "seed": 7},
                   {"background_prob": 1.0, "backgrounds": photos, "seed": 3, "deterministic": True}):
        a, b = R2N2Views(ref, **kwargs), R2N2Views(index, **kwargs)
        for item in range(len(a)):
            x, y = a[item], b[item]
            assert x.keys() == y.keys() and all(torch.equal(x[k], y[k]) for k in x), item
    # a second call opens the same folder, without rebuilding
    again, _ = cached_index(tree, records, CATEGORY_OF, 3, tmp_path / "cache")
    assert again.source == index.source and len(os.listdir(tmp_path / "cache" / "views")) == 1


def test_bad_files_are_stored_and_the_kept_models_compacted(tree, tmp_path):
    records, _ = scan_tree(tree, list(CATEGORY_OF))
    bad_png = records[1].rendering_dir / records[1].image_names[0]
    bad_png.write_bytes(b"not a png")
    ref, ref_problems = build_index(records, CATEGORY_OF, views=None, on_bad_file="skip")
    index, problems = cached_index(tree, records, CATEGORY_OF, None, tmp_path / "cache")
    assert problems == ref_problems and len(problems) == 1 and str(bad_png) in problems[0].path
    assert len(index) == len(records) - 1
    _assert_same_index(ref, index)
    # reopened from disk (another process, another run): the same problems, counted the same
    _, again = cached_index(tree, records, CATEGORY_OF, None, tmp_path / "cache")
    assert again == ref_problems
    # more views asked for than the models have: every model is a problem, no index, like build_index
    assert cached_index(tree, records, CATEGORY_OF, 9, tmp_path / "cache") == build_index(
        records, CATEGORY_OF, views=9, on_bad_file="skip")


def test_a_tree_edited_after_caching_is_rebuilt(tree, tmp_path):
    records, _ = scan_tree(tree, list(CATEGORY_OF))
    first, _ = cached_index(tree, records, CATEGORY_OF, None, tmp_path / "cache")
    png = records[0].rendering_dir / records[0].image_names[0]
    rgba = np.asarray(Image.open(png).convert("RGBA")).copy()
    rgba[60:70, 60:70] = (255, 0, 0, 255)
    Image.fromarray(rgba).save(png)
    st = os.stat(png)
    os.utime(png, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # a new mtime even on coarse clocks
    second, _ = cached_index(tree, records, CATEGORY_OF, None, tmp_path / "cache")
    assert second.source != first.source
    assert np.array_equal(second.rgba[0, 0], rgba) and not np.array_equal(first.rgba[0, 0], rgba)
    _assert_same_index(build_index(records, CATEGORY_OF)[0], second)


def test_rank_one_waits_for_rank_zero_and_times_out_naming_the_folder(tree, tmp_path):
    records, _ = scan_tree(tree, list(CATEGORY_OF))
    folder = tmp_path / "cache" / "views" / cache_key(tree, records, CATEGORY_OF, None)
    with pytest.raises(R2N2Error, match=re.escape(f"{folder}: rank 0 did not finish the rendering cache in 0 s")):
        cached_index(tree, records, CATEGORY_OF, None, tmp_path / "cache", rank=1, timeout_s=0.2, poll_s=0.05)
    assert not folder.exists()  # rank 1 never builds
    result = {}
    waiter = threading.Thread(target=lambda: result.setdefault("index", cached_index(
        tree, records, CATEGORY_OF, None, tmp_path / "cache", rank=1, timeout_s=60, poll_s=0.05)[0]))
    waiter.start()
    built, _ = cached_index(tree, records, CATEGORY_OF, None, tmp_path / "cache", rank=0)
    waiter.join(60)
    assert result["index"].source == built.source == str(folder)
    _assert_same_index(built, result["index"])


def test_pickling_for_workers_sends_the_folder_not_the_arrays(tree, tmp_path):
    records, _ = scan_tree(tree, list(CATEGORY_OF))
    index, _ = cached_index(tree, records, CATEGORY_OF, None, tmp_path / "cache")
    ds = R2N2Views(index, crop_shift=2)
    blob = pickle.dumps(ds)
    assert len(blob) < index.rgba.nbytes / 20 and len(blob) < 64 * 1024
    copy = pickle.loads(blob)
    assert isinstance(copy.index.rgba, np.memmap) and copy.index.rgba.filename == index.rgba.filename
    for item in (0, len(ds) - 1):
        assert all(torch.equal(copy[item][k], ds[item][k]) for k in ds[item])
    # an in-memory index still pickles its arrays (nothing to reopen)
    ref, _ = build_index(records, CATEGORY_OF)
    assert len(pickle.dumps(ref)) > ref.rgba.nbytes
