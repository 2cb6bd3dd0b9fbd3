"""Triangle-mesh helpers in plain numpy: triangulation, normals, edges, loops, symmetry.

Nothing here knows about faces or MPEG-4; it is the geometric core that the head model,
the personalisation and the renderer share.  Positions are ``(N, 3)`` arrays in model
units; triangles are ``(T, 3)`` integer arrays of vertex indices, counter-clockwise when
seen from outside.
"""
from __future__ import annotations

from collections import defaultdict
from typing import Iterable, Sequence

import numpy as np


def triangulate(polygons: Iterable[Sequence[int]]) -> np.ndarray:
    """Fan-triangulate polygons (quads become two triangles) into a ``(T, 3)`` array."""
    polys = [list(p) for p in polygons]
    lengths = np.fromiter((len(p) for p in polys), np.int64, len(polys))
    corners = np.fromiter((i for p in polys for i in p), np.int64, int(lengths.sum()))
    return fan_triangles(corners, lengths)


def fan_triangles(corners: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """The same for polygons laid end to end: ``corners`` holds each polygon's corners
    in turn, ``lengths`` their counts.  Each polygon fans out of its first corner,
    ``(p0, pk, pk+1)``, polygon by polygon (vectorised: no loop per triangle)."""
    corners = np.asarray(corners, np.int64)
    lengths = np.asarray(lengths, np.int64)
    if len(lengths) == 0:
        return np.zeros((0, 3), np.int64)
    first = np.repeat(np.cumsum(lengths) - lengths, lengths)     # where each corner's polygon begins
    offset = np.arange(len(corners)) - first                      # the corner's place in its polygon
    at = np.flatnonzero((offset >= 1) & (offset <= np.repeat(lengths, lengths) - 2))
    return np.stack([corners[first[at]], corners[at], corners[at + 1]], axis=1)


#: poses whose largest coordinate exceeds this are scaled down before their normals are computed
_SCALE_ABOVE = 2.0 ** 16


class VertexNormals:
    """Area-weighted per-vertex normals, recomputed cheaply for every new pose.

    The scatter of triangle normals onto vertices is a sparse ``(N, T)`` incidence
    matrix built once, so a call is three gathers, a cross product and one sparse
    product: no Python loop over vertices.

    >>> vn = VertexNormals(triangles, len(positions))
    >>> normals = vn(positions)            # (N, 3) float32, unit length
    """

    def __init__(self, triangles: np.ndarray, n_vertices: int):
        from scipy.sparse import csr_matrix

        tri = np.ascontiguousarray(triangles, dtype=np.intp)
        if tri.ndim != 2 or tri.shape[1] != 3:
            raise ValueError("triangles must be (T, 3)")
        self.triangles = tri
        self._corners = tuple(np.ascontiguousarray(tri[:, k]) for k in range(3))
        self.n_vertices = int(n_vertices)
        t = len(tri)
        self._incidence = csr_matrix((np.ones(3 * t, np.float32), (tri.ravel(), np.repeat(np.arange(t), 3))),
                                     shape=(self.n_vertices, t))

    def face_normals(self, positions: np.ndarray) -> np.ndarray:
        """Un-normalised triangle normals (length = twice the area)."""
        # coordinate by coordinate: gathering from contiguous rows is several times
        # faster than gathering (T, 3) rows (the same arithmetic as np.cross, bit for bit)
        x, y, z = np.ascontiguousarray(np.asarray(positions).T)
        t0, t1, t2 = self._corners
        ax, ay, az = x[t0], y[t0], z[t0]
        ux, uy, uz = x[t1] - ax, y[t1] - ay, z[t1] - az
        vx, vy, vz = x[t2] - ax, y[t2] - ay, z[t2] - az
        out = np.empty((len(t0), 3), x.dtype)
        out[:, 0] = uy * vz - uz * vy
        out[:, 1] = uz * vx - ux * vz
        out[:, 2] = ux * vy - uy * vx
        return out

    def __call__(self, positions: np.ndarray, dtype=np.float32) -> np.ndarray:
        pos = np.asarray(positions, dtype=dtype)
        if len(pos):
            # Normals do not depend on the mesh's scale, but its squared lengths would
            # overflow float32 for coordinates beyond about 1e9: a large pose is first
            # scaled by a power of two (exact) to at most 1 (two reductions on the
            # common path; an ordinary pose is left as it is, bit for bit)
            big = float(max(pos.max(), -pos.min()))
            if _SCALE_ABOVE < big < np.inf:
                pos = pos * pos.dtype.type(2.0 ** -np.frexp(big)[1])
        out = np.asarray(self._incidence.astype(dtype, copy=False) @ self.face_normals(pos), dtype=dtype)
        length = np.sqrt(np.einsum("ij,ij->i", out, out))
        bad = ~(length > 1e-20)
        length[bad] = 1.0
        out /= length[:, None]
        out[bad] = (0.0, 0.0, 1.0)          # isolated or degenerate vertices
        return out


def edges_of(triangles: np.ndarray) -> np.ndarray:
    """Unique undirected edges ``(E, 2)`` (smaller index first)."""
    e = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]).astype(np.int64)
    if len(e) == 0:
        return np.zeros((0, 2), np.int64)
    e.sort(axis=1)
    base = int(e.max()) + 1
    key = np.unique(e[:, 0] * base + e[:, 1])          # a 1-D key sorts far faster than rows
    return np.stack([key // base, key % base], axis=1)


def boundary_edges(triangles: np.ndarray) -> np.ndarray:
    """Directed edges used by exactly one triangle, oriented as in that triangle."""
    d = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    key = np.sort(d, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return d[counts[inverse.ravel()] == 1]


def boundary_loops(triangles: np.ndarray) -> list[np.ndarray]:
    """Closed boundary loops, each an array of vertex indices in triangle orientation."""
    nxt: dict[int, int] = {}
    for a, b in boundary_edges(triangles):
        nxt[int(a)] = int(b)
    loops = []
    seen: set[int] = set()
    for start in list(nxt):
        if start in seen:
            continue
        loop = [start]
        seen.add(start)
        v = nxt[start]
        while v != start and v not in seen and v in nxt:
            loop.append(v)
            seen.add(v)
            v = nxt[v]
        loops.append(np.asarray(loop, dtype=np.int64))
    return loops


def neighbours(triangles: np.ndarray, n_vertices: int) -> list[np.ndarray]:
    """Sorted one-ring neighbour indices of every vertex."""
    nb: list[set[int]] = [set() for _ in range(n_vertices)]
    for a, b in edges_of(triangles):
        nb[int(a)].add(int(b))
        nb[int(b)].add(int(a))
    return [np.asarray(sorted(s), dtype=np.int64) for s in nb]


def mirror_map(positions: np.ndarray, tolerance: float) -> np.ndarray:
    """For each vertex, the index of the vertex at ``(-x, y, z)``, or -1 if none is
    within ``tolerance`` (model units)."""
    from scipy.spatial import cKDTree

    tree = cKDTree(positions)
    mirrored = positions * np.array([-1.0, 1.0, 1.0])
    dist, idx = tree.query(mirrored)
    idx = np.where(dist <= tolerance, idx, -1)
    return idx.astype(np.int64)


class QuadTopology:
    """Edge loops of a quad mesh (used to find lip and eyelid contours).

    An edge loop continues through each valence-4 vertex along the edge that shares no
    face with the incoming edge.
    """

    def __init__(self, quads: Sequence[Sequence[int]]):
        self.edge_faces: dict[frozenset, list[int]] = defaultdict(list)
        self.vertex_neighbours: dict[int, set[int]] = defaultdict(set)
        for fi, q in enumerate(quads):
            n = len(q)
            for k in range(n):
                a, b = int(q[k]), int(q[(k + 1) % n])
                self.edge_faces[frozenset((a, b))].append(fi)
                self.vertex_neighbours[a].add(b)
                self.vertex_neighbours[b].add(a)

    def loop(self, a: int, b: int, max_length: int = 10000) -> list[int]:
        """The edge loop that starts along ``a -> b``; closed loops end with ``a`` again."""
        path = [int(a), int(b)]
        while len(path) < max_length:
            prev, cur = path[-2], path[-1]
            nb = self.vertex_neighbours[cur]
            if len(nb) != 4:
                break
            faces = set(self.edge_faces[frozenset((prev, cur))])
            cand = [n for n in nb if n != prev and not (set(self.edge_faces[frozenset((cur, n))]) & faces)]
            if len(cand) != 1:
                break
            path.append(cand[0])
            if cand[0] == path[0]:
                break
        return path


def ray_hits(positions: np.ndarray, triangles: np.ndarray, origins: np.ndarray,
             direction: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest hit of each ray ``origins[i] + t * direction`` (t > 0) with the triangles.

    Returns ``(t, triangle, barycentric)``: ``t`` is ``inf`` and ``triangle`` is -1 for a
    miss; ``barycentric`` holds the weights of the triangle's three corners.  Vectorised
    over triangles (Moller-Trumbore); loops over rays, so meant for tens of rays, not
    millions.
    """
    origins = np.atleast_2d(np.asarray(origins, dtype=np.float64))
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    a = positions[triangles[:, 0]].astype(np.float64)
    e1 = positions[triangles[:, 1]] - a
    e2 = positions[triangles[:, 2]] - a
    p = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, p)
    ok = np.abs(det) > 1e-14
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    n = len(origins)
    t_out = np.full(n, np.inf)
    tri_out = np.full(n, -1, dtype=np.int64)
    bary_out = np.zeros((n, 3))
    for r, o in enumerate(origins):
        s = o - a
        u = np.einsum("ij,ij->i", s, p) * inv
        q = np.cross(s, e1)
        v = (q @ d) * inv
        t = np.einsum("ij,ij->i", q, e2) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9)
        if hit.any():
            idx = np.flatnonzero(hit)
            j = idx[np.argmin(t[idx])]
            t_out[r], tri_out[r] = t[j], j
            bary_out[r] = (1.0 - u[j] - v[j], u[j], v[j])
    return t_out, tri_out, bary_out


def closest_point_on_triangles(q: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Closest point to each ``q[i]`` on triangle ``(a[i], b[i], c[i])`` (vectorised,
    the region test of Ericson's "Real-Time Collision Detection")."""
    ab, ac, ap = b - a, c - a, q - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp = q - b
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    cp = q - c
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    denom = va + vb + vc
    denom = np.where(np.abs(denom) < 1e-30, 1e-30, denom)
    v = vb / denom
    w = vc / denom
    out = a + ab * v[:, None] + ac * w[:, None]                 # inside the face
    with np.errstate(divide="ignore", invalid="ignore"):
        # edge regions
        m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        t = np.where(m, d1 / np.where(d1 - d3 == 0, 1, d1 - d3), 0)
        out = np.where(m[:, None], a + ab * t[:, None], out)
        m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        t = np.where(m, d2 / np.where(d2 - d6 == 0, 1, d2 - d6), 0)
        out = np.where(m[:, None], a + ac * t[:, None], out)
        m = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
        t = np.where(m, (d4 - d3) / np.where((d4 - d3) + (d5 - d6) == 0, 1, (d4 - d3) + (d5 - d6)), 0)
        out = np.where(m[:, None], b + (c - b) * t[:, None], out)
    # vertex regions
    out = np.where(((d1 <= 0) & (d2 <= 0))[:, None], a, out)
    out = np.where(((d3 >= 0) & (d4 <= d3))[:, None], b, out)
    out = np.where(((d6 >= 0) & (d5 <= d6))[:, None], c, out)
    return out


def surface_distance(points: np.ndarray, positions: np.ndarray, triangles: np.ndarray, k: int = 8) -> np.ndarray:
    """Distance from each point to the triangle surface (exact over the triangles around
    its ``k`` nearest vertices)."""
    from scipy.spatial import cKDTree

    points = np.asarray(points, float)
    tri = np.asarray(triangles, np.int64)
    n = len(positions)
    # vertex -> incident triangles (CSR)
    order = np.argsort(tri.ravel(), kind="stable")
    starts = np.searchsorted(tri.ravel()[order], np.arange(n + 1))
    tri_of = order // 3
    used = np.unique(tri)
    _, near = cKDTree(positions[used]).query(points, k=min(k, len(used)))
    near = used[np.atleast_2d(near).reshape(len(points), -1)]
    best = np.full(len(points), np.inf)
    for j in range(near.shape[1]):
        v = near[:, j]
        cnt = starts[v + 1] - starts[v]
        rep = np.repeat(np.arange(len(points)), cnt)
        idx = np.concatenate([tri_of[starts[a]:starts[a + 1]] for a in v]) if len(v) else np.zeros(0, np.int64)
        t = tri[idx]
        cp = closest_point_on_triangles(points[rep], positions[t[:, 0]], positions[t[:, 1]], positions[t[:, 2]])
        d = np.linalg.norm(cp - points[rep], axis=1)
        np.minimum.at(best, rep, d)
    return best


def closest_surface_points(points: np.ndarray, positions: np.ndarray, triangles: np.ndarray,
                           k: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest point of a triangle surface to each point, searched over the triangles
    around its ``k`` nearest vertices.  Returns ``(closest (M, 3), distance (M,),
    triangle index (M,))``; vectorised (no loop over the points)."""
    from scipy.spatial import cKDTree

    points = np.asarray(points, float)
    tri = np.asarray(triangles, np.int64)
    n = len(positions)
    m = len(points)
    order = np.argsort(tri.ravel(), kind="stable")
    starts = np.searchsorted(tri.ravel()[order], np.arange(n + 1))
    tri_of = order // 3
    used = np.unique(tri)
    k = min(k, len(used))
    _, near = cKDTree(positions[used]).query(points, k=k)
    near = used[np.asarray(near).reshape(m, -1)]
    best_d = np.full(m, np.inf)
    best_p = np.zeros((m, 3))
    best_t = np.full(m, -1, np.int64)
    for j in range(near.shape[1]):
        v = near[:, j]
        cnt = starts[v + 1] - starts[v]
        rep = np.repeat(np.arange(m), cnt)
        first = np.repeat(starts[v], cnt)
        offs = np.arange(len(rep)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        idx = tri_of[first + offs]
        t = tri[idx]
        cp = closest_point_on_triangles(points[rep], positions[t[:, 0]], positions[t[:, 1]], positions[t[:, 2]])
        d = np.linalg.norm(cp - points[rep], axis=1)
        # per point, the best candidate of this round (first of the minima)
        rb = np.full(m, np.inf)
        np.minimum.at(rb, rep, d)
        hit = np.flatnonzero((d == rb[rep]) & (d < best_d[rep]))
        r, first_hit = np.unique(rep[hit], return_index=True)
        sel = hit[first_hit]
        best_d[r] = d[sel]
        best_p[r] = cp[sel]
        best_t[r] = idx[sel]
    return best_p, best_d, best_t


def signed_surface_distance(points: np.ndarray, positions: np.ndarray, triangles: np.ndarray,
                            k: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Signed distance of each point from a triangle surface (positive on the side its
    normals point to), with ``(closest points (M, 3), unit normals there (M, 3))``.

    The side is read from the vertex normals interpolated at the closest point, not from
    the closest triangle's own normal: where the closest point lies on a fold (an eyelid's
    margin, the rim of an ear), the triangle found may face away from the point and call a
    point outside the surface inside it; the interpolated normal is the mean of both
    sides there."""
    points = np.asarray(points, float)
    p = np.asarray(positions, float)
    tri = np.asarray(triangles, np.int64)
    cp, d, ct = closest_surface_points(points, p, tri, k=k)
    t = tri[ct]
    bary = barycentric_weights(cp, p[t[:, 0]], p[t[:, 1]], p[t[:, 2]])
    # area-weighted vertex normals of the corners concerned (a scatter by bincount: no
    # sparse matrix to build for a one-off surface)
    fn = np.cross(p[tri[:, 1]] - p[tri[:, 0]], p[tri[:, 2]] - p[tri[:, 0]])
    flat = tri.ravel()
    vn = np.stack([np.bincount(flat, weights=np.repeat(fn[:, c], 3), minlength=len(p)) for c in range(3)], axis=1)
    n = np.einsum("pk,pkc->pc", bary, vn[t])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    side = np.where(np.einsum("ij,ij->i", points - cp, n) < 0.0, -1.0, 1.0)
    return side * d, cp, n


def barycentric_weights(q: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """``(P, 3)`` barycentric weights of points ``q`` (P, 3) in the triangles ``a``, ``b``,
    ``c`` (P, 3 each), for points in their planes (closest points); a degenerate triangle
    gives its first corner."""
    v0, v1, v2 = b - a, c - a, q - a
    d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
    d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
    den = d00 * d11 - d01 * d01
    ok = np.abs(den) > 1e-30
    den = np.where(ok, den, 1.0)
    bv = np.where(ok, (d11 * d20 - d01 * d21) / den, 0.0)
    bw = np.where(ok, (d00 * d21 - d01 * d20) / den, 0.0)
    return np.c_[1.0 - bv - bw, bv, bw]
