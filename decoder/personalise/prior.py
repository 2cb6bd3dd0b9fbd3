"""A statistical shape prior under the DFFD: the ICT Face Model's identity modes on the
generic head (``data/prior/ict_identity.npz``, built by ``tools/make_identity_prior.py``
from the ICT Face Model, MIT; ``docs/personalisation.md``).

The feature points fix the face at 84 places at most; between them the DFFD can only
interpolate smoothly.  A prior learnt from scans knows what lies between: the fullness
of the cheeks, the nose's bridge and wings, the jaw line.  Given feature points:

1. :meth:`IdentityPrior.fit` finds the mode coefficients ``w`` (in standard deviations)
   and the similarity transform together: regularised least squares,
   ``min |s R p + t - (g + B w)|^2 + lambda |w|^2`` over the given points (``g``: the
   generic feature points, ``B``: each mode's feature-point displacement), alternating
   with the similarity fit.  ``lambda = (NOISE x head height)^2`` is a Gaussian prior
   on ``w`` against the points' misfit.
2. The head takes the fitted shape (:meth:`IdentityPrior.shape`), missing feature
   points come from it, and the DFFD then moves the given points the rest of the way,
   so that they stay exact.

The first :data:`MODES` modes are used; the file has more.  ``MODES`` and ``NOISE`` were
chosen by cross-validation on test identities that neither the tests nor the benchmark
use (``tools/make_identity_prior.py --cv``).  The higher modes fit the points better,
but the surface between them worse.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from importlib import resources

import numpy as np

from ..face.head import HeadModel
from .degenerate import solve
from .feature_points import Similarity, fit_similarity

__all__ = ["MODES", "NOISE", "IdentityPrior", "PriorFit", "identity_prior", "prior_data"]

#: modes used by the fit (cross-validated: tools/make_identity_prior.py --cv)
MODES = 10
#: the points' misfit the fit allows, as a fraction of the head's height (sets lambda)
NOISE = 0.002
#: alternations of the similarity and the mode fit
ROUNDS = 4
#: the rigid parts, in the data file's order
PARTS = ("eye_l", "eye_r", "teeth_upper", "teeth_lower", "tongue")


@dataclass(frozen=True)
class PriorFit:
    weights: np.ndarray         # (K,) mode coefficients, standard deviations
    transform: Similarity       # sender's frame -> generic frame, fitted with the shape
    feature_points: np.ndarray  # (84, 3) the fitted shape's feature points (generic frame)


@dataclass(frozen=True, eq=False)
class IdentityPrior:
    """The modes on one head's vertices: ``modes`` (K, N, 3) model units per standard
    deviation, ``basis`` (K, 84, 3) the feature points' displacement per mode."""

    modes: np.ndarray
    basis: np.ndarray
    height: float

    def shape(self, weights: np.ndarray) -> np.ndarray:
        """``(N, 3)`` vertex displacements (model units) of mode coefficients ``weights``."""
        w = np.asarray(weights, float)
        return np.tensordot(w, self.modes[:len(w)], axes=1)

    def fit(self, points: np.ndarray, index, generic_fp: np.ndarray, modes: int | None = None,
            noise: float | None = None) -> PriorFit:
        """Fit ``modes`` modes (default :data:`MODES`) and the similarity to ``points``
        (the sender's, (P, 3)) of feature points ``index`` (positions in the standard's
        order); ``generic_fp``: the head's own (84, 3); ``noise``: default :data:`NOISE`."""
        pts = np.asarray(points, float)
        idx = np.asarray(index, np.int64)
        K = min(int(MODES if modes is None else modes), len(self.modes))
        noise = NOISE if noise is None else noise
        B = self.basis[:K][:, idx].reshape(K, -1).T                 # (3P, K)
        lam = (float(noise) * self.height) ** 2
        A = B.T @ B + lam * np.eye(K)
        sim = fit_similarity(pts, generic_fp[idx], "the feature points")
        w = np.zeros(K)
        model = np.asarray(generic_fp, float)
        for _ in range(ROUNDS):
            r = (sim.apply(pts) - generic_fp[idx]).ravel()
            w = solve(A, B.T @ r, "the shape prior's fit to the feature points")
            model = generic_fp + np.tensordot(w, self.basis[:K], axes=1)
            sim = fit_similarity(pts, model[idx], "the feature points")
        return PriorFit(w, sim, model)


@functools.cache
def prior_data() -> dict:
    """The modes as the data file has them (read once): ``skin`` (K, skin vertices, 3) and
    ``parts`` (K, 5, 3), float32 model units per standard deviation."""
    with resources.files(__package__).joinpath("data", "prior", "ict_identity.npz").open("rb") as fh:
        d = np.load(fh)
        return {"skin": d["skin"].astype(np.float32), "parts": d["parts"].astype(np.float32)}


def identity_prior(head: HeadModel) -> IdentityPrior | None:
    """The prior on ``head`` (the generic head's topology; cached on it), or None for a
    head of another topology."""
    got = head._cache.get("identity_prior")
    if got is not None:
        return got
    d = prior_data()
    skin = head.part("skin")
    if d["skin"].shape[1] != skin.stop - skin.start:
        return None
    K = len(d["skin"])
    modes = np.zeros((K, head.n_vertices, 3), np.float32)
    modes[:, skin] = d["skin"]
    for j, part in enumerate(PARTS):
        modes[:, head.part(part)] = d["parts"][:, j][:, None]
    fp = head.feature_points
    basis = np.einsum("pk,mpkc->mpc", fp.weights, modes[:, fp.vertices]).astype(np.float64)
    prior = IdentityPrior(modes, basis, float(np.ptp(head.positions[:, 1])))
    head._cache["identity_prior"] = prior
    return prior
