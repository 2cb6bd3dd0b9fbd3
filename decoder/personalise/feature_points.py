"""Feature points only: aligning the sender's points and completing the missing ones.

Steps 1 and 2 of :mod:`.pipeline` (Escher, Pandzic & Magnenat-Thalmann, "Facial
deformations for MPEG-4"):

1. **Align** (:func:`fit_similarity`): the sender's points are in arbitrary units,
   position and orientation; a least-squares similarity transform (scale, rotation,
   translation, no reflection) maps them onto the generic head's feature points.
2. **Missing points** (:func:`interpolate_missing`, section 3.1.1): the generic
   feature points are projected on a vertical cylinder around the head, the
   projections of the given points are Delaunay-triangulated, and a missing point takes
   the displacement of the triangle that encloses its projection, blended by
   barycentric weights: ``Xf = Xi + sum_k w_k (Xf_k - Xi_k)``.  A point outside every
   triangle takes the displacement of the nearest point of the triangulation's
   boundary.

Positions are in model units (the generic head's frame after alignment).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import Delaunay

from .cylindrical import cylindrical_projection

__all__ = ["Similarity", "fit_similarity", "interpolate_missing"]


@dataclass(frozen=True)
class Similarity:
    scale: float
    rotation: np.ndarray        # (3, 3)
    translation: np.ndarray     # (3,)

    def apply(self, p: np.ndarray) -> np.ndarray:
        return self.scale * np.asarray(p) @ self.rotation.T + self.translation

    def inverse(self) -> "Similarity":
        # p = s R x + t  =>  x = R^T (p - t) / s  (row vectors: (p - t) @ R / s)
        R = self.rotation
        return Similarity(1.0 / self.scale, R.T, -(self.translation @ R) / self.scale)


def fit_similarity(src: np.ndarray, dst: np.ndarray) -> Similarity:
    """Least-squares ``dst ~ s R src + t`` (Umeyama), R a proper rotation."""
    src = np.asarray(src, float)
    dst = np.asarray(dst, float)
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    var = (a ** 2).sum() / len(a)
    U, S, Vt = np.linalg.svd(b.T @ a / len(a))
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.diag([1.0, 1.0, d])
    R = U @ D @ Vt
    s = float((S * np.diag(D)).sum() / var) if var > 0 else 1.0
    return Similarity(s, R, md - s * ms @ R.T)


def interpolate_missing(generic: np.ndarray, given: dict[int, np.ndarray], axis_xz, radius) -> tuple[np.ndarray, list[int]]:
    """Complete feature points: ``generic`` (84, 3) in the generic frame, ``given``
    index -> aligned position.  Returns the 84 positions and the interpolated indices."""
    idx = np.array(sorted(given))
    target = generic.copy()
    target[idx] = np.asarray([given[i] for i in idx])
    missing = [i for i in range(len(generic)) if i not in given]
    if not missing:
        return target, []
    delta = target[idx] - generic[idx]
    uv = cylindrical_projection(generic, axis_xz, radius)
    try:
        tri = Delaunay(uv[idx])
    except Exception:                       # too few or collinear projections
        tri = None
    for i in missing:
        q = uv[i]
        s = tri.find_simplex(q) if tri is not None else -1
        if s >= 0:
            T = tri.transform[s]
            b = T[:2] @ (q - T[2])
            w = np.r_[b, 1 - b.sum()]
            target[i] = generic[i] + w @ delta[tri.simplices[s]]
        else:
            target[i] = generic[i] + _boundary_displacement(q, uv[idx], delta, tri)
    return target, missing


def _boundary_displacement(q, pts, delta, tri):
    """Displacement at the closest point of the triangulation's boundary (or of the
    nearest given point when there is no triangulation)."""
    if tri is None:
        return delta[np.argmin(np.linalg.norm(pts - q, axis=1))]
    best, value = np.inf, None
    for a, b in tri.convex_hull:
        pa, pb = pts[a], pts[b]
        e = pb - pa
        t = float(np.clip((q - pa) @ e / max(e @ e, 1e-30), 0.0, 1.0))
        d = np.linalg.norm(pa + t * e - q)
        if d < best:
            best, value = d, (1 - t) * delta[a] + t * delta[b]
    return value
