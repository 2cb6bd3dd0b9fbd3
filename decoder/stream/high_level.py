"""The high-level FAPs: visemes (FAP 1) and expressions (FAP 2), and how a FAP stream's
frames become the low-level FAP values that animate the head.

Visemes and expressions are defined as sets of low-level FAP values, in FAP units (so
they scale with each head's FAPUs), read from the package tables
``viseme_faps.csv`` and ``expression_faps.csv`` (one row per viseme/expression and FAP).

Per frame (ISO/IEC 14496-2 semantics; the choices made where the standard leaves room
are marked *choice* and explained in ``docs/visemes_and_expressions.md``):

* **Viseme** ``V = T[select1] * blend/63 + T[select2] * (1 - blend/63)``; viseme 0 is
  the neutral mouth (all zeros), so ``select2 = 0`` fades ``select1`` in and out.
* **Expression** ``E = X[select1] * intensity1/63 + X[select2] * intensity2/63``.
* **Combination** (*choice*): ``value = I + E + (L if the low-level FAP is active else V)``:
  a low-level FAP takes precedence over the viseme for that FAP when it is transmitted
  in this frame (whatever its value: the sender refined the mouth shape), or when it is
  held from an earlier frame with a non-zero value (a held 0 releases it to the viseme),
  or when FAP interpolation filled it in with a non-zero value; expressions add on top
  of everything, as the emotion of the whole face.
* ``init_face = 1`` (*choice*): the frame's expression becomes part of the neutral face
  ``I`` for the rest of the stream (until another ``init_face``), and is not added a
  second time while its fields are held.
* ``viseme_def = 1``: the low-level mouth FAPs transmitted in that frame become the
  new definition of viseme ``select1`` for the rest of the stream (FAPs of the viseme
  set that the frame does not transmit become 0).
* ``expression_def = 1``: the low-level FAPs transmitted in that frame become the new
  definition of expression ``select1``; they are the expression *at intensity1*, so the
  stored full-intensity definition is ``L * 63 / intensity1`` (or ``L`` at intensity 0).
* A definition frame's low-level FAPs are the definition: that frame shows them once,
  through FAP 1 or 2, and they are not held as low-level values afterwards.
* Like every FAP, FAP 1 and 2 hold their last transmitted fields while not sent.

:class:`HighLevelDecoder` is the streaming state machine (one frame at a time, for the
network path); :func:`resolve_sequence` runs it over a whole :class:`FapSequence`.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from ..face import tables
from .fap_file import FapSequence

__all__ = ["viseme_table", "expression_table", "viseme_values", "expression_values",
           "HighLevelDecoder", "resolve_sequence", "resolve_with_fields", "resolve_for_rig", "VISEME_FAPS", "BLEND_MAX"]

BLEND_MAX = 63.0          # viseme_blend and expression intensities run 0..63


def _load(csv_name: str, key: str, count: int) -> np.ndarray:
    out = np.zeros((count, tables.FAP_COUNT))
    for row in tables.read_table(csv_name):
        k = int(row[key])
        if not 0 <= k < count:
            raise ValueError(f"{csv_name}: {key} {k} out of range")
        fap = tables.fap(row["fap"].strip())
        if fap.number < 3:
            raise ValueError(f"{csv_name}: {row['fap']} is not a low-level FAP")
        out[k, fap.number - 1] = float(row["value"])
    out.setflags(write=False)
    return out


@functools.cache
def viseme_table() -> np.ndarray:
    """``(15, 68)`` FAP units: row ``k`` is viseme ``k`` (0 = none) as low-level FAPs."""
    return _load("viseme_faps.csv", "viseme", len(tables.visemes()))


@functools.cache
def expression_table() -> np.ndarray:
    """``(7, 68)`` FAP units: row ``k`` is expression ``k`` (0 = neutral) at full intensity."""
    return _load("expression_faps.csv", "expression", len(tables.expressions()))


#: The FAPs (numbers) that some viseme moves: the mouth set that ``viseme_def`` redefines.
VISEME_FAPS = tuple(int(k) + 1 for k in np.flatnonzero(np.any(viseme_table() != 0, axis=0)))


def viseme_values(select1: int, select2: int = 0, blend: float = BLEND_MAX,
                  table: np.ndarray | None = None) -> np.ndarray:
    """The low-level FAPs (68, FAP units) of a viseme blend."""
    t = viseme_table() if table is None else table
    b = float(np.clip(blend, 0.0, BLEND_MAX)) / BLEND_MAX
    return t[_index(select1, len(t))] * b + t[_index(select2, len(t))] * (1.0 - b)


def expression_values(select1: int, intensity1: float, select2: int = 0, intensity2: float = 0.0,
                      table: np.ndarray | None = None) -> np.ndarray:
    """The low-level FAPs (68, FAP units) of one or two expressions at their intensities."""
    t = expression_table() if table is None else table
    i1 = float(np.clip(intensity1, 0.0, BLEND_MAX)) / BLEND_MAX
    i2 = float(np.clip(intensity2, 0.0, BLEND_MAX)) / BLEND_MAX
    return t[_index(select1, len(t))] * i1 + t[_index(select2, len(t))] * i2


def _index(k, n: int) -> int:
    """Out-of-range selections (damaged or non-conforming streams) mean 'none'."""
    k = int(k)
    return k if 0 <= k < n else 0


@dataclass
class FrameInput:
    """One decoded frame, as the stream gives it."""

    values: np.ndarray            # (68,) FAP units, low-level values of this frame (0 where not sent)
    mask: np.ndarray              # (68,) bool: FAPs transmitted in this frame (index 0/1: FAP 1/2)
    viseme: np.ndarray            # (4,) select1, select2, blend, def
    expression: np.ndarray        # (6,) select1, intensity1, select2, intensity2, init_face, def


class HighLevelDecoder:
    """Turns stream frames into the 68 low-level values the rig takes, one frame at a
    time, holding unsent FAPs and the viseme/expression state (see the module docstring).

    ``interpolate``: fill FAPs the stream has never set from those it has
    (:mod:`.fap_interpolation`)."""

    def __init__(self, interpolate: bool = True, tabled=(), fit=None):
        """``tabled``: ``(1, viseme)`` / ``(2, expression)`` pairs that the face animates
        through its own tables (a substitute model): they are not turned into low-level
        values; :attr:`viseme` / :attr:`expression` hold the fields that select them.
        ``fit``: the FDP's Face Interpolation Table, which replaces the built-in rules."""
        from .fap_interpolation import FapInterpolator

        self.interpolate = interpolate
        self.tabled = tuple(tabled)
        self.fit = fit
        self._interp = FapInterpolator(fit=fit) if interpolate else None
        self.visemes = viseme_table().copy()
        self.expressions = expression_table().copy()
        for fap, k in self.tabled:
            table = self.visemes if fap == 1 else self.expressions
            if 0 < k < len(table):
                table[k] = 0.0
        self.held = np.zeros(tables.FAP_COUNT)
        self.have = np.zeros(tables.FAP_COUNT, bool)
        self.viseme = np.zeros(4)
        self.expression = np.zeros(6)
        self.initial_face = np.zeros(tables.FAP_COUNT)
        self._expression_consumed = False
        self._viseme_set = np.zeros(tables.FAP_COUNT, bool)
        self._viseme_set[[k - 1 for k in VISEME_FAPS]] = True

    def reset(self) -> None:
        self.__init__(self.interpolate, self.tabled, self.fit)

    def retarget(self, tabled=(), fit=None) -> None:
        """Go on for another face (a participant's own head arrived mid-stream): its
        tabled visemes / expressions and its Face Interpolation Table, keeping what the
        stream has set so far (held FAPs, selections, definitions)."""
        from .fap_interpolation import FapInterpolator

        if tuple(tabled) == self.tabled and fit is self.fit:
            return
        for fap, k in set(self.tabled) - set(tabled):       # the old face's tables: the built-in definitions again
            table, default = (self.visemes, viseme_table()) if fap == 1 else (self.expressions, expression_table())
            if 0 < k < len(table):
                table[k] = default[k]
        self.tabled, self.fit = tuple(tabled), fit
        self._interp = FapInterpolator(fit=fit) if self.interpolate else None
        for fap, k in self.tabled:
            table = self.visemes if fap == 1 else self.expressions
            if 0 < k < len(table):
                table[k] = 0.0

    def for_rig(self, values: np.ndarray, rig) -> np.ndarray:
        """A frame's values (:meth:`frame`) as ``rig.pose`` takes them: for a face with
        its own viseme / expression tables, the weights of those appended (see
        :func:`resolve_for_rig`)."""
        if not getattr(rig, "high_channels", None):
            return values
        return np.concatenate([values, rig.high_level_weights(self.viseme, self.expression)]).astype(values.dtype)

    def frame(self, values: np.ndarray, mask: np.ndarray, viseme=None, expression=None) -> np.ndarray:
        """Feed one frame; returns ``(68,)`` float FAP units (entries 0 and 1 are 0)."""
        mask = np.asarray(mask, bool)
        low = mask.copy()
        low[:2] = False
        values = np.asarray(values, float)
        self.held[low] = values[low]
        self.have |= low
        consumed = np.zeros_like(low)       # FAPs that went into a viseme/expression definition
        if mask[0] and viseme is not None:
            self.viseme = np.asarray(viseme, float)
            if self.viseme[3] >= 1:                                   # viseme_def
                k = _index(self.viseme[0], len(self.visemes))
                if k:
                    self.visemes[k] = np.where(self._viseme_set & low, values, 0.0)
                    self.visemes[k][~self._viseme_set] = 0.0
                    consumed |= self._viseme_set & low
        if mask[1] and expression is not None:
            self.expression = np.asarray(expression, float)
            self._expression_consumed = False
            e = self.expression
            if e[5] >= 1:                                             # expression_def
                k = _index(e[0], len(self.expressions))
                if k:
                    scale = BLEND_MAX / e[1] if e[1] > 0 else 1.0
                    self.expressions[k] = np.where(low, values, 0.0) * scale
                    consumed |= low
            if e[4] >= 1:                                             # init_face
                self.initial_face = expression_values(e[0], e[1], e[2], e[3], self.expressions)
                self._expression_consumed = True
        # a definition frame's FAPs are the definition: shown through FAP 1/2 (once), not
        # also as low-level values, and not held afterwards
        self.held[consumed] = 0.0
        low_values = self.held.copy()
        active = (low & ~consumed) | (self.have & (low_values != 0))
        if self._interp is not None:
            low_values, filled = self._interp.fill(low_values, self.have)
            active |= filled & (low_values != 0)
        v = viseme_values(self.viseme[0], self.viseme[1], self.viseme[2], self.visemes)
        out = np.where(active, low_values, v) + self.initial_face
        if not self._expression_consumed:
            e = self.expression
            out += expression_values(e[0], e[1], e[2], e[3], self.expressions)
        out[:2] = 0.0
        return out


def resolve_with_fields(seq: FapSequence, interpolate: bool = True, tabled=(),
                        fit=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Like :func:`resolve_sequence`, for a face with its own viseme / expression tables
    (``tabled``, see :class:`HighLevelDecoder`): ``(values (F, 68), viseme fields (F, 4),
    expression fields (F, 6))``, the fields as held in each frame."""
    n = len(seq)
    out = np.zeros((n, tables.FAP_COUNT), np.float32)
    vis = np.zeros((n, 4))
    exp = np.zeros((n, 6))
    dec = HighLevelDecoder(interpolate, tabled, fit)
    for i in range(n):
        out[i] = dec.frame(seq.values[i], seq.masks[i], seq.visemes[i], seq.expressions[i])
        vis[i], exp[i] = dec.viseme, dec.expression
    return out, vis, exp


def resolve_for_rig(seq: FapSequence, rig, interpolate: bool = True) -> np.ndarray:
    """The frames as ``rig.pose`` takes them: :func:`resolve_sequence`'s ``(F, 68)``, or,
    for a face that animates some visemes / expressions through its own tables (a rig
    with ``high_channels``), ``(F, 68 + H)``: the low-level values then the weights
    (0..63) of those visemes and expressions (``rig.high_level_weights``).  A rig whose
    FDP carried a Face Interpolation Table (``rig.interpolation``) interpolates by it."""
    tabled = tuple(getattr(rig, "high_channels", ()))
    fit = getattr(rig, "interpolation", None)
    if not tabled:
        return resolve_sequence(seq, interpolate, fit)
    values, vis, exp = resolve_with_fields(seq, interpolate, tabled, fit)
    weights = np.asarray([rig.high_level_weights(v, e) for v, e in zip(vis, exp)], np.float32)
    return np.hstack([values, weights.reshape(len(values), -1)])


def resolve_sequence(seq: FapSequence, interpolate: bool = True, fit=None) -> np.ndarray:
    """Every frame of ``seq`` as ``(F, 68)`` float32 low-level FAP values (FAP units),
    ready for :meth:`FaceRig.pose` (see the module docstring for the rules; ``fit``: a
    Face Interpolation Table that replaces the built-in interpolation rules)."""
    n = len(seq)
    out = np.zeros((n, tables.FAP_COUNT), np.float32)
    if n == 0:
        return out
    uses_high = bool(seq.masks[:, :2].any())
    if not uses_high and not interpolate:
        return seq.held_values()[0].astype(np.float32)
    if not uses_high:
        # low-level only: hold, then interpolate in one vectorised pass over all frames
        from .fap_interpolation import FapInterpolator

        held, have = seq.held_values()
        filled, _ = FapInterpolator(fit=fit).fill(held.astype(float), have)
        filled[:, :2] = 0.0
        return filled.astype(np.float32)
    dec = HighLevelDecoder(interpolate, fit=fit)
    for i in range(n):
        out[i] = dec.frame(seq.values[i], seq.masks[i], seq.visemes[i], seq.expressions[i])
    return out
