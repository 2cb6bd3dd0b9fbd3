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
from .degenerate import DegenerateFit, require_finite, svd

__all__ = ["Similarity", "fit_similarity", "interpolate_missing", "check_outlying_points", "OUTLIER_FACTOR"]

#: a given feature point this many times farther from the points' median than the median
#: point is is taken for a mistake (other units, a typo): the sample FDPs reach 4.4
OUTLIER_FACTOR = 50.0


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


def fit_similarity(src: np.ndarray, dst: np.ndarray, what: str = "the points") -> Similarity:
    """Least-squares ``dst ~ s R src + t`` (Umeyama), R a proper rotation.  ``what`` names
    the points in the :class:`~.degenerate.DegenerateFit` raised when they cannot
    determine it: fewer than 3, not finite, or all in one place or on one line (on
    either side)."""
    src = np.asarray(src, float).reshape(-1, 3)
    dst = np.asarray(dst, float).reshape(-1, 3)
    if len(src) != len(dst):
        raise ValueError("fit_similarity: src and dst differ in length")
    if len(src) < 3:
        raise DegenerateFit(f"{what}: {len(src)} in common, at least 3 are needed for an alignment")
    require_finite(what, src, dst)
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    for side in (a, b):
        spread = svd(side, what, compute_uv=False)
        if not spread[1] > 1e-9 * max(spread[0], 1e-300):
            raise DegenerateFit(f"{what} lie in one place or on one line: no alignment is determined")
    var = (a ** 2).sum() / len(a)
    U, S, Vt = svd(b.T @ a / len(a), what)
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.diag([1.0, 1.0, d])
    R = U @ D @ Vt
    s = float((S * np.diag(D)).sum() / var) if var > 0 else 1.0
    return Similarity(s, R, md - s * ms @ R.T)


def check_outlying_points(labels, points: np.ndarray, source: str) -> None:
    """An :class:`~..errors.InputError` naming ``source`` and the feature points (of
    ``labels``) that are not finite or lie :data:`OUTLIER_FACTOR` times farther from the
    points' median than the median point: one such point would take the whole alignment
    with it (the rest of the face shrunk onto one spot)."""
    from ..errors import InputError

    pts = np.asarray(points, float).reshape(-1, 3)
    bad = [labels[i] for i in np.flatnonzero(~np.isfinite(pts).all(axis=1))]
    if bad:
        raise InputError(f"feature points {', '.join(bad[:8])} are not finite", source)
    if len(pts) < 3:
        return
    d = np.linalg.norm(pts - np.median(pts, axis=0), axis=1)
    typical = float(np.median(d))
    if not typical > 0:
        return
    far = np.flatnonzero(d > OUTLIER_FACTOR * typical)
    if len(far):
        far = far[np.argsort(-d[far])]
        raise InputError(f"feature points {', '.join(labels[i] for i in far[:8])} lie far from the others "
                         f"({d[far[0]] / typical:.3g} times as far from their median as the typical point): "
                         "check their units and values", source)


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
