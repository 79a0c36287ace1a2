"""psvh.data.example_meshes: generated objects as mesh files that psvh.data.prepare reads with their colours."""

from __future__ import annotations

import numpy as np
import pytest

from psvh.data.example_meshes import example_mesh, main, write_example_meshes
from psvh.data.mesh_files import load_mesh
from psvh.data.shapes import generate_shape


def test_a_file_holds_the_generated_object_its_frame_and_its_part_colours(tmp_path):
    (path,) = write_example_meshes(tmp_path, "chair", count=1, seed=3)
    meshes, colours = load_mesh(path)
    rng = np.random.default_rng(np.random.SeedSequence([3, 2, 17]))        # the stream the writer draws from
    shape = generate_shape("chair", rng)
    vertices = np.concatenate([m.vertices for m in meshes])
    np.testing.assert_allclose(vertices.min(0), shape.bounds[0], atol=1e-6)   # ShapeNet v1's frame, as generated
    np.testing.assert_allclose(vertices.max(0), shape.bounds[1], atol=1e-6)
    assert np.linalg.norm(np.ptp(vertices, axis=0)) == pytest.approx(1.0, abs=1e-6)
    faces = np.concatenate(colours)
    assert len(faces) == sum(len(p.faces) for p in shape.parts)
    expected = np.concatenate([np.tile(np.rint(c * 255) / 255, (len(p.faces), 1))
                               for p, c in zip(shape.parts, shape.colors)])
    np.testing.assert_allclose(faces, expected, atol=1e-9)                  # each part's colour, in order


def test_same_seed_same_bytes_other_seed_other_objects(tmp_path):
    a = [p.read_bytes() for p in write_example_meshes(tmp_path / "a", "car", count=2, seed=0, fmt="ply")]
    b = [p.read_bytes() for p in write_example_meshes(tmp_path / "b", "car", count=2, seed=0, fmt="ply")]
    c = [p.read_bytes() for p in write_example_meshes(tmp_path / "c", "car", count=2, seed=1, fmt="ply")]
    assert a == b and a[0] != a[1] and a[0] != c[0]


def test_cli_writes_and_refuses_bad_arguments(tmp_path, capsys):
    assert main([str(tmp_path), "--category", "airplane", "--count", "2", "--format", "obj"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["airplane_000.obj", "airplane_001.obj"]
    assert "python -m psvh.data.prepare" in capsys.readouterr().out
    assert main([str(tmp_path), "--category", "airplane", "--count", "0"]) == 2
    with pytest.raises(SystemExit):
        main([str(tmp_path), "--category", "lamp"])
    with pytest.raises(ValueError, match="unknown format"):
        write_example_meshes(tmp_path, "car", fmt="fbx")
    assert len(example_mesh("couch", np.random.default_rng(0)).faces) > 0
