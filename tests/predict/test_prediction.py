"""``psvh.predict.prediction``: marching cubes in the unit grid, closed at the boundary; one mesh per threshold."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from psvh.predict.images import Prepared
from psvh.predict.prediction import Prediction, probabilities_to_mesh


def test_marching_cubes_sphere_closed_in_unit_grid():
    radius = 0.3
    axis = (np.arange(32) + 0.5) / 32 - 0.5
    q = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1)
    centre = np.array([0.05, 0.0, -0.1])      # off-centre: checks the [x, y, z] axis mapping
    probs = 1.0 / (1.0 + np.exp(-(radius - np.linalg.norm(q - centre, axis=-1)) * 64.0))
    mesh = probabilities_to_mesh(probs.astype(np.float32), 0.4)
    assert mesh.is_watertight and mesh.volume > 0
    np.testing.assert_allclose(mesh.bounds, [centre - radius, centre + radius], atol=1.5 / 32)
    assert mesh.volume == pytest.approx(4 / 3 * math.pi * radius ** 3, rel=0.1)
    # a grid that touches the boundary still closes (padding)
    assert probabilities_to_mesh(np.ones((32, 32, 32), np.float32), 0.4).is_watertight
    assert probabilities_to_mesh(np.zeros((32, 32, 32), np.float32), 0.4) is None


def test_single_voxel_is_an_octahedron_at_its_centre():
    """One voxel of p = 1 among zeros: the 0.4 level crosses each of its 6 edges 0.6 voxel from the centre."""
    probs = np.zeros((8, 8, 8), np.float32)
    probs[2, 5, 6] = 1.0
    mesh = probabilities_to_mesh(probs, 0.4)
    centre = (np.array([2, 5, 6]) + 0.5) / 8 - 0.5
    assert len(mesh.vertices) == 6 and len(mesh.faces) == 8 and mesh.volume > 0
    offsets = np.sort(np.abs(mesh.vertices - centre).sum(axis=1))
    np.testing.assert_allclose(offsets, 0.6 / 8, rtol=1e-5)


def test_mesh_rejects_a_non_cubic_grid():
    with pytest.raises(ValueError, match=r"probs must be \(D, D, D\), got \(4, 4, 5\)"):
        probabilities_to_mesh(np.zeros((4, 4, 5), np.float32))


def test_prediction_mesh_is_computed_once_per_threshold():
    probs = np.zeros((8, 8, 8), np.float32)
    probs[3:5, 3:5, 3:5] = 0.5
    prep = Prepared(torch.ones(3, 128, 128), torch.eye(3), [0, 0, 128, 128], (128, 128))
    pred = Prediction(Path("x.png"), prep, probs, np.zeros((128, 128), np.float32), np.zeros(6, np.float32),
                      np.eye(3, dtype=np.float32), np.zeros(3, np.float32))
    assert pred.mesh(0.4) is pred.mesh(0.4)
    assert pred.mesh(0.6) is None                           # nothing reaches 0.6
    assert int(pred.occupied(0.4).sum()) == 8 and not pred.occupied(0.6).any()
