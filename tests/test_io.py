"""psvh.io: atomic writes leave the old file on an error, and PNGs read back as the pixels written."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from psvh.io import atomic_open, atomic_write_png, atomic_write_text


def test_an_error_inside_the_block_keeps_the_old_file_and_leaves_no_temp(tmp_path):
    path = tmp_path / "metrics.json"
    atomic_write_text(path, "old")
    with pytest.raises(RuntimeError):
        with atomic_open(path) as fh:
            fh.write(b"half of the new")
            raise RuntimeError("killed")
    assert path.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json"]


def test_png_reads_back_grey_rgb_and_pil_and_is_byte_identical(tmp_path):
    rng = np.random.default_rng(0)
    grey = rng.integers(0, 256, (5, 7), dtype=np.uint8)
    rgb = rng.integers(0, 256, (5, 7, 3), dtype=np.uint8)
    for name, image, expected, mode in (("g.png", grey, grey, "L"), ("c.png", rgb, rgb, "RGB"),
                                        ("p.png", Image.fromarray(rgb), rgb, "RGB")):
        atomic_write_png(tmp_path / name, image)
        with Image.open(tmp_path / name) as back:
            assert back.mode == mode
            np.testing.assert_array_equal(np.asarray(back), expected)
    first = (tmp_path / "c.png").read_bytes()
    atomic_write_png(tmp_path / "c.png", rgb)
    assert (tmp_path / "c.png").read_bytes() == first
    atomic_write_png(tmp_path / "o.png", rgb, optimize=True)
    np.testing.assert_array_equal(np.asarray(Image.open(tmp_path / "o.png")), rgb)
