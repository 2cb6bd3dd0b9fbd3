"""Repairs after a deformation, shared by the feature-point and the calibration fits.

Both :mod:`.pipeline` (DFFD from feature points) and :mod:`.calibration` (placement on a
scanned surface) end the same way: feature points made exact again
(:func:`correct_residual_smoothly`, :func:`snap_feature_points`), eyelid skin kept off
the eyeballs (:func:`keep_lids_off_the_eyes`), folded triangles untangled
(:func:`unfold`, with :func:`neighbour_mean_operator`), and the feature-point anchors
carried over to the new positions (:func:`retarget_feature_points`).  Positions are in
model units; every function works in place on the ``pos`` array it is given, except
:func:`retarget_feature_points`, which returns a new :class:`FeaturePointSet`.
"""
from __future__ import annotations

import numpy as np

from ..face.head import FeaturePointSet, HeadModel
from .dffd import DffdWeights

__all__ = ["snap_feature_points", "correct_residual_smoothly", "unfold", "neighbour_mean_operator",
           "keep_lids_off_the_eyes", "read_only", "retarget_feature_points"]


def snap_feature_points(fps: FeaturePointSet, pos: np.ndarray, targets: np.ndarray) -> None:
    """Move the anchor vertices of every feature point by what it still lacks (a few
    rounds: anchors may be shared); free points and 11.5 are re-targeted later."""
    for _ in range(4):
        residual = targets - fps.positions(pos)
        if np.abs(residual).max() < 1e-12:
            break
        for i, label in enumerate(fps.labels):
            used = fps.vertices[i][fps.weights[i] != 0]
            if fps.parts[i] is None or label == "11.5" or len(used) == 0:
                continue
            pos[used] += residual[i]


def correct_residual_smoothly(head: HeadModel, weights: DffdWeights, pos: np.ndarray, targets: np.ndarray,
                               rounds: int = 40, tolerance: float = 1e-10) -> None:
    """Most feature points are blends of a few vertices, not control-point vertices, so
    the DFFD leaves them slightly off target.  The residual is itself spread over the
    skin by the same Sibson field, and again, until it is below ``tolerance`` (model
    units): the correction is as smooth as the deformation, where moving only the
    anchor vertices would put a small step into the surface around each point."""
    fps = head.feature_points
    skin = head.part("skin")
    active = np.array([part == "skin" and label != "11.5" for label, part in zip(fps.labels, fps.parts)])
    W = weights.W[skin.start:skin.stop, : weights.n_feature_points]
    last = np.inf
    for _ in range(rounds):
        residual = targets - fps.positions(pos)
        residual[~active] = 0.0
        size = np.abs(residual).max()
        if size < tolerance:
            break
        if size > 0.9 * last:                 # not converging (never seen): leave the rest to the snap
            break
        last = size
        pos[skin] += W @ residual


def unfold(head: HeadModel, pos: np.ndarray, fps: FeaturePointSet, rounds: int = 30) -> int:
    """Where the deformation folded a triangle over (its normal turned against the
    generic one, or nearly), move the free vertices around it towards the mean of their
    neighbours (feature-point anchors stay), until no fold is left.  Returns the number
    of folded triangles that were found."""
    tri = head.part_triangles("skin")
    p0 = head.positions
    n0 = np.cross(p0[tri[:, 1]] - p0[tri[:, 0]], p0[tri[:, 2]] - p0[tri[:, 0]])
    real = np.linalg.norm(n0, axis=1) > 1e-10
    fixed = np.zeros(len(p0), bool)
    fixed[fps.vertices[fps.weights != 0]] = True
    found = 0
    mean_of_neighbours = None
    for _ in range(rounds):
        n1 = np.cross(pos[tri[:, 1]] - pos[tri[:, 0]], pos[tri[:, 2]] - pos[tri[:, 0]])
        bad = real & (np.einsum("ij,ij->i", n0, n1) <= 0.05 * np.einsum("ij,ij->i", n0, n0))
        if not bad.any():
            break
        found = max(found, int(bad.sum()))
        if mean_of_neighbours is None:
            mean_of_neighbours = neighbour_mean_operator(tri, len(p0))
        # the folded triangles' vertices and their one-ring, less the anchors
        touched = np.zeros(len(p0), bool)
        touched[tri[bad].ravel()] = True
        ring = touched | (mean_of_neighbours @ touched.astype(float) > 0)
        move = np.flatnonzero(ring & ~fixed)
        # Laplacian smoothing of the positions untangles folds
        pos[move] = 0.5 * pos[move] + 0.5 * (mean_of_neighbours[move] @ pos)
    return found


def neighbour_mean_operator(tri: np.ndarray, n: int):
    """Sparse ``(n, n)`` matrix whose row ``v`` averages ``v``'s one-ring neighbours."""
    from scipy.sparse import coo_matrix, diags

    from ..face.mesh import edges_of
    e = edges_of(tri)
    A = coo_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n)).tocsr()
    deg = np.asarray(A.sum(axis=1)).ravel()
    return (diags(1.0 / np.maximum(deg, 1.0)) @ A).tocsr()


def keep_lids_off_the_eyes(head: HeadModel, pos: np.ndarray, centres: np.ndarray, clearance: float = 3e-3):
    """Skin that lay outside an eyeball in the generic head stays outside it: where the
    FDP moved the eye and its lids inconsistently, the skin is pushed out radially."""
    skin = head.part("skin")
    for k in range(2):
        c0, c1 = head.eye_centres[k], centres[k]
        q0 = head.positions[skin] - c0
        r0 = np.linalg.norm(q0, axis=1)
        near = r0 < 2.5 * head.eye_radius
        gap_ball = r0 - head.eye_radius                                   # to the eyeball's sphere
        gap_surf = r0 - head.eye_surface_radius(q0[:, 2] / np.maximum(r0, 1e-12))   # to the cornea too
        outside = near & (gap_ball >= 0)
        idx = np.flatnonzero(outside) + skin.start
        q = pos[idx] - c1
        r = np.linalg.norm(q, axis=1)
        # keep the generic gap, up to `clearance` (lid margins touch the eye and stay so)
        need = head.eye_radius + np.minimum(gap_ball[outside], clearance)
        surf = gap_surf[outside] >= 0
        need_surf = head.eye_surface_radius(q[:, 2] / np.maximum(r, 1e-12)) + np.minimum(gap_surf[outside], clearance)
        need = np.where(surf, np.maximum(need, need_surf), need)
        grow = np.where(r < need, need / np.maximum(r, 1e-12), 1.0)
        pos[idx] = c1 + q * grow[:, None]


def read_only(a):
    a = np.ascontiguousarray(a, dtype=np.float64)
    a.setflags(write=False)
    return a


def retarget_feature_points(fps: FeaturePointSet, pos: np.ndarray, targets: np.ndarray, head: HeadModel) -> FeaturePointSet:
    """The same anchors; free points (7.1) take their target; 11.5 (hair thickness over
    11.4) is re-anchored: the surface point under its target plus the distance along
    that triangle's normal, which reproduces it exactly."""
    labels = fps.labels
    offsets = np.array(fps.offsets)
    vertices, weights = np.array(fps.vertices), np.array(fps.weights)
    normal_points = list(fps.normal_points)
    for i, part in enumerate(fps.parts):
        if part is None:
            offsets[i] = targets[i]
    for j, (i, tri, d) in enumerate(normal_points):
        anchor_tris = head.part_triangles("skin")
        crown = fps.vertices[labels.index("11.4")][0]
        best = None
        for depth in (2, 4, 8):                 # the triangle under the target, near the crown
            near = anchor_tris[np.any(np.isin(anchor_tris, _ring(anchor_tris, crown, depth)), axis=1)]
            best = _under(near, pos, targets[i])
            if best is not None:
                break
        if best is not None:
            t, w, dist = best
            vertices[i, :] = 0
            weights[i, :] = 0
            vertices[i, :3] = t
            weights[i, :3] = w
            normal_points[j] = (i, t[None, :], float(dist))
    return FeaturePointSet(labels, fps.parts, vertices, weights, offsets, normal_points)


def _under(tris: np.ndarray, pos: np.ndarray, target: np.ndarray):
    """The triangle whose normal line through ``target`` meets it, nearest to
    ``target``: ``(triangle, barycentric weights, signed distance)``, or None.  The
    weights and distance reproduce ``target`` exactly."""
    if len(tris) == 0:
        return None
    a, b, c = pos[tris[:, 0]], pos[tris[:, 1]], pos[tris[:, 2]]
    n = np.cross(b - a, c - a)
    nn = np.linalg.norm(n, axis=1)
    ok = nn > 1e-14
    n = n / np.maximum(nn, 1e-300)[:, None]
    dist = np.einsum("ij,ij->i", target - a, n)
    q = target - dist[:, None] * n
    v0, v1, v2 = b - a, c - a, q - a
    d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
    d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
    den = np.maximum(d00 * d11 - d01 * d01, 1e-300)
    wv = (d11 * d20 - d01 * d21) / den
    ww = (d00 * d21 - d01 * d20) / den
    w = np.c_[1 - wv - ww, wv, ww]
    # over a convex vertex the target may sit in the gap between its faces' normal
    # lines: then the face it is least outside of, its weights slightly extrapolated
    inside = ok & np.all(w >= -1e-9, axis=1)
    if inside.any():
        k = np.flatnonzero(inside)[np.argmin(np.abs(dist[inside]))]
    else:
        score = np.where(ok, w.min(1), -np.inf)
        k = int(np.argmax(score))
        if score[k] < -0.25:
            return None
    return tris[k], w[k], float(dist[k])


def _ring(tri: np.ndarray, v: int, depth: int) -> np.ndarray:
    ring = {int(v)}
    for _ in range(depth):
        sel = np.any(np.isin(tri, list(ring)), axis=1)
        ring |= set(np.unique(tri[sel]).tolist())
    return np.asarray(sorted(ring))
