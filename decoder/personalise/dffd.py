"""Dirichlet Free-Form Deformation (DFFD) of a head by its feature points.

Control points: the head's 84 feature points plus a fixed cage of 26 points on a box
around the head (its corners, edge midpoints and face centres, 25 % larger than the
head), so that every vertex of every part lies well inside their convex hull.  Each
vertex's Sibson coordinates with respect to the control points (:mod:`.sibson`) are
computed once per head and cached; moving the control points by ``dP`` then moves the
vertices by ``W @ dP``, a sparse product.  Sibson coordinates interpolate: a vertex at a
control point moves exactly with it.
"""
from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix

from .sibson import VoronoiCells, sibson_coordinates

CACHE_VERSION = 1
CAGE_MARGIN = 1.25


def cache_dir() -> str:
    """``$MPEG4FACE_CACHE``, else ``$XDG_CACHE_HOME/mpeg4face``, else ``~/.cache/mpeg4face``."""
    env = os.environ.get("MPEG4FACE_CACHE")
    if env:
        return env
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "mpeg4face")


def cage_points(positions: np.ndarray, margin: float = CAGE_MARGIN) -> np.ndarray:
    """26 points on a box around ``positions``: corners, edge midpoints, face centres."""
    lo, hi = positions.min(0), positions.max(0)
    c, h = (lo + hi) / 2, (hi - lo) / 2 * margin
    pts = [c + h * np.array([i, j, k]) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)
           if (i, j, k) != (0, 0, 0)]
    return np.asarray(pts)


@dataclass
class DffdWeights:
    """Sibson coordinates of a head's vertices (rows) w.r.t. its control points."""

    W: csr_matrix                 # (N, M)
    control: np.ndarray           # (M, 3): 84 feature points, then the cage
    n_feature_points: int

    def displacement(self, feature_point_delta: np.ndarray) -> np.ndarray:
        """Vertex displacements for feature-point displacements ``(84, 3)`` (the cage
        stays): ``(N, 3)``."""
        dP = np.zeros((len(self.control), 3))
        dP[: self.n_feature_points] = feature_point_delta
        return np.asarray(self.W @ dP)

    def at(self, points: np.ndarray, feature_point_delta: np.ndarray) -> np.ndarray:
        """The deformation field at arbitrary points (computes their coordinates)."""
        w = sibson_coordinates(VoronoiCells(self.control), np.atleast_2d(points))
        dP = np.zeros((len(self.control), 3))
        dP[: self.n_feature_points] = feature_point_delta
        return np.asarray(w @ dP)


def _key(positions: np.ndarray, control: np.ndarray) -> str:
    h = hashlib.sha256()
    h.update(f"dffd-v{CACHE_VERSION}".encode())
    h.update(np.ascontiguousarray(positions, np.float64).tobytes())
    h.update(np.ascontiguousarray(control, np.float64).tobytes())
    return h.hexdigest()[:24]


def _cached(path: str, shape: tuple[int, int]):
    """The weights stored at ``path``, or None when the file is not a sound cache entry
    of that shape (anything else in the cache folder - a FIFO, a truncated or foreign
    file - means: compute them again)."""
    import io

    from ..reading import read_input_file

    try:
        data = read_input_file(path, "cache file", 64 * 16 * (shape[0] + 1) + (1 << 20))   # 64 weights a row
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            W = csr_matrix((z["data"], z["indices"], z["indptr"]), shape=tuple(int(v) for v in z["shape"]))
        if W.shape != shape or not np.all(np.isfinite(W.data)):
            return None
        return W
    except Exception:                             # a broken cache entry is recomputed, never fatal
        return None


def dffd_weights(positions: np.ndarray, feature_points: np.ndarray, use_cache: bool = True) -> DffdWeights:
    """Sibson coordinates of ``positions`` for the control points (``feature_points`` +
    cage), from the cache when they were computed before."""
    control = np.r_[np.asarray(feature_points, np.float64), cage_points(positions)]
    path = os.path.join(cache_dir(), f"sibson-{_key(positions, control)}.npz")
    if use_cache and os.path.exists(path):
        W = _cached(path, (len(positions), len(control)))
        if W is not None:
            return DffdWeights(W, control, len(feature_points))
    W = sibson_coordinates(VoronoiCells(control), positions)
    if use_cache:
        try:
            os.makedirs(os.path.dirname(path), exist_ok=True)
            tmp = path + f".tmp{os.getpid()}.npz"
            np.savez(tmp, data=W.data, indices=W.indices, indptr=W.indptr, shape=np.asarray(W.shape))
            os.replace(tmp, path)
        except OSError:
            pass                                  # no writable cache: fine, just slower next time
    return DffdWeights(W, control, len(feature_points))
