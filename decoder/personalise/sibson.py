"""Sibson (natural-neighbour) coordinates in 3-D, computed exactly and fast.

The Sibson coordinate of control point ``p_i`` at ``x`` is the share of the Voronoi cell
that ``x`` would own if inserted, ``V_x``, that it takes from the cell ``V_i`` of ``p_i``::

    lambda_i(x) = vol(V_x & V_i) / vol(V_x)

Inside ``V_i`` every point is nearest to ``p_i``, so it is nearer to ``x`` than to every
control point exactly when it is nearer to ``x`` than to ``p_i``.  Hence

    V_x & V_i = V_i & {y : |y - x| < |y - p_i|}

is the fixed cell ``V_i`` cut by ONE plane (the bisector of ``x`` and ``p_i``).  The cells
of the control points are computed once (bounded by a large box), split into
tetrahedra, and every query is a vectorised plane clip of those tetrahedra: no
per-query Voronoi construction.  Cells no bisector reaches (all their corners nearer to
``p_i``) are skipped.

The coordinates are non-negative, sum to 1, reproduce linear functions
(``sum_i lambda_i p_i = x``) and are 1 at a control point.  They are exact as long as
``V_x`` stays inside the bounding box, which holds for queries inside the convex hull of
the control points when the box is a few times larger than the hull (see
:func:`sibson_coordinates`).
"""
from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix
from scipy.spatial import ConvexHull, HalfspaceIntersection

__all__ = ["VoronoiCells", "sibson_coordinates"]


class VoronoiCells:
    """The bounded Voronoi cells of ``points``, each split into tetrahedra."""

    def __init__(self, points: np.ndarray, box_scale: float = 4.0):
        p = np.asarray(points, np.float64)
        if len(p) < 5:
            raise ValueError("need at least 5 control points")
        self.points = p
        lo, hi = p.min(0), p.max(0)
        centre, half = (lo + hi) / 2, (hi - lo) / 2 * box_scale + 1e-6
        box = []
        for axis in range(3):
            n = np.zeros(3)
            n[axis] = 1.0
            box.append(np.r_[n, -(centre[axis] + half[axis])])      # n.y - hi <= 0
            box.append(np.r_[-n, centre[axis] - half[axis]])        # -n.y + lo <= 0
        box = np.asarray(box)
        tets, owner, corners, corner_owner = [], [], [], []
        for i, pi in enumerate(p):
            q = np.delete(p, i, axis=0)
            normal = q - pi                                          # (q - pi).y <= (|q|^2 - |pi|^2) / 2
            offset = -(np.einsum("ij,ij->i", q, q) - pi @ pi) / 2
            hs = np.r_[np.c_[normal, offset], box]
            verts = HalfspaceIntersection(hs, pi).intersections
            hull = ConvexHull(verts)
            tri = verts[hull.simplices]                               # (F, 3, 3)
            tets.append(np.concatenate([np.repeat(pi[None, None], len(tri), 0), tri], axis=1))
            owner.append(np.full(len(tri), i))
            corners.append(verts[hull.vertices])
            corner_owner.append(np.full(len(hull.vertices), i))
        self.tets = np.concatenate(tets)                              # (T, 4, 3)
        self.tet_owner = np.concatenate(owner)
        self.corners = np.concatenate(corners)                       # cell corners (for rejection)
        self.corner_owner = np.concatenate(corner_owner)
        a = self.tets
        self.tet_volume = np.abs(np.einsum("ij,ij->i", a[:, 1] - a[:, 0],
                                           np.cross(a[:, 2] - a[:, 0], a[:, 3] - a[:, 0]))) / 6.0
        self.cell_volume = np.bincount(self.tet_owner, self.tet_volume, minlength=len(p))
        order = np.argsort(self.tet_owner, kind="stable")
        assert np.all(order == np.arange(len(order)))
        self.tet_start = np.searchsorted(self.tet_owner, np.arange(len(p) + 1))


def _positive_volume(v: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Volume of the part of each tetrahedron ``v`` (n, 4, 3) where the linear function
    with vertex values ``d`` (n, 4) is positive."""
    n = len(d)
    pos = d > 0
    k = pos.sum(1)
    out = np.zeros(n)

    def tet_vol(a, b, c, e):
        return np.abs(np.einsum("ij,ij->i", b - a, np.cross(c - a, e - a))) / 6.0

    full = k == 4
    if np.any(full):
        s = v[full]
        out[full] = tet_vol(s[:, 0], s[:, 1], s[:, 2], s[:, 3])
    # sort each tet's vertices: positive ones first
    order = np.argsort(~pos, axis=1, kind="stable")
    vs = np.take_along_axis(v, order[:, :, None], axis=1)
    ds = np.take_along_axis(d, order, axis=1)

    def cut(i, j, sel):
        # the point on edge (i, j) where d = 0
        di, dj = ds[sel, i], ds[sel, j]
        t = di / (di - dj)
        return vs[sel, i] + t[:, None] * (vs[sel, j] - vs[sel, i])

    one = k == 1
    if np.any(one):               # a small tet at the positive vertex 0
        out[one] = tet_vol(vs[one, 0], cut(0, 1, one), cut(0, 2, one), cut(0, 3, one))
    three = k == 3
    if np.any(three):             # the whole minus a small tet at the negative vertex 3
        s = three
        out[s] = tet_vol(vs[s, 0], vs[s, 1], vs[s, 2], vs[s, 3]) - tet_vol(vs[s, 3], cut(3, 0, s), cut(3, 1, s), cut(3, 2, s))
    two = k == 2
    if np.any(two):               # a prism: (0, c02, c03) - (1, c12, c13), as three tets
        s = two
        a0, a1, a2 = vs[s, 0], cut(0, 2, s), cut(0, 3, s)
        b0, b1, b2 = vs[s, 1], cut(1, 2, s), cut(1, 3, s)
        out[s] = tet_vol(a0, a1, a2, b0) + tet_vol(a1, a2, b0, b1) + tet_vol(a2, b0, b1, b2)
    return out


def sibson_coordinates(cells: VoronoiCells, queries: np.ndarray, chunk: int = 256,
                       snap: float = 1e-9) -> csr_matrix:
    """Sibson coordinates of every query point: a sparse ``(len(queries), len(points))``
    matrix whose rows sum to 1.  A query within ``snap`` of a control point gets that
    point's unit coordinate."""
    x_all = np.asarray(queries, np.float64)
    p = cells.points
    m = len(p)
    rows, cols, vals = [], [], []
    pp = np.einsum("ij,ij->i", p, p)
    corner_const = pp[cells.corner_owner] / 2 - np.einsum("ij,ij->i", cells.corners, p[cells.corner_owner])
    for s in range(0, len(x_all), chunk):
        x = x_all[s:s + chunk]
        nq = len(x)
        xx = np.einsum("ij,ij->i", x, x)
        # a point w is nearer to x than to p_i exactly when
        #   (|p_i|^2 - |x|^2) / 2 - w . (p_i - x) > 0;
        # a cell takes part if one of its corners is nearer to x than to its own point
        near = corner_const[:, None] + cells.corners @ x.T - xx[None, :] / 2
        hit = np.zeros((m, nq), bool)
        np.logical_or.at(hit, cells.corner_owner, near > 0)
        qi, ci = np.nonzero(hit.T)                          # (query, cell) pairs
        # the tetrahedra of those cells
        counts = cells.tet_start[ci + 1] - cells.tet_start[ci]
        pair = np.repeat(np.arange(len(qi)), counts)
        tet = np.repeat(cells.tet_start[ci], counts) + (np.arange(len(pair)) - np.repeat(np.cumsum(counts) - counts, counts))
        v = cells.tets[tet]
        xq = x[qi[pair]]
        pc = p[ci[pair]]
        d = ((pp[ci[pair]] - np.einsum("ij,ij->i", xq, xq)) / 2)[:, None] - np.einsum("tkj,tj->tk", v, pc - xq)
        vol = np.bincount(pair, _positive_volume(v, d), minlength=len(qi))
        total = np.bincount(qi, vol, minlength=nq)
        lam = vol / np.where(total[qi] > 0, total[qi], 1.0)
        keep = lam > 0
        r, c, val = qi[keep] + s, ci[keep], lam[keep]
        # queries sitting on a control point
        dist = np.linalg.norm(x[:, None, :] - p[None, :, :], axis=2)
        on = np.nonzero(dist <= snap)
        if len(on[0]):
            drop = np.isin(r, on[0] + s)
            r, c, val = np.r_[r[~drop], on[0] + s], np.r_[c[~drop], on[1]], np.r_[val[~drop], np.ones(len(on[0]))]
        rows.append(r)
        cols.append(c)
        vals.append(val)
    W = csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(len(x_all), m))
    return W
