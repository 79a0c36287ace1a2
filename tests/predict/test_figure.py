"""``python -m psvh.predict.figure``: the cells, the grid, and the command on an untrained checkpoint."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from PIL import Image

from psvh.predict.figure import (BOX_RGB, GAP, assemble, column_labels, draw_box, main, mesh_cell, photo_cell,
                                 row_cells)

WHITE = (255, 255, 255)


def test_draw_box_colours_the_border_pixels_only():
    image = Image.new("RGB", (20, 16), (100, 100, 100))
    out = np.asarray(draw_box(image, [3, 4, 13, 12], width=2))
    border = np.zeros((16, 20), bool)
    border[4:12, 3:13] = True
    border[6:10, 5:11] = False      # the interior: x 5…10, y 6…9 (2 px in from x0 = 3, y0 = 4, x1 − 1 = 12, y1 − 1 = 11)
    assert (out[border] == BOX_RGB).all()
    assert (out[~border] == 100).all()
    assert out[4, 3].tolist() == list(BOX_RGB) and out[11, 12].tolist() == list(BOX_RGB)
    assert out[5, 5].tolist() == list(BOX_RGB) and out[6, 5].tolist() == [100] * 3   # (row, column)
    assert out[3, 3].tolist() == [100] * 3 and out[12, 13].tolist() == [100] * 3
    assert np.asarray(image).max() == 100   # the input is not drawn on


def test_photo_cell_shows_a_square_reaching_outside_the_photo():
    photo = Image.new("RGB", (100, 50), (0, 0, 255))
    cell = np.asarray(photo_cell(photo, [0, -25, 100, 75], 100))   # the square: the photo padded above and below
    assert cell.shape == (100, 100, 3)
    assert cell[0, 50].tolist() == list(BOX_RGB) and cell[99, 50].tolist() == list(BOX_RGB)
    assert cell[50, 0].tolist() == list(BOX_RGB) and cell[50, 99].tolist() == list(BOX_RGB)
    assert cell[50, 50].tolist() == [0, 0, 255]         # the photo in the middle
    assert cell[10, 50].tolist() == list(WHITE)          # the square's part outside it is white


def test_mesh_cell_renders_a_box_on_white():
    box = trimesh.creation.box(extents=(0.6, 0.4, 0.5))
    for distance in (None, 1.2):
        cell = np.asarray(mesh_cell(box, 64, 45.0, 25.0, distance))
        assert cell.shape == (64, 64, 3)
        assert (cell[24:40, 24:40] < 250).all()                             # the object in the middle, shaded
        for corner in (cell[0, 0], cell[0, -1], cell[-1, 0], cell[-1, -1]):
            assert corner.tolist() == list(WHITE)


@pytest.mark.parametrize("mesh", [None, trimesh.Trimesh()])
def test_an_empty_mesh_is_a_white_cell_saying_so(mesh):
    cell = np.asarray(mesh_cell(mesh, 64))
    assert cell.shape == (64, 64, 3)
    assert (cell[:4] == 255).all() and (cell[-4:] == 255).all()
    assert (cell[24:40] < 200).any()                                          # the text "empty"


def test_assemble_places_rows_in_blocks_under_a_header():
    colours = [(255, 0, 0), (0, 255, 0), (0, 0, 255)]
    rows = [[Image.new("RGB", (40, 40), colour)] * 4 for colour in colours]
    grid = np.asarray(assemble(rows, column_labels(45, 25), rows_per_block=2))
    block = 4 * 40 + 3 * GAP
    header = 14                                                               # max(14, 40 // 8)
    assert grid.shape == (header + 2 * 40 + GAP, 2 * block + 4 * GAP, 3)
    x2 = block + 4 * GAP                                                      # the second block
    for c in range(4):
        assert grid[header + 20, c * (40 + GAP) + 20].tolist() == list(colours[0])
        assert grid[header + 40 + GAP + 20, c * (40 + GAP) + 20].tolist() == list(colours[1])
        assert grid[header + 20, x2 + c * (40 + GAP) + 20].tolist() == list(colours[2])
    assert (grid[header + 40 + GAP:, x2:] == 255).all()                      # no fourth row
    assert (grid[:header] < 128).any() and (grid[:header, x2:] < 128).any()  # a header over each block
    assert np.asarray(assemble(rows[:1], None)).shape == (40, block, 3)
    with pytest.raises(ValueError):
        assemble([rows[0], rows[1][:3]])


def test_command_writes_the_grid_and_reuses_the_pipelines_crop(tmp_path, checkpoint, model, capsys):
    from psvh.predict.reconstruct import crop_photos
    from psvh.predict.images import read_photo

    rgba = np.zeros((160, 120, 4), np.uint8)
    rgba[40:120, 30:90] = (200, 50, 50, 255)
    Image.fromarray(rgba).save(tmp_path / "cutout.png")                      # alpha crop [1, 16, 118, 133]
    noise = np.random.default_rng(0).integers(0, 255, (64, 96, 3), dtype=np.uint8)
    Image.fromarray(noise).save(tmp_path / "noise.png")                      # centre crop [16, 0, 80, 64]
    out, work = tmp_path / "fig" / "grid.png", tmp_path / "work"
    rc = main([str(tmp_path / "cutout.png"), str(tmp_path / "noise.png"), "--ckpt", str(checkpoint), "--out",
               str(out), "--workdir", str(work), "--cell", "128", "--device", "cpu"])
    assert rc == 0, capsys.readouterr().err
    with Image.open(out) as grid:
        assert grid.size == (4 * 128 + 3 * GAP, 16 + 2 * 128 + GAP)          # 2 rows × 4 columns, header 128 // 8
    for name in ("cutout", "noise"):
        cells = row_cells(work, name, 128)
        assert [c.size for c in cells] == [(128, 128)] * 4
        prep = crop_photos(model, [read_photo(tmp_path / f"{name}.png")])[0]
        expected = (prep.image.permute(1, 2, 0).numpy() * 255.0 + 0.5).astype(np.uint8)
        assert np.array_equal(np.asarray(cells[1]), expected)                 # the network input, as predicted
        assert (np.asarray(cells[3])[48:80, 48:80] < 250).all()               # V⁺ is non-empty: a mesh
    assert main(["x.png", "--out", str(out), "--cell", "8"]) == 2
