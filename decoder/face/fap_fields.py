"""Deformation fields for the FAPs, computed once per head (numpy/scipy).

Translational FAPs on the skin use *biharmonic handle fields*: for each FAP-driven
feature point ("handle") a scalar field on the skin that is exactly 1 on the handle,
exactly 0 on every other handle and on every feature point that no skin FAP drives
("anchors"), 0 far from all handles, and as smooth as possible in between (it minimises
the discrete biharmonic energy ``u^T L M^-1 L u`` with the cotangent Laplacian ``L`` and
lumped areas ``M``).  Because the fields live on the mesh surface, they follow its
topology: the upper and lower lips, which touch but share no edge except at the
corners, move independently.  A FAP with value ``a`` (model units) moves the skin by
``a * field * direction``; its feature point moves by exactly ``a * direction``.

The same machinery gives the jaw's skin weights (1 on the chin and the floor of the
mouth, 0 on the lips and the upper face) and the tongue fields.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix, diags
from scipy.sparse.csgraph import dijkstra
from scipy.sparse.linalg import splu

from .mesh import edges_of


def cotangent_laplacian(positions: np.ndarray, triangles: np.ndarray, n: int,
                        clamp: tuple[float, float] = (0.0, 10.0)) -> tuple[csr_matrix, np.ndarray]:
    """``(L, mass)``: the positive semi-definite cotangent Laplacian (cotangents clamped
    to ``clamp``, robust to degenerate and obtuse triangles) and lumped vertex areas."""
    p = np.asarray(positions, float)
    t = np.asarray(triangles, np.int64)
    rows, cols, vals = [], [], []
    area = np.zeros(n)
    for k in range(3):
        i, j, o = t[:, (k + 1) % 3], t[:, (k + 2) % 3], t[:, k]
        u = p[i] - p[o]
        v = p[j] - p[o]
        cross = np.linalg.norm(np.cross(u, v), axis=1)
        cot = np.einsum("ij,ij->i", u, v) / np.maximum(cross, 1e-12)
        cot = np.clip(cot, *clamp) / 2.0
        rows += [i, j]
        cols += [j, i]
        vals += [cot, cot]
        np.add.at(area, o, cross / 6.0)
    W = coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)).tocsr()
    L = diags(np.asarray(W.sum(axis=1)).ravel()) - W
    floor = max(area[area > 0].mean() * 1e-3, 1e-12) if np.any(area > 0) else 1e-12
    return L.tocsr(), np.maximum(area, floor)


def geodesic_distance(positions: np.ndarray, triangles: np.ndarray, n: int, sources, limit=np.inf,
                      edges: np.ndarray | None = None):
    """Shortest-path distance (model units) along mesh edges from the nearest of ``sources``.

    ``edges``: the mesh's unique edges (:func:`edges_of`), when the caller already has them."""
    e = edges_of(triangles) if edges is None else edges
    w = np.linalg.norm(positions[e[:, 0]] - positions[e[:, 1]], axis=1) + 1e-9
    g = coo_matrix((np.r_[w, w], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n)).tocsr()
    return dijkstra(g, indices=np.asarray(sources, np.int64), min_only=True, limit=limit)


@dataclass
class BiharmonicSystem:
    """The biharmonic operator of a (sub)mesh with a fixed set of constrained vertices,
    factorised once; :meth:`solve` interpolates any number of constraint value sets."""

    n: int
    known: np.ndarray        # constrained vertex indices, in the order of the values given to solve
    unknown: np.ndarray
    _lu: object
    _A_uk: csr_matrix

    @classmethod
    def build(cls, positions, triangles, n, known) -> "BiharmonicSystem":
        L, mass = cotangent_laplacian(positions, triangles, n)
        A = (L @ diags(1.0 / mass) @ L).tocsr()
        known = np.asarray(known, np.int64)
        if len(np.unique(known)) != len(known):
            raise ValueError("constrained vertices must be distinct")
        mask = np.zeros(n, bool)
        mask[known] = True
        unknown = np.flatnonzero(~mask)
        A_uu = A[unknown][:, unknown].tocsc()
        # a tiny diagonal term keeps components without constraints well posed (-> 0)
        A_uu = A_uu + diags(np.full(len(unknown), 1e-10 * abs(A_uu).max()))
        return cls(n, known, unknown, splu(A_uu.tocsc()), A[unknown][:, known].tocsr())

    def solve(self, values_known: np.ndarray) -> np.ndarray:
        """``values_known``: (len(known), m) -> the full (n, m) interpolation."""
        vk = np.asarray(values_known, float).reshape(len(self.known), -1)
        out = np.zeros((self.n, vk.shape[1]))
        out[self.known] = vk
        out[self.unknown] = -self._lu.solve(np.asarray(self._A_uk @ vk))
        return out
