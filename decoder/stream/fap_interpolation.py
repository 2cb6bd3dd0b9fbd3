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

A Face Interpolation Table received with the FDP (``FIT``, read by
:mod:`..fdp.fat`) replaces these rules when present: its links are tried in order
(repeatedly, so they chain too), and a link derives a FAP of its child node once every
FAP of its parent node is set or derived, as the rational polynomial the table gives
(Lavagetto & Pockaj, IEEE TCSVT 11(10), 2001).  The built-in rules are themselves such a
table (:func:`..fdp.fat.default_fit`): one single-FAP node per FAP, ``N = factor * F``.
"""
from __future__ import annotations

import numpy as np

from ..face import tables

__all__ = ["MAX_DERIVED", "RULE_KINDS", "FapInterpolator", "interpolation_rules"]

RULE_KINDS = tables.INTERPOLATION_RULE_KINDS
#: ``(target, source, factor, rule)`` with FAP numbers, in priority order
interpolation_rules = tables.interpolation_rules
#: the magnitude a FIT's polynomial may give a derived FAP (FAP units; the widest FAP
#: ranges, the head rotations', reach 3e5 AU): beyond it the derived value is clipped,
#: and where a denominator is 0 or the value is not finite it is 0
MAX_DERIVED = 1e6


class _Rule:
    """One FIT rule compiled: 0-based indices, and, when it is ``c * F`` of one parent
    (the built-in rules' form), that parent and ``c``."""

    __slots__ = ("dc", "de", "imp", "linear", "nc", "ne", "parents", "target")

    def __init__(self, rule):
        self.target = int(rule.target) - 1
        self.parents = np.asarray(rule.parents, np.int64) - 1
        self.ne = np.asarray(rule.numerator_exp, np.int64).reshape(-1, len(self.parents))
        self.imp = np.asarray(rule.numerator_impulse, np.int64)
        self.nc = np.asarray(rule.numerator_coefs, float)
        self.de = np.asarray(rule.denominator_exp, np.int64).reshape(-1, len(self.parents))
        self.dc = np.asarray(rule.denominator_coefs, float)
        self.linear = None
        if len(self.nc) == 1 and len(self.dc) == 0 and self.imp[0] == 0 and self.ne[0].sum() == 1 \
                and self.ne[0].max() == 1:
            self.linear = (int(self.parents[int(np.argmax(self.ne[0]))]), float(self.nc[0]))

    @staticmethod
    def _poly(x: np.ndarray, exp: np.ndarray, coefs: np.ndarray, imp: np.ndarray | None) -> np.ndarray:
        terms = np.prod(x[:, None, :] ** exp[None, :, :], axis=2)          # (R, T)
        if imp is not None and np.any(imp):
            gate = np.ones_like(terms, dtype=bool)
            for t in np.flatnonzero(imp):
                gate[:, t] = x[:, imp[t] - 1] == 0
            terms = np.where(gate, terms, 0.0)
        return terms @ coefs

    def evaluate(self, x: np.ndarray) -> np.ndarray:
        """``x`` (R, P) the parents' values -> (R,) the target's."""
        with np.errstate(all="ignore"):
            n = self._poly(x, self.ne, self.nc, self.imp) if len(self.nc) else np.zeros(len(x))
            d = self._poly(x, self.de, self.dc, None) if len(self.dc) else 1.0
            out = n / d
        out = np.where(np.isfinite(out), out, 0.0)
        return np.clip(out, -MAX_DERIVED, MAX_DERIVED)


class FapInterpolator:
    """``fill(values, have) -> (values, filled)`` for one frame ``(68,)`` or many
    ``(F, 68)``; ``rules``: restrict the built-in rules to some of :data:`RULE_KINDS`;
    ``fit``: a Face Interpolation Table (:class:`..fdp.fat.InterpolationTable`) that
    replaces them.

    The rules depend only on which FAPs are set, which changes rarely in a stream, so
    each distinct mask is resolved once into a plan and cached: runs of ``target <-
    factor * source`` rules (chains composed) become one fancy-indexed assignment each,
    and a FIT's other polynomials are evaluated in order between them."""

    def __init__(self, rules: tuple[str, ...] = RULE_KINDS, fit=None):
        self.fit = fit
        if fit is None:
            self._rules = [_Lin(t - 1, s - 1, f) for t, s, f, kind in interpolation_rules() if kind in rules]
        else:
            self._rules = [_Rule(r) for r in fit.rules]        # in the links' order
        self._plans: dict[bytes, list] = {}

    def plan(self, have: np.ndarray) -> list:
        """The steps for one mask: ``("copy", targets, sources, factors)`` (0-based FAP
        indices, sources available before the step) and ``("rule", rule)``."""
        have = np.asarray(have, bool)
        key = np.packbits(have).tobytes()
        got = self._plans.get(key)
        if got is not None:
            return got
        avail = set(np.flatnonzero(have).tolist())
        steps: list = []
        root = {k: (k, 1.0) for k in avail}
        batch: list[int] = []

        def flush():
            if batch:
                steps.append(("copy", np.array(batch, np.int64), np.array([root[k][0] for k in batch], np.int64),
                              np.array([root[k][1] for k in batch])))
                batch.clear()

        if avail and len(avail) < len(have):
            for _ in range(len(have)):
                changed = False
                for r in self._rules:
                    t = r.target
                    if t in avail or not all(p in avail for p in r.parents.tolist()):
                        continue
                    if r.linear is not None:
                        src, g = root[r.linear[0]]
                        root[t] = (src, g * r.linear[1])
                        batch.append(t)
                    else:
                        flush()
                        root = {k: (k, 1.0) for k in avail}
                        steps.append(("rule", r))
                        root[t] = (t, 1.0)
                    avail.add(t)
                    changed = True
                if not changed:
                    break
        flush()
        if len(self._plans) < 4096:
            self._plans[key] = steps
        return steps

    def linear_plan(self, have: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For rules that are all ``target <- factor * source`` (the built-in ones): the
        plan of one mask as ``(targets, root sources, factors)``, 0-based FAP indices,
        every chain composed back to a FAP the stream sets (what the encoder asks)."""
        steps = self.plan(have)
        if any(s[0] != "copy" for s in steps) or len(steps) > 1:
            raise ValueError("a plan with other polynomials than factor * source has no linear form")
        if not steps:
            return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
        return steps[0][1], steps[0][2], steps[0][3]

    def fill(self, values: np.ndarray, have: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``values`` FAP units and ``have`` (set by the stream) -> the completed values
        and a mask of the FAPs this filled in."""
        v = np.array(values, float, copy=True)
        have = np.asarray(have, bool)
        filled = np.zeros(have.shape, bool)
        if v.ndim == 1:
            self._apply(v[None], filled[None], self.plan(have), slice(None))
            return v, filled
        patterns, inverse = np.unique(have, axis=0, return_inverse=True)
        inverse = np.asarray(inverse).ravel()
        for k, pattern in enumerate(patterns):
            steps = self.plan(pattern)
            if steps:
                self._apply(v, filled, steps, np.flatnonzero(inverse == k))
        return v, filled

    @staticmethod
    def _apply(v: np.ndarray, filled: np.ndarray, steps: list, rows) -> None:
        for step in steps:
            if step[0] == "copy":
                _, t, s, f = step
                if isinstance(rows, slice):
                    v[:, t] = v[:, s] * f
                    filled[:, t] = True
                else:
                    v[np.ix_(rows, t)] = v[np.ix_(rows, s)] * f
                    filled[np.ix_(rows, t)] = True
            else:
                r = step[1]
                x = v[rows][:, r.parents]
                v[rows, r.target] = r.evaluate(x)
                filled[rows, r.target] = True


class _Lin:
    """A built-in rule: ``target <- factor * source``."""

    __slots__ = ("linear", "parents", "target")

    def __init__(self, target: int, source: int, factor: float):
        self.target = target
        self.parents = np.array([source], np.int64)
        self.linear = (source, factor)

