"""FAP interpolation: values for the FAPs a partial stream never sets, derived from the
ones it does (the decoder-side defaults that MPEG-4's FaceDefTables/FIT mechanism lets
an encoder rely on).

The rules are data (``fap_interpolation.csv``: target, source, factor, rule), tried in
file order, and applied repeatedly so that they chain (a right outer lip corner can come
from the left inner one through symmetry, then inner -> outer):

* ``symmetry``: a left FAP copies its right twin and vice versa (the FAP directions are
  defined so that equal values are mirror-symmetric motion; for the eyeballs equal values
  are the same gaze direction);
* ``inner_outer``: inner and outer lip contours copy each other;
* ``lip_midpoint``: the lip midpoints between the corners and the middle take 0.85 of
  the middle's value;
* ``jaw_lip``: an open jaw without lower-lip FAPs drops the lower lip with it (and a
  lower lip dropped without open_jaw opens the jaw), so a stream of jaw values alone
  opens the mouth.

A FAP the stream has set, ever, is never interpolated: explicit values always win.
"""
from __future__ import annotations

import functools

import numpy as np

from ..face import tables

__all__ = ["FapInterpolator", "interpolation_rules", "RULE_KINDS"]

RULE_KINDS = ("symmetry", "inner_outer", "lip_midpoint", "jaw_lip")
MAX_PASSES = 4


@functools.cache
def interpolation_rules() -> tuple[tuple[int, int, float, str], ...]:
    """``(target, source, factor, rule)`` with FAP numbers, in priority order."""
    out = []
    for row in tables.read_table("fap_interpolation.csv"):
        kind = row["rule"].strip()
        if kind not in RULE_KINDS:
            raise ValueError(f"fap_interpolation.csv: unknown rule {kind!r}")
        out.append((tables.fap(row["target"].strip()).number, tables.fap(row["source"].strip()).number,
                    float(row["factor"]), kind))
    return tuple(out)


class FapInterpolator:
    """``fill(values, have) -> (values, filled)`` for one frame ``(68,)`` or many
    ``(F, 68)``; ``rules``: restrict to some of :data:`RULE_KINDS`.

    The rules depend only on which FAPs are set, which changes rarely in a stream, so
    each distinct mask is resolved once into a plan ``target <- factor * root source``
    (chains composed) and cached; applying a plan is one fancy-indexed assignment."""

    def __init__(self, rules: tuple[str, ...] = RULE_KINDS):
        self._rules = [(t - 1, s - 1, f) for t, s, f, kind in interpolation_rules() if kind in rules]
        self._plans: dict[bytes, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def plan(self, have: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(targets, sources, factors)`` (0-based FAP indices) for one mask."""
        have = np.asarray(have, bool)
        key = np.packbits(have).tobytes()
        got = self._plans.get(key)
        if got is not None:
            return got
        root = {k: (k, 1.0) for k in np.flatnonzero(have).tolist()}
        order = []
        if root and len(root) < len(have):
            for _ in range(MAX_PASSES):
                changed = False
                for t, s, f in self._rules:
                    if s in root and t not in root:
                        src, g = root[s]
                        root[t] = (src, g * f)
                        order.append(t)
                        changed = True
                if not changed:
                    break
        t = np.array(order, np.int64)
        src = np.array([root[k][0] for k in order], np.int64)
        fac = np.array([root[k][1] for k in order])
        got = (t, src, fac)
        if len(self._plans) < 4096:
            self._plans[key] = got
        return got

    def fill(self, values: np.ndarray, have: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``values`` FAP units and ``have`` (set by the stream) -> the completed values
        and a mask of the FAPs this filled in."""
        v = np.array(values, float, copy=True)
        have = np.asarray(have, bool)
        filled = np.zeros(have.shape, bool)
        if v.ndim == 1:
            t, s, f = self.plan(have)
            v[t] = f * v[s]
            filled[t] = True
            return v, filled
        patterns, inverse = np.unique(have, axis=0, return_inverse=True)
        inverse = np.asarray(inverse).ravel()
        for k, pattern in enumerate(patterns):
            t, s, f = self.plan(pattern)
            if len(t):
                rows = np.flatnonzero(inverse == k)
                v[np.ix_(rows, t)] = v[np.ix_(rows, s)] * f
                filled[np.ix_(rows, t)] = True
        return v, filled
