"""A smooth skull at draw time: the coarse skull triangles of the head, refined twice by
curved (PN) edge midpoints each frame.

The generic head's skull is low-poly (edges about 15 mm, against 5 mm on the face), so its
outline shows facets.  The decoder's head stays as it is (its feature points, rig, prior
and FAP fields are per vertex); the renderer splits each skull triangle into four, twice,
and places every new vertex on the cubic Bézier edge that the end points' normals imply
(PN triangles):

    m = (p0 + p1) / 2 - ((p1 - p0) . n0 n0 + (p0 - p1) . n1 n1) / 8

Original vertices keep their place (the refinement interpolates), and an edge shared with
an unrefined triangle is split at its straight midpoint.  Facets only show in the outline
(inside it the per-vertex shading is smooth anyway), so each frame only the refined
triangles near the outline are drawn, over the complete coarse surface: on a convex skull
the curved patches lie just outside the coarse triangles and win the depth test, and where
they do not, the coarse surface under them shows; either way nothing cracks.  Normals of
new vertices are the normalised means of their edge's.  numpy only, vectorised: a few
thousand edges per frame.
"""
from __future__ import annotations

import numpy as np

#: refinement levels (each splits a triangle into four)
LEVELS = 2
#: only the coarse triangles near the outline are drawn refined, over the coarse surface
#: (which stays complete underneath, so nothing can crack): those with a corner whose
#: normal is within this cosine of perpendicular to the view
SILHOUETTE_BAND = 0.3


class Refinement:
    """``triangles`` (T, 3): region triangles in draw-vertex indices; ``keys`` (n_draw,)
    the vertex each draw vertex shows (head vertex), so that edges along texture seams
    and across the region's border are recognised; ``n_draw``: the draw vertices before
    refinement.  After building: :attr:`new_triangles` index ``[draw vertices | new ones]``
    and :meth:`apply` gives the new vertices' positions and normals each frame."""

    def __init__(self, triangles: np.ndarray, keys: np.ndarray, n_draw: int, all_triangles_keys: np.ndarray,
                 levels: int = LEVELS):
        tri = np.asarray(triangles, np.int64)
        keys = np.asarray(keys, np.int64)
        # border edges (in head vertices): edges of region triangles that some triangle
        # outside the region also has
        region_keys = keys[tri]
        inside = _edge_count(region_keys)
        everything = _edge_count(np.asarray(all_triangles_keys, np.int64))
        self.levels = []                         # per level: (edges (E, 2), border (E,)) in draw indices
        n = n_draw
        # (and the mesh's own border, the neck's rim: it stays straight, on its plane)
        border_key = {e for e, c in everything.items() if c > inside.get(e, 0) or c == 1}
        border_pairs = None                      # level >= 2: draw-index pairs that are border
        key = keys.copy()                            # per draw vertex, grows per level
        parent = np.arange(len(tri))                 # the coarse triangle each triangle refines
        for level in range(levels):
            e_all = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
            edges, inverse = np.unique(e_all, axis=0, return_inverse=True)
            inverse = inverse.reshape(3, -1).T                            # (T, 3): edge of (01, 12, 20)
            # each edge's ends in the order of their keys, so that the copies of an edge
            # along a texture seam compute bit-identical midpoints (no pinholes)
            swap = key[edges[:, 0]] > key[edges[:, 1]]
            edges[swap] = edges[swap][:, ::-1]
            kp = key[edges]
            _, mid_key = np.unique(kp, axis=0, return_inverse=True)
            key = np.concatenate([key, int(key.max()) + 1 + mid_key.ravel()])
            if level == 0:
                border = np.array([(int(a), int(b)) in border_key for a, b in kp], bool)
            else:
                border = np.array([tuple(sorted((int(a), int(b)))) in border_pairs for a, b in edges], bool)
            mid = n + np.arange(len(edges))
            m01, m12, m20 = mid[inverse[:, 0]], mid[inverse[:, 1]], mid[inverse[:, 2]]
            a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
            new = np.concatenate([np.c_[a, m01, m20], np.c_[m01, b, m12], np.c_[m20, m12, c], np.c_[m01, m12, m20]])
            # the halves of a border edge are border edges of the next level
            be = edges[border]
            bm = mid[border]
            border_pairs = {tuple(sorted((int(x), int(y)))) for x, y in np.r_[np.c_[be[:, 0], bm], np.c_[bm, be[:, 1]]]}
            self.levels.append((edges, border))
            n += len(edges)
            tri = new
            parent = np.tile(parent, 4)
        self.new_triangles = tri.astype(np.int32)
        #: (len(new_triangles),) the coarse (region) triangle each new triangle lies in
        self.parent = parent
        self.n_draw = n_draw
        self.n_new = n - n_draw

    def apply(self, positions: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(positions (M, 3), normals (M, 3))`` of the new vertices, from the draw
        vertices' ``positions`` and unit ``normals`` (n_draw, 3)."""
        p = np.empty((self.n_draw + self.n_new, 3), np.float32)
        nn = np.empty_like(p)
        p[:self.n_draw] = positions
        nn[:self.n_draw] = normals
        at = self.n_draw
        for edges, border in self.levels:
            p0, p1 = p[edges[:, 0]], p[edges[:, 1]]
            n0, n1 = nn[edges[:, 0]], nn[edges[:, 1]]
            d = p1 - p0
            w01 = np.einsum("ij,ij->i", d, n0)[:, None]
            w10 = -np.einsum("ij,ij->i", d, n1)[:, None]
            m = 0.5 * (p0 + p1) - (w01 * n0 + w10 * n1) / 8.0
            m[border] = 0.5 * (p0[border] + p1[border])
            nm = n0 + n1
            nm /= np.maximum(np.linalg.norm(nm, axis=1, keepdims=True), 1e-12)
            k = len(edges)
            p[at:at + k] = m
            nn[at:at + k] = nm
            at += k
        return p[self.n_draw:], nn[self.n_draw:]

    def silhouette_triangles(self, coarse: np.ndarray, positions: np.ndarray, normals: np.ndarray,
                             eye: np.ndarray, band: float = SILHOUETTE_BAND) -> np.ndarray:
        """Which new triangles are worth drawing from camera position ``eye`` (a mask over
        :attr:`new_triangles`): those of the
        coarse triangles (``coarse`` (T, 3) draw indices) that lie near the outline, where
        some corner's normal is within ``band`` (cosine) of perpendicular to the view."""
        p = positions[coarse]
        n = normals[coarse]
        v = eye[None, None, :] - p
        v /= np.maximum(np.linalg.norm(v, axis=2, keepdims=True), 1e-12)
        c = np.einsum("tkc,tkc->tk", n, v)
        near = (c.min(axis=1) < band) & (c.max(axis=1) > -band)
        return near[self.parent]

    def average(self, values: np.ndarray) -> np.ndarray:
        """Per-vertex attributes (n_draw, C) carried to the new vertices (edge means)."""
        v = np.empty((self.n_draw + self.n_new, values.shape[1]), np.float64)
        v[:self.n_draw] = values
        at = self.n_draw
        for edges, _ in self.levels:
            k = len(edges)
            v[at:at + k] = 0.5 * (v[edges[:, 0]] + v[edges[:, 1]])
            at += k
        return v[self.n_draw:]


def _edge_count(tri_keys: np.ndarray) -> dict:
    e = np.sort(np.concatenate([tri_keys[:, [0, 1]], tri_keys[:, [1, 2]], tri_keys[:, [2, 0]]]), axis=1)
    u, c = np.unique(e, axis=0, return_counts=True)
    return {(int(a), int(b)): int(k) for (a, b), k in zip(u, c)}


def skull_triangles(positions: np.ndarray, triangles: np.ndarray, material: np.ndarray, skin_material: int,
                    ear_top_y: float, face_front_z: float, hairline_y: float, min_edge: float = 0.06) -> np.ndarray:
    """Indices of the head triangles to refine: outer skin above the ears' tops, not the
    face (in front of ``face_front_z`` below the hairline), whose edges average more than
    ``min_edge`` model units."""
    p = np.asarray(positions, float)
    t = np.asarray(triangles, np.int64)
    c = p[t].mean(axis=1)
    edge = np.linalg.norm(p[t] - p[np.roll(t, 1, axis=1)], axis=2).mean(axis=1)
    skin = np.all(np.asarray(material)[t] == skin_material, axis=1)
    face = (c[:, 2] > face_front_z) & (c[:, 1] < hairline_y)
    return np.flatnonzero(skin & (c[:, 1] > ear_top_y) & ~face & (edge > min_edge))
