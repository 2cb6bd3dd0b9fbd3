"""Linear algebra that fails clearly: every SVD, least-squares fit and linear solve of
personalisation goes through these, so that degenerate input (an empty selection, points
on one line or in one place, values that are not finite) is a :class:`DegenerateFit`
saying what could not be fitted, never numpy's ``LinAlgError`` ("SVD did not converge")
or a silent NaN.

:class:`DegenerateFit` is an :class:`~..errors.InputError` without a source (these
helpers do not know the file); :func:`~.pipeline.personalise` and
:func:`~.substitute.substitute_model` raise it again naming the FDP.
"""
from __future__ import annotations

import numpy as np

from ..errors import InputError

__all__ = ["DegenerateFit", "require_finite", "svd", "solve", "lstsq", "spsolve"]


class DegenerateFit(InputError):
    """A fit with too little to go on (see the module docstring)."""


def require_finite(what: str, *arrays) -> None:
    """A :class:`DegenerateFit` about ``what`` unless every array is finite."""
    import scipy.sparse

    for a in arrays:
        values = a.data if scipy.sparse.issparse(a) else np.asarray(a, dtype=np.float64)
        if not np.all(np.isfinite(values)):
            raise DegenerateFit(f"{what}: the values are not finite")


def svd(m: np.ndarray, what: str, compute_uv: bool = True):
    """``np.linalg.svd`` of a finite, non-empty ``m``; a :class:`DegenerateFit` otherwise."""
    m = np.asarray(m, np.float64)
    if m.size == 0:
        raise DegenerateFit(f"{what}: nothing to fit")
    require_finite(what, m)
    try:
        return np.linalg.svd(m, compute_uv=compute_uv)
    except np.linalg.LinAlgError as exc:
        raise DegenerateFit(f"{what}: {exc}") from None


def solve(a: np.ndarray, b: np.ndarray, what: str) -> np.ndarray:
    """``np.linalg.solve`` with finite input and output; a :class:`DegenerateFit` otherwise
    (a singular system included)."""
    require_finite(what, a, b)
    try:
        x = np.linalg.solve(a, b)
    except np.linalg.LinAlgError as exc:
        raise DegenerateFit(f"{what}: {exc}") from None
    require_finite(what, x)
    return x


def lstsq(a: np.ndarray, b: np.ndarray, what: str, min_rows: int = 1) -> np.ndarray:
    """The least-squares solution of ``a x = b`` (at least ``min_rows`` rows, finite, of
    full column rank); a :class:`DegenerateFit` otherwise."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    if len(a) < max(min_rows, 1):
        raise DegenerateFit(f"{what}: {len(a)} points, at least {max(min_rows, 1)} are needed")
    require_finite(what, a, b)
    try:
        x, _, rank, _ = np.linalg.lstsq(a, b, rcond=None)
    except np.linalg.LinAlgError as exc:
        raise DegenerateFit(f"{what}: {exc}") from None
    if rank < a.shape[1]:
        raise DegenerateFit(f"{what}: the points do not determine the fit (they lie in one place or on one line)")
    require_finite(what, x)
    return x


def spsolve(a, b, what: str) -> np.ndarray:
    """``scipy.sparse.linalg.spsolve`` with finite input and output; a
    :class:`DegenerateFit` otherwise (a singular matrix included)."""
    import warnings

    from scipy.sparse import linalg as sparse_linalg

    require_finite(what, a, b)
    with warnings.catch_warnings():
        warnings.simplefilter("error", sparse_linalg.MatrixRankWarning)
        try:
            x = sparse_linalg.spsolve(a, b)
        except (sparse_linalg.MatrixRankWarning, RuntimeError, np.linalg.LinAlgError) as exc:
            raise DegenerateFit(f"{what}: the system is singular ({exc})") from None
    require_finite(what, x)
    return np.asarray(x)
