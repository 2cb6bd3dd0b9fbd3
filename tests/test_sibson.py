"""Sibson coordinates: exact properties and an independent Monte-Carlo check."""
import numpy as np
import pytest
from mpeg4face.decoder.personalise.sibson import VoronoiCells, sibson_coordinates
from scipy.spatial import cKDTree


@pytest.fixture(scope="module")
def setup():
    rng = np.random.default_rng(11)
    inner = rng.uniform(-1, 1, (40, 3))
    cage = np.array([[i, j, k] for i in (-3, 3) for j in (-3, 3) for k in (-3, 3)], float)
    points = np.r_[inner, cage]
    cells = VoronoiCells(points)
    queries = rng.uniform(-0.9, 0.9, (400, 3))
    return points, cells, queries, sibson_coordinates(cells, queries)


def test_partition_of_unity_positivity_and_linear_precision(setup):
    points, cells, queries, W = setup
    assert W.shape == (len(queries), len(points))
    assert W.data.min() >= 0
    assert np.allclose(np.asarray(W.sum(axis=1)).ravel(), 1.0, atol=1e-12)
    assert np.abs(W @ points - queries).max() < 1e-9
    # any affine function is reproduced
    A, b = np.array([[1.0, -2.0, 0.5], [0.3, 0.1, 4.0]]), np.array([0.7, -1.0])
    assert np.abs(W @ (points @ A.T + b) - (queries @ A.T + b)).max() < 1e-9


def test_unit_coordinate_at_a_control_point(setup):
    points, cells, _, _ = setup
    W = sibson_coordinates(cells, points[:10]).toarray()
    assert np.allclose(W[:, :10], np.eye(10)) and np.allclose(W[:, 10:], 0)
    # and continuity: a point very close to a control point is almost all its own
    near = sibson_coordinates(cells, points[:3] + 1e-6).toarray()
    assert np.all(near[np.arange(3), np.arange(3)] > 0.999)


def test_only_natural_neighbours_take_part(setup):
    points, cells, queries, W = setup
    nnz = np.diff(W.indptr)
    assert 4 <= nnz.min() and nnz.max() < 40


def test_against_monte_carlo_volume_stealing(setup):
    points, cells, queries, W = setup
    rng = np.random.default_rng(5)
    tree = cKDTree(points)
    for q in range(5):
        x = queries[q]
        lam = W[q].toarray().ravel()
        reach = np.linalg.norm(points[lam > 0] - x, axis=1).max()
        y = x + rng.uniform(-reach, reach, (800000, 3))
        d_own, owner = tree.query(y)
        stolen = np.linalg.norm(y - x, axis=1) < d_own
        counts = np.bincount(owner[stolen], minlength=len(points))
        mc = counts / counts.sum()
        assert np.abs(mc - lam).max() < 0.025, (q, np.abs(mc - lam).max())
