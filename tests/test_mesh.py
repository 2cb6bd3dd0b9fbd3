import numpy as np
import pytest
from mpeg4face.decoder.face import mesh as M


def _sphere(n=24):
    # UV sphere, outward counter-clockwise triangles
    th = np.linspace(0, np.pi, n + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, 2 * n, endpoint=False)
    pts = [(0, 1, 0)] + [(np.sin(t) * np.cos(p), np.cos(t), np.sin(t) * np.sin(p)) for t in th for p in ph] + [(0, -1, 0)]
    m = len(ph)
    tris = []
    for j in range(m):
        tris.append((0, 1 + (j + 1) % m, 1 + j))
    for i in range(len(th) - 1):
        for j in range(m):
            a, b = 1 + i * m + j, 1 + i * m + (j + 1) % m
            c, d = a + m, b + m
            tris += [(a, b, d), (a, d, c)]
    last = len(pts) - 1
    base = 1 + (len(th) - 1) * m
    for j in range(m):
        tris.append((last, base + j, base + (j + 1) % m))
    return np.asarray(pts, float), np.asarray(tris)


def test_vertex_normals_of_a_sphere_point_outwards():
    p, t = _sphere()
    vol = sum(np.dot(p[a], np.cross(p[b], p[c])) for a, b, c in t)
    assert vol > 0
    n = M.VertexNormals(t, len(p))(p)
    assert n.dtype == np.float32
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    assert np.min(np.einsum("ij,ij->i", n, p)) > 0.99


def test_vertex_normals_follow_the_pose():
    p, t = _sphere()
    vn = M.VertexNormals(t, len(p))
    squashed = p * (1.0, 0.2, 1.0)
    n = vn(squashed)
    # on a flattened sphere the normals near the equator tilt towards +-y less than the poles
    assert abs(n[0, 1]) > 0.99
    assert not np.allclose(n, vn(p), atol=1e-3)


def test_isolated_vertex_gets_a_finite_normal():
    p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5.0]])
    n = M.VertexNormals(np.array([[0, 1, 2]]), 4)(p)
    assert np.all(np.isfinite(n)) and np.allclose(n[:3], (0, 0, 1))


@pytest.mark.parametrize("scale", [1e15, 1e18, 1.0])
def test_vertex_normals_of_a_huge_mesh_are_those_of_the_mesh(head, scale):
    """Normals do not depend on the scale: the generic head scaled to 1e15 (1e18: every
    coordinate up to about 1e19) has the normals it has at its own size, unit length
    and finite, in float32 (whose squared lengths overflow beyond about 1e19)."""
    vn = M.VertexNormals(head.triangles, head.n_vertices)
    p = head.positions.astype(np.float32)
    ref = vn(p)
    big = vn(p * np.float32(scale))
    assert big.dtype == np.float32 and np.isfinite(big).all()
    assert np.allclose(np.linalg.norm(big, axis=1), 1.0, atol=1e-5)
    assert np.allclose(big, ref, atol=2e-3)
    # and far from the origin: a sphere of radius 1e15 centred 1e18 away is still finite
    s, t = _sphere()
    n = M.VertexNormals(t, len(s))((s * 1e15 + (1e18, -1e18, 1e18)).astype(np.float32))
    assert np.isfinite(n).all() and np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)


def test_triangulate_and_boundaries_of_a_grid():
    quads = [[0, 1, 4, 3], [1, 2, 5, 4]]
    t = M.triangulate(quads)
    assert t.shape == (4, 3)
    loops = M.boundary_loops(t)
    assert len(loops) == 1 and sorted(loops[0].tolist()) == [0, 1, 2, 3, 4, 5]
    p, ts = _sphere(8)
    assert M.boundary_loops(ts) == []


def test_mirror_map():
    p = np.array([[0.5, 0, 0], [-0.5, 0, 0], [0, 1, 0], [0.3, 2, 0]])
    m = M.mirror_map(p, 1e-6)
    assert m.tolist() == [1, 0, 2, -1]


def test_ray_hits():
    p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0], [0, 0, -1], [1, 0, -1], [0, 1, -1.0]])
    t = np.array([[0, 1, 2], [3, 4, 5]])
    dist, tri, bary = M.ray_hits(p, t, [(0.25, 0.25, 5), (3, 3, 5)], (0, 0, -1))
    assert tri.tolist() == [0, -1]
    assert dist[0] == pytest.approx(5.0) and np.isinf(dist[1])
    assert np.allclose(bary[0] @ p[t[0]], (0.25, 0.25, 0))


def test_quad_edge_loops():
    # a 4x4 torus-like ring of quads: a closed loop around
    n = 6
    quads = [[i, (i + 1) % n, n + (i + 1) % n, n + i] for i in range(n)]
    quads += [[n + i, n + (i + 1) % n, 2 * n + (i + 1) % n, 2 * n + i] for i in range(n)]
    topo = M.QuadTopology(quads)
    loop = topo.loop(n, n + 1)
    assert loop[0] == loop[-1] and sorted(loop[:-1]) == list(range(n, 2 * n))


def test_face_normals_are_the_cross_products_of_their_edges(head):
    """The per-coordinate gathering gives np.cross of the edges exactly, in float32 and
    float64, on a deformed head."""
    rng = np.random.default_rng(3)
    t = head.triangles
    for dtype in (np.float32, np.float64):
        p = (head.positions + rng.normal(0, 0.05, head.positions.shape)).astype(dtype)
        a = p[t[:, 0]]
        got = head.normals.face_normals(p)
        assert got.dtype == dtype
        assert np.array_equal(got, np.cross(p[t[:, 1]] - a, p[t[:, 2]] - a))
