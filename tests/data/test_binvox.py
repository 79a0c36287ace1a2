"""psvh.data.binvox: round trips, the x-z-y axis order against a hand-built file, the real R2N2 files."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from psvh.data.binvox import BinvoxError, binvox_to_bytes, read_binvox, write_binvox

HEADER_END = b"data\n"


def _hand_file(dim: int, runs: list[tuple[int, int]], translate="0 0 0", scale="1") -> bytes:
    header = f"#binvox 1\ndim {dim} {dim} {dim}\ntranslate {translate}\nscale {scale}\ndata\n".encode()
    return header + bytes(b for run in runs for b in run)


def _data_bytes(raw: bytes) -> bytes:
    return raw[raw.index(HEADER_END) + len(HEADER_END):]


def test_write_read_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    occupancy = rng.random((32, 32, 32)) < 0.3
    occupancy[:, :8] = False  # long empty runs (> 255) too
    translate = np.array([-0.175853, -0.432874, -0.178012])
    path = tmp_path / "sub" / "model.binvox"
    write_binvox(path, occupancy, translate, 0.865748)
    voxels = read_binvox(path)
    assert voxels.occupancy.dtype == bool and voxels.occupancy.shape == (32, 32, 32)
    np.testing.assert_array_equal(voxels.occupancy, occupancy)
    np.testing.assert_allclose(voxels.translate, translate)
    assert voxels.scale == pytest.approx(0.865748)
    assert voxels.resolution == 32
    assert voxels.origin == pytest.approx(-0.432874)
    assert voxels.center_offset == pytest.approx(-0.432874 + 0.865748 / 2)
    assert not list(path.parent.glob(".*.tmp"))  # the atomic write left no temp file behind


def test_axis_order_against_hand_built_file(tmp_path):
    # binvox stores x-z-y with y fastest: voxel [x=1, y=2, z=3] of a 4³ grid is at flat index 1·16 + 3·4 + 2
    index = 1 * 16 + 3 * 4 + 2
    raw = _hand_file(4, [(0, index), (1, 1), (0, 64 - index - 1)], translate="-0.5 -0.25 -0.5", scale="1.5")
    path = tmp_path / "one.binvox"
    path.write_bytes(raw)
    voxels = read_binvox(path, resolution=4)
    expected = np.zeros((4, 4, 4), dtype=bool)
    expected[1, 2, 3] = True
    np.testing.assert_array_equal(voxels.occupancy, expected)
    assert voxels.origin == -0.5 and voxels.scale == 1.5 and voxels.center_offset == 0.25
    # and the writer produces exactly those run-length bytes
    assert _data_bytes(binvox_to_bytes(expected, [-0.5, -0.25, -0.5], 1.5)) == _data_bytes(raw)


def test_axis_order_of_a_slab(tmp_path):
    # the first 16 stored voxels (x-z-y order, y fastest) are x = 0 with every z and y
    raw = _hand_file(4, [(1, 16), (0, 48)])
    path = tmp_path / "slab.binvox"
    path.write_bytes(raw)
    occupancy = read_binvox(path, resolution=4).occupancy
    assert occupancy[0].all() and not occupancy[1:].any()  # the whole x = 0 slab


def test_real_files_reencode_identically(real_r2n2_root):
    paths = sorted((real_r2n2_root / "ShapeNetVox32").glob("*/*/model.binvox"))
    assert len(paths) == 7
    for path in paths:
        voxels = read_binvox(path)
        assert voxels.resolution == 32
        assert 200 < voxels.occupancy.sum() < 32**3 / 2
        # R2N2 grids are cubes centred on the origin (SPEC §6)
        assert abs(voxels.center_offset) < 0.01, path
        assert 0.5 < voxels.scale < 1.0, path
        raw = path.read_bytes()
        assert _data_bytes(binvox_to_bytes(voxels.occupancy, voxels.translate, voxels.scale)) == _data_bytes(raw)


def test_real_grid_scales(real_r2n2_root):
    root = real_r2n2_root / "ShapeNetVox32"
    assert read_binvox(root / "03001627/real_chair_0/model.binvox").scale == pytest.approx(0.87, abs=0.01)
    assert read_binvox(root / "02691156/real_airplane_0/model.binvox").scale == pytest.approx(0.69, abs=0.01)


def test_truncated_file_names_the_path(tmp_path):
    raw = binvox_to_bytes(np.random.default_rng(1).random((32, 32, 32)) < 0.5, [0, 0, 0], 1.0)
    path = tmp_path / "truncated.binvox"
    path.write_bytes(raw[: len(raw) - 200])
    with pytest.raises(BinvoxError, match=re.escape(str(path)) + ".*truncated"):
        read_binvox(path)


def test_odd_length_data_raises(tmp_path):
    path = tmp_path / "odd.binvox"
    path.write_bytes(_hand_file(4, [(0, 64)]) + b"\x01")
    with pytest.raises(BinvoxError, match=re.escape(str(path))):
        read_binvox(path, resolution=4)


def test_wrong_resolution_names_the_path(tmp_path):
    path = tmp_path / "small.binvox"
    write_binvox(path, np.ones((16, 16, 16), dtype=bool), [0, 0, 0], 1.0)
    with pytest.raises(BinvoxError, match=re.escape(str(path)) + r".*expected a 32³ grid"):
        read_binvox(path)
    assert read_binvox(path, resolution=None).occupancy.all()


def test_non_cubic_and_garbage_files_raise(tmp_path):
    path = tmp_path / "box.binvox"
    path.write_bytes(b"#binvox 1\ndim 4 4 2\ntranslate 0 0 0\nscale 1\ndata\n" + bytes([0, 32]))
    with pytest.raises(BinvoxError, match=re.escape(str(path)) + ".*cubic"):
        read_binvox(path, resolution=None)
    garbage = tmp_path / "garbage.binvox"
    garbage.write_bytes(b"\x89PNG not a binvox file")
    with pytest.raises(BinvoxError, match=re.escape(str(garbage)) + ".*not a valid binvox"):
        read_binvox(garbage)
    missing = tmp_path / "missing.binvox"
    with pytest.raises(BinvoxError, match=re.escape(str(missing)) + ".*cannot read"):
        read_binvox(missing)


def test_writer_rejects_non_cubic(tmp_path):
    with pytest.raises(ValueError, match=r"cubic 3-D array, got shape \(4, 4, 2\)"):
        write_binvox(Path(tmp_path) / "x.binvox", np.zeros((4, 4, 2), dtype=bool), [0, 0, 0], 1.0)
