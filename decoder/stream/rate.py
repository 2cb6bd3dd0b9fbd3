"""Rate-distortion control of the FBA encoder: the smallest stream whose decoded feature
points stay within a budget of where the source puts them.

The decoder is fixed by the standard; everything below is an encoder's free choice
within the syntax of :mod:`.bitstream`.

**The error measure** (on the generic head; :func:`error_weights`): a translational
FAP's value error times its FAPU; a rotation's angle error times the largest distance,
from the rotation's pivot, of a feature point it moves (measured on the rig: the head
turns about 7.1, the eyeballs about their centres).  A frame's error is the largest over
its FAPs, of the *resolved* values (holds, interpolation, visemes and expressions
applied, as the player shows them), in % of the generic head's height
(:func:`stream_error`, which knows nothing of the encoder).

**The levers** (:func:`encode_rd`), per intra period (at most ``max_intra_period``
frames; a new one also where the source sets a FAP for the first time):

* ``fap_quant``: the coarsest that keeps every FAP's quantiser step within twice its
  budget (and the viseme blends within theirs), three-quarters and half of it; the one
  whose period codes smallest is kept (its bits estimated exactly for the FAP values:
  the lineage's adaptive model has a closed form, :func:`_estimate`);
* the reconstructed values: for each FAP, the levels that stay within the budget are a
  band per frame; the path holds one level as long as the band allows (the "stabbing"
  of the bands: the fewest changes), and a change moves to the level, among those that
  last longest, nearest the old one.  The coded differences are then mostly 0 and the
  adaptive models make them cheap;
* masks: a FAP whose source stays within its budget of the value the decoder holds
  (the last one sent) is not sent in that period (not in streams with visemes or
  expressions, which show through the FAPs not sent; there the FAPs others are
  interpolated from are 0 exactly where the source's are, as an interpolated 0 lets
  them show through);
* left/right twins: where one path fits both twins' bands, both take it and the right
  one is left to the decoder (``fap_mask_type`` 2);
* the decoder's interpolation: a FAP that the player rebuilds from others within its
  budget (outer lips from inner ones, lip midpoints from the middle: the default
  interpolation MPEG-4 leaves to the decoder, ``fap_interpolation.csv``) is never sent,
  and the FAP it comes from is held to a band that suits both (low-level streams);
* the inter ranges: as tight as the chosen path needs (:meth:`PlaneEncoder.needed_ranges`).
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from ..face import tables
from .bits import BitWriter
from .bitstream import (
    END_CODE,
    FBA_OBJECT_START_CODE,
    FBA_PLANE_START_CODE,
    RANGE_DELTA,
    PlaneEncoder,
    default_quantisation,
    default_ranges,
    lr_pairs,
    pad_before_start_code,
    range_bound,
    transmitted_mask,
)
from .fap_file import FAP_COUNT, FapSequence

__all__ = ["DEFAULT_MAX_ERROR", "RdResult", "coarsest_quant", "encode_rd", "error_weights", "fap_budgets", "head_height",
           "interpolation_drops", "interpolation_roots", "level_bands", "stream_error"]

#: the default budget, % of the head's height
DEFAULT_MAX_ERROR = 0.1


@functools.cache
def _generic():
    from ..face.rig import generic_rig

    rig = generic_rig()
    points = rig.head.feature_points.positions(rig.pose(np.zeros(FAP_COUNT, np.float32)).positions)
    return rig, float(np.ptp(points[:, 1]))


def head_height() -> float:
    """H, the error's yardstick: the vertical extent of the 84 feature points of the
    head the stream is measured on, the generic one (2.39 model units, decimetres:
    0.1 % of it is 0.24 mm)."""
    return _generic()[1]


@functools.cache
def error_weights() -> np.ndarray:
    """``(68,)``: model units of feature-point motion per FAP unit of error, on the generic
    head.  Translations: the FAP's FAPU.  Rotations: the largest feature-point motion of
    a small turn (0.02 rad), per angle unit, i.e. the largest distance from the pivot.
    FAPs 1 and 2 (high level) are 0 here: their error is measured through the values
    they resolve to."""
    rig, _ = _generic()
    head = rig.head
    w = np.zeros(FAP_COUNT)
    rest = head.feature_points.positions(rig.pose(np.zeros(FAP_COUNT, np.float32)).positions)
    for k in range(2, FAP_COUNT):
        fap = tables.faps()[k]
        if not fap.is_rotation:
            w[k] = rig.fapu.unit(fap.fapu) if fap.fapu else 0.0
            continue
        a = 0.02 / tables.AU
        v = np.zeros(FAP_COUNT, np.float32)
        v[k] = a
        moved = head.feature_points.positions(rig.pose(v).positions)
        w[k] = float(np.linalg.norm(moved - rest, axis=1).max()) / a
    return w


@functools.cache
def _blend_spans() -> tuple[np.ndarray, np.ndarray]:
    """Per FAP, model units of motion per unit (of 63) of viseme blend and of expression
    intensity: the largest weighted difference between two visemes (two expressions,
    or one and none), / 63."""
    from .high_level import expression_table, viseme_table

    w = error_weights()
    out = []
    for table in (viseme_table(), expression_table()):
        t = np.asarray(table, float)
        out.append((np.maximum(t.max(axis=0), 0.0) - np.minimum(t.min(axis=0), 0.0)) * w / 63.0)
    return out[0], out[1]


def stream_error(source: FapSequence, decoded: FapSequence) -> np.ndarray:
    """Per frame, the largest feature-point error of ``decoded`` against ``source`` (the
    same frames), in % of the head's height: resolved values, weighted by
    :func:`error_weights`.  Independent of how the stream was coded."""
    from .high_level import resolve_sequence

    if len(source) != len(decoded) or not np.array_equal(source.frame_numbers, decoded.frame_numbers):
        raise ValueError("the decoded stream has other frames than the source")
    a = resolve_sequence(source).astype(np.float64)
    b = resolve_sequence(decoded).astype(np.float64)
    if not len(a):
        return np.zeros(0)
    return (np.abs(a - b) * error_weights()).max(axis=1) / head_height() * 100.0


@dataclass
class RdResult:
    data: bytes
    reconstructed: FapSequence            # what the encoder expects a decoder to give
    intra_planes: int
    quants: list[int]                     # fap_quant of each intra period
    max_error: float                      # the budget, % of head height
    clipped: dict[int, int]
    #: the syntax's own floor for this stream, % of head height: half the finest
    #: quantiser step (fap_quant 1) of the FAPs it sends, weighted; a budget below it
    #: is met only up to it (head rotations: 0.058 %)
    error_floor: float = 0.0

    @property
    def bits(self) -> int:
        return len(self.data) * 8


def _path(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Integer levels, one per frame, each within ``[lo, hi]`` (lo <= hi), changing as
    rarely as possible (the runs where the bands share a level).  A change is the one
    already made most often in this path that reaches the new run (the adaptive models
    make a repeated difference cheap: a new one costs about log2 of the alphabet), else
    the smallest; the first level is the one nearest 0."""
    n = len(lo)
    out = np.empty(n, np.int64)
    level = None
    made: dict[int, int] = {}                       # change -> times made
    i = 0
    while i < n:
        a, b = lo[i], hi[i]
        j = i + 1
        while j < n and max(a, lo[j]) <= min(b, hi[j]):
            a, b = max(a, lo[j]), min(b, hi[j])
            j += 1
        if level is None or a <= level <= b:
            level = min(max(0 if level is None else level, a), b)
        else:
            lo_d, hi_d = int(a - level), int(b - level)
            known = [d for d in made if lo_d <= d <= hi_d]
            d = max(known, key=lambda d: (made[d], -abs(d))) if known else (lo_d if lo_d > 0 else hi_d)
            made[d] = made.get(d, 0) + 1
            level += d
        out[i:j] = level
        i = j
    return out


def _bands(x: np.ndarray, tol, step: int, keep_zero: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The levels within ``tol`` of ``x`` at quantiser ``step`` (at least the nearest).
    ``keep_zero``: a value is 0 exactly where the source's is (with visemes or
    expressions, a FAP interpolated to exactly 0 lets them show through)."""
    lo = np.ceil((x - tol) / step - 1e-9).astype(np.int64)
    hi = np.floor((x + tol) / step + 1e-9).astype(np.int64)
    near = np.rint(x / step).astype(np.int64)
    if keep_zero:
        zero = x == 0
        lo[zero] = hi[zero] = 0
        pos, neg = (x > 0) & (lo <= 0), (x < 0) & (hi >= 0)
        lo[pos] = 1
        hi[neg] = -1
        near = np.where(x > 0, np.maximum(near, 1), np.where(x < 0, np.minimum(near, -1), 0))
    bad = lo > hi
    lo[bad] = hi[bad] = near[bad]
    return lo, hi


def encode_rd(seq: FapSequence, max_error: float = DEFAULT_MAX_ERROR, max_intra_period: int | None = None,
              plane_start_codes: str = "intra", interpolation: bool = True) -> RdResult:
    """Encode ``seq`` as small as this control can while every frame's error
    (:func:`stream_error`) stays within ``max_error`` (% of the head's height).

    ``max_intra_period``: frames between intra planes at most (default: one second), so
    that a receiver joining late waits no longer.  ``interpolation``: leave out the FAPs
    that the decoder's interpolation rebuilds within budget (outer lips from inner ones,
    lip midpoints; see :func:`interpolation_drops`); False sends every FAP the source sets,
    for players that do not interpolate."""
    if not max_error > 0 or not math.isfinite(max_error):
        raise ValueError("the error budget must be a positive number (% of the head's height)")
    if plane_start_codes not in ("intra", "all"):
        raise ValueError(f"plane_start_codes must be 'intra' or 'all', not {plane_start_codes!r}")
    n = len(seq)
    period_max = max(1, int(max_intra_period if max_intra_period is not None else round(seq.fps)))
    tol = fap_budgets(max_error)                                       # FAP units
    qp, _, _ = default_quantisation()
    held, have = seq.held_values()
    target = held.astype(np.float64)
    tols = np.broadcast_to(tol, target.shape).copy()                    # FAP units, per frame
    fields = _held_fields(seq)
    definitions = bool(np.any(seq.masks[:, 0] & (seq.visemes[:, 3] != 0)) or
                       np.any(seq.masks[:, 1] & (seq.expressions[:, 5] != 0)))
    if definitions:
        # a frame that (re)defines a viseme or an expression consumes its low-level
        # values as the definition: they are not values to hold, and the dead band,
        # the masks and the blends cannot be chosen around them; such streams (rare)
        # are coded as closely as the syntax allows, frame by frame
        return _finest(seq, max_error, period_max, plane_start_codes)
    if interpolation and n and not seq.masks[:, :2].any():
        dropped = interpolation_drops(target, have[0], tols, qp)
        have = have & ~dropped
    # the frames where the source sets a FAP (or FAP 1/2) for the first time start periods
    grows = np.zeros(n, bool)
    if n:
        grows[0] = True
        grows[1:] = np.any(have[1:] & ~have[:-1], axis=1)
    fps = PlaneEncoder(seq.fps, 1).fps                 # the frame rate as coded
    # once with the quantisers that twice the budgets allow; once more, where some
    # period would also fit a coarser one, letting each such period take it where it
    # codes smaller: the smaller stream is kept (a coarser period can cost its
    # neighbours their ranges again, which one period alone cannot see)
    w, rec, quants, clipped, intra_planes, coarser = _periods(seq, n, period_max, grows, target, tols, have, fields,
                                                              tol, qp, fps, plane_start_codes, False)
    if coarser:
        other = _periods(seq, n, period_max, grows, target, tols, have, fields, tol, qp, fps, plane_start_codes, True)
        if len(other[0]) < len(w):
            w, rec, quants, clipped, intra_planes, _ = other
    return RdResult(w.to_bytes(), rec, intra_planes, quants, float(max_error), clipped, _error_floor(seq))


def _periods(seq, n, period_max, grows, target, tols, have, fields, tol, qp, fps, plane_start_codes, coarser):
    """The stream, period by period: ``(writer, reconstruction, quants, clipped, intra
    planes, whether a period would fit a coarser fap_quant)``; ``coarser``: take it
    where it codes smaller."""
    w = BitWriter()
    w.start_code(FBA_OBJECT_START_CODE)
    rec = FapSequence(seq.version, seq.name, fps, np.zeros_like(seq.masks), np.zeros_like(seq.values),
                      np.zeros_like(seq.visemes), np.zeros_like(seq.expressions), seq.frame_numbers.copy(),
                      source=seq.source)
    sent_before = np.zeros(FAP_COUNT, bool)
    decoder_holds = np.zeros(FAP_COUNT, np.int64)      # what the decoder shows for an unsent FAP
    held = None                                        # the ranges a decoder holding them has
    quants, clipped, intra_planes = [], {}, 0
    any_coarser = False
    i = 0
    while i < n:
        end = i + 1
        while end < n and end - i < period_max and not grows[end]:
            end += 1
        fq, mask, trial, fits = _best_period(seq, i, end, target, tols, have[i], fields, tol, qp, sent_before,
                                             decoder_holds, fps, plane_start_codes, held, coarser)
        any_coarser |= fits
        quants.append(fq)
        intra_planes += 1
        for k, c in trial.clipped.items():
            clipped[k] = clipped.get(k, 0) + c
        w.start_code(FBA_PLANE_START_CODE)
        w.extend(trial.writer, 32)                    # the period after its plane start code
        rec.values[i:end] = np.clip(trial.values, -2**31 + 1, 2**31 - 1)
        rec.visemes[i:end], rec.expressions[i:end], rec.masks[i:end] = trial.visemes, trial.expressions, trial.masks
        held = trial.held
        sent_before[2:] |= mask[2:]
        decoder_holds[2:][mask[2:]] = trial.values[-1, 2:][mask[2:]]
        i = end
    w.start_code(END_CODE)
    return w, rec, quants, clipped, intra_planes, any_coarser


def interpolation_drops(target: np.ndarray, have: np.ndarray, tols: np.ndarray, qp: np.ndarray,
                        candidates: np.ndarray | None = None) -> np.ndarray:
    """The FAPs never to send because the decoder's interpolation (inner/outer lips, lip
    midpoints, jaw and lip; ``fap_interpolation.csv``) rebuilds them within their
    budgets from FAPs that are sent; ``have``: the FAPs set from the first frame on,
    ``candidates``: those that may be left out (default: all of them).  ``target``,
    ``tols``: (frames, 68) values and budgets, FAP units.  The sources' targets and
    budgets are narrowed (in place) to what keeps both within budget, and every
    frame's narrowed band still holds a level at ``fap_quant`` 1.  Left/right twins are
    left to ``fap_mask_type`` 2, period by period."""
    from .fap_interpolation import interpolation_rules

    interp = _player_interpolator()         # the player's plan: every rule, in its order
    dropped = np.zeros(FAP_COUNT, bool)
    best = None

    def narrowed(trial):
        """Per source FAP, its band (lo, hi) narrowed for the FAPs of ``trial`` left to
        the interpolation; None if one of them cannot be rebuilt within budget."""
        targets, roots, factors = interp.linear_plan(have & ~trial)
        where = dict(zip(targets.tolist(), zip(roots.tolist(), factors.tolist())))
        bands = {}
        for d in np.flatnonzero(trial).tolist():
            if d not in where:
                return None
            r, f = where[d]
            if f == 0:
                return None
            lo, hi = bands.get(r) or (target[:, r] - tols[:, r], target[:, r] + tols[:, r])
            a, b = (target[:, d] - tols[:, d]) / f, (target[:, d] + tols[:, d]) / f
            if f < 0:
                a, b = b, a
            lo, hi = np.maximum(lo, a), np.minimum(hi, b)
            if np.any(np.ceil(lo / qp[r] - 1e-9) * qp[r] > hi + 1e-9):
                return None
            bands[r] = (lo, hi)
        return bands

    if candidates is not None:
        # the common case of a check: every candidate still fits, at once
        whole = np.asarray(candidates, bool) & np.asarray(have, bool)
        whole[:2] = False
        got = narrowed(whole) if whole.any() else None
        if got is not None:
            dropped, best = whole, got
    for t, _s, _f, kind in interpolation_rules() if best is None else ():
        d = t - 1
        if kind == "symmetry" or d < 2 or not have[d] or dropped[d] or \
                (candidates is not None and not candidates[d]):
            continue
        trial = dropped.copy()
        trial[d] = True
        got = narrowed(trial)
        if got is not None:
            dropped, best = trial, got
    # a decoder may copy a twin that is sent into one that is not (the reference
    # lineage's interpolateLR): a twin is left to the interpolation only with the other
    # (or when the source never sets the other)
    for left, right in lr_pairs():
        for a, b in ((left, right), (right, left)):
            if dropped[a] and not dropped[b] and have[b]:
                dropped[a] = False          # its sources stay narrowed: still within budget
    for r, (lo, hi) in (best or {}).items():
        target[:, r] = (lo + hi) / 2
        tols[:, r] = (hi - lo) / 2
    return dropped


def _finest(seq: FapSequence, max_error: float, period: int, plane_start_codes: str) -> RdResult:
    from .bitstream import encode_fba

    res = encode_fba(seq, quant=1, intra_every=period, plane_start_codes=plane_start_codes)
    return RdResult(res.data, res.reconstructed, res.intra_planes, [1] * res.intra_planes, float(max_error),
                    res.clipped, _error_floor(seq))


def _error_floor(seq: FapSequence) -> float:
    """Half the finest quantiser step of the FAPs ``seq`` sends, weighted, in % of the
    head's height (:attr:`RdResult.error_floor`)."""
    qp, _, _ = default_quantisation()
    sent = seq.masks[:, 2:].any(axis=0)
    if not sent.any():
        return 0.0
    return float((qp[2:] / 2 * error_weights()[2:])[sent].max()) / head_height() * 100


def _held_fields(seq: FapSequence):
    """Per frame, the FAP 1/2 fields the decoder holds (the last sent), def/init bits
    only where the source sets them."""
    vis = seq.visemes.astype(np.int64).copy()
    exp = seq.expressions.astype(np.int64).copy()
    for col, arr in ((0, vis), (1, exp)):
        m = seq.masks[:, col]
        idx = np.where(m, np.arange(len(seq)), -1)
        last = np.maximum.accumulate(idx) if len(seq) else idx
        ok = last >= 0
        src = arr.copy()
        arr[ok] = src[last[ok]]
        arr[~ok] = 0
    vis[:, 3] = np.where(seq.masks[:, 0], seq.visemes[:, 3], 0)
    exp[:, 4] = np.where(seq.masks[:, 1], seq.expressions[:, 4], 0)
    exp[:, 5] = np.where(seq.masks[:, 1], seq.expressions[:, 5], 0)
    return vis, exp


def _best_period(seq, a, b, target, tols, have, fields, tol, qp, sent_before, decoder_holds, fps,
                 plane_start_codes, held=None, coarser=False):
    """``(fap_quant, mask (68,), trial, whether a coarser fap_quant would fit)`` for
    frames ``a:b`` (``coarser``: take that one where it codes smaller): the candidate quants, each
    planned and coded in full (a period starts with an intra plane, so its bits do not
    depend on what came before), the smallest kept.  ``target``, ``tols``: per frame,
    the value to reach and the budget around it (FAP units); ``tol``: the budgets."""
    x = target[a:b]
    t = tols[a:b]
    need = np.zeros(FAP_COUNT, bool)
    need[:2] = have[:2]
    # with visemes or expressions a FAP not sent lets them show through (the FAPs sent
    # override them): then every FAP set is sent
    high = bool(have[0] or have[1])
    for k in np.flatnonzero(have[2:]) + 2:
        if high or not sent_before[k] or np.any(np.abs(x[:, k] - decoder_holds[k]) > t[:, k]):
            need[k] = True
    # a decoder may copy a twin that is sent into one that is not, whatever the group's
    # mask type (the reference lineage's interpolateLR does): a twin held while the
    # other is sent is sent too (where the two share a path, fap_mask_type 2 then
    # leaves it to the decoder at no cost)
    for left, right in lr_pairs():
        if have[left] and have[right] and need[left] != need[right]:
            need[left] = need[right] = True
    low = np.flatnonzero(need[2:]) + 2
    top = coarsest_quant(x, t, need, tol)
    keep = interpolation_roots(have) if high else np.zeros(FAP_COUNT, bool)
    best = None
    candidates = sorted({top, max(1, (3 * top) // 4), max(1, top // 2)}, reverse=True)
    for fq in candidates:
        values = _values(x, low, t, qp * fq, keep)
        if len(candidates) == 1:
            best = (0.0, fq, values, None)
            break
        bits, ranges = _estimate(values, need, fq, qp, fps)
        if best is None or bits < best[0]:
            best = (bits, fq, values, ranges)
    _, fq, values, ranges = best
    trial = _Trial(seq, a, b, fq, need, values, fields, fps, plane_start_codes, ranges, held)
    coarsest = _coarsest_fitting(x, t, low, qp, top) if not (need[0] or need[1]) else top
    if coarser and coarsest > top:
        # a step over twice a budget may still leave a level within it in every frame of
        # this period: the coarsest such fap_quant is coded too, and kept if smaller
        values = _values(x, low, t, qp * coarsest, keep)
        other = _Trial(seq, a, b, coarsest, need, values, fields, fps, plane_start_codes,
                       _estimate(values, need, coarsest, qp, fps)[1], held)
        if len(other.writer) < len(trial.writer):
            return coarsest, need, other, True
    return fq, need, trial, coarsest > top


def _coarsest_fitting(x: np.ndarray, t: np.ndarray, low: np.ndarray, qp: np.ndarray, top: int) -> int:
    """The coarsest ``fap_quant`` from ``top`` on at which every frame's band of every
    FAP ``low`` (``x`` +- ``t``, FAP units) holds a level (a multiple of the step)."""
    if not len(low):
        return top
    a, b = (x[:, low] - t[:, low]), (x[:, low] + t[:, low])
    best = top
    for fq in range(top + 1, 32):
        step = (qp[low] * fq).astype(np.float64)
        if np.any(np.ceil(a / step - 1e-9) > np.floor(b / step + 1e-9)):
            break
        best = fq
    return best


def fap_budgets(max_error: float) -> np.ndarray:
    """``(68,)``: each FAP's budget in FAP units for an error of ``max_error`` % of the
    head's height (0 for FAPs 1 and 2)."""
    w = error_weights()
    budget = max_error / 100.0 * head_height()
    return np.where(w > 0, budget / np.maximum(w, 1e-30), 0.0)


def coarsest_quant(x: np.ndarray, tols: np.ndarray, mask: np.ndarray, tol: np.ndarray) -> int:
    """The coarsest ``fap_quant`` whose steps stay within twice the budget of every FAP
    sent (``mask``) that moves in ``x`` (frames, 68), ``tols`` its per-frame budgets, and
    whose blend rounding stays within the budget (``tol``: :func:`fap_budgets`).  A
    viseme shows only through the FAPs not sent (those sent override it); expressions
    add to every FAP."""
    qp, _, _ = default_quantisation()
    low = np.flatnonzero(mask[2:]) + 2
    ratios = [2 * tols[:, k].min() / qp[k] for k in low if np.any(x[:, k] != 0)] or [31.0]
    top = int(max(1, min(31, math.floor(min(ratios) + 1e-9))))
    if mask[0] or mask[1]:
        # each blend / intensity rounds by up to half a step, and their errors add up on
        # the FAPs they share (blend; intensities 1 and 2, also baked in by init_face)
        vis, exp = _blend_spans()
        shown = ~mask.copy()
        shown[:2] = False
        per_step = (vis[shown].max() if mask[0] and shown.any() else 0.0) + (2 * exp.max() if mask[1] else 0.0)
        budget = float(np.max(tol * error_weights()))
        if per_step > 0:
            top = max(1, min(top, int(2 * budget / per_step + 1e-9)))
    return top


def level_bands(x: np.ndarray, tol, step: int, keep_zero: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The quantiser levels (integers, at ``step``) within ``tol`` of ``x``, per frame:
    ``(lo, hi)`` (see :func:`_bands`)."""
    return _bands(np.asarray(x, np.float64), tol, step, keep_zero)


def _lgamma(x) -> np.ndarray:
    """``ln Γ`` of every element (the standard library's; small arrays)."""
    return np.array([math.lgamma(float(v)) for v in np.ravel(x)]).reshape(np.shape(x))


def _log2_rising(a: np.ndarray, n: np.ndarray) -> np.ndarray:
    """log2 of a (a+1) ... (a+n-1)."""
    return (_lgamma(a + n) - _lgamma(a)) / math.log(2)


def _estimate(values: np.ndarray, mask: np.ndarray, fq: int, qp: np.ndarray, fps: float):
    """The bits of a period's FAPs 3..68 at ``fap_quant`` (a fast stand-in for coding it):
    each intra value uniform over its range; each FAP's inter differences under the
    lineage's adaptive model, which is exactly the rising factorial of the alphabet over
    the product of the counts' factorials (no rescaling within a period); 5 bits for
    each range sent.  The FAP 1/2 fields and the headers cost the same at every quant.
    Returns ``(bits, (transmitted mask, new ranges))``, the latter for coding it."""
    tx = transmitted_mask(mask, values, True)
    low = np.flatnonzero(tx[2:]) + 2
    pe = PlaneEncoder(fps, fq)
    new = pe.needed_ranges(tx, values)
    if not len(low):
        return 0.0, (tx, new)
    imin, imax, _, _, _ = default_ranges(fq)
    step = qp[low] * fq
    levels = values[:, low] // step
    bits = 0.0
    top, bottom = imax[low].copy(), -imin[low]
    for which, bound in ((0, top), (1, bottom)):
        if new[which] is not None:
            bits += 5 * len(low)
            bound[:] = [range_bound(new[which][int(k)] * RANGE_DELTA, fq) for k in low]
    bits += float(np.log2(top + bottom + 1).sum())
    if len(values) > 1:
        up = np.array([range_bound(new[2][int(k)] * RANGE_DELTA, fq) for k in low])
        down = np.array([range_bound(new[3][int(k)] * RANGE_DELTA, fq) for k in low])
        bits += 10 * len(low)
        d = np.diff(levels, axis=0)
        n = len(d)
        size = (up + down + 1).astype(np.float64)
        bits += float(_log2_rising(size, n).sum())
        for j in range(len(low)):
            _, counts = np.unique(d[:, j], return_counts=True)
            bits -= float(_lgamma(counts + 1.0).sum()) / math.log(2)
    return bits, (tx, new)


@functools.cache
def _player_interpolator():
    """One interpolator for the encoder's questions (it caches a plan per mask)."""
    from .fap_interpolation import FapInterpolator

    return FapInterpolator()


def interpolation_roots(have: np.ndarray) -> np.ndarray:
    """``(68,)`` bool: the FAPs the player interpolates others from, given the FAPs set."""
    out = np.zeros(FAP_COUNT, bool)
    out[_player_interpolator().linear_plan(np.asarray(have, bool))[1]] = True
    return out


def _values(x: np.ndarray, low: np.ndarray, tol: np.ndarray, step: np.ndarray, keep_zero: np.ndarray) -> np.ndarray:
    """The reconstructed values of the period's sent FAPs ``low`` (multiples of their
    steps): ``x``, ``tol`` per frame and FAP."""
    """The reconstructed values of the period's sent FAPs (multiples of their steps)."""
    out = np.zeros((len(x), FAP_COUNT), np.int64)
    bands = {}
    for k in low.tolist():
        bands[k] = _bands(x[:, k], tol[:, k], int(step[k]), bool(keep_zero[k]))
    done = set()
    for left, right in lr_pairs():
        if left in bands and right in bands and step[left] == step[right]:
            lo = np.maximum(bands[left][0], bands[right][0])
            hi = np.minimum(bands[left][1], bands[right][1])
            if np.all(lo <= hi):                       # one path fits both: the decoder copies it
                p = _path(lo, hi) * step[left]
                out[:, left] = out[:, right] = p
                done.update((left, right))
    for k, (lo, hi) in bands.items():
        if k not in done:
            out[:, k] = _path(lo, hi) * step[k]
    return out


class _Trial:
    """One intra period coded at one ``fap_quant``: its bits (from its plane start code)
    and what a decoder reconstructs."""

    def __init__(self, seq, a, b, fq, mask, values, fields, fps, plane_start_codes, ranges=None, held=None):
        vis, exp = fields
        pe = PlaneEncoder(fps, fq, held)
        w = BitWriter()
        n = b - a
        self.values = np.zeros((n, FAP_COUNT), np.int64)
        self.visemes = np.zeros((n, 4), np.int64)
        self.expressions = np.zeros((n, 6), np.int64)
        self.masks = np.zeros((n, FAP_COUNT), bool)
        tx, new = ranges if ranges is not None else (None, None)
        if tx is None:
            tx = transmitted_mask(mask, values, True)
            new = pe.needed_ranges(tx, values)
        for i in range(a, b):
            intra = i == a
            skip = int(seq.frame_numbers[0]) if i == 0 else int(seq.frame_numbers[i] - seq.frame_numbers[i - 1] - 1)
            if i > a and plane_start_codes == "all":
                pad_before_start_code(w, pe.plane_start)
            if intra or plane_start_codes == "all":
                w.start_code(FBA_PLANE_START_CODE)
            j = i - a
            self.values[j], self.visemes[j], self.expressions[j] = pe.plane(
                w, intra=intra, frame_number=int(seq.frame_numbers[i]), skip=skip, mask=mask, values=values[j],
                visemes=vis[i], expressions=exp[i], tx=tx if intra else None, new_ranges=new if intra else None)
            self.masks[j] = mask
            for dst, _src in pe.fill:
                self.masks[j, dst] = True
        # a start code follows every period (the next one's, or the end code); the
        # period starts at a start code, so its bits keep their place in the byte
        pad_before_start_code(w, pe.plane_start)
        self.writer = w
        self.clipped = pe.clipped
        self.held = pe.held                   # the ranges a decoder holding them has after it
