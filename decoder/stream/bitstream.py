"""The binary FBA object bitstream of ISO/IEC 14496-2 (the FAP part): encoder and decoder.

The syntax is the one reconstructed from the MPEG-4 reference FAP codec's lineage
(``docs/bitstream.md`` explains it field by field).  In short::

    fba_object_start_code 0x000001BA
    { [fba_object_plane_start_code 0x000001BB]  plane }      (start code before every intra plane)
    visual_object_sequence_end_code 0x000001B1

    plane:  is_intra 1, paramset_mask 2 (01 = FAPs)
            intra: is_frame_rate 1 [frame_rate 8, seconds 4, frequency_offset 1]
                   is_time_code 1 [hours 5, minutes 6, marker 1, seconds 6]
            skip_frames 1 [number_of_frames_to_skip 4, repeated while 15; summed]
            intra: fap_quant 5; 10 x (marker 1, fap_mask_type 2, [group mask]);
                   gender 1; coding_type 1; is_i_new_max/min, is_p_new_max/min 4;
                   new ranges (5 bits each, marker before every 4th FAP of a group)
            then arithmetic-coded blocks: FAP 1 fields (+ viseme_def raw) if sent,
            FAP 2 fields (+ init_face, expression_def raw) if sent, and always the
            masked FAPs 3..68 (an empty block when none: its 2-bit flush)

Values: ``qstep = QP[k] * fap_quant`` (``QP`` = ``quant_step`` of ``faps.csv``).  Intra
planes code ``Q = quantise(value)`` as ``Q - Imin``; inter planes code the quantised
difference to the previous *reconstructed* value (DPCM), as ``Q - Pmin``.  Each FAP and
each FAP 1/2 field has its own intra and inter adaptive model, re-initialised at every
intra plane; the inter models adapt (intra planes, one value a FAP, use them uniform).

The reference lineage's conventions (Visage|SDK's codec; ``docs/bitstream.md`` says
where each comes from): a default range is rounded up to a multiple of 60, then divided
by ``fap_quant`` rounding down (FAP 63's 680 becomes 720); a new bound ``m`` (5 bits) is
``m * 60 // fap_quant``; the blend / intensity top is ``(63 + fap_quant // 2) //
fap_quant``; the FAP 3..68 block is always coded, even empty; ``fap_quant = 0`` means
no quantisation; the old start codes 0x101 / 0x103 are accepted; emulation prevention
counts only the bits of arithmetic blocks (:mod:`.bits`); ``fap_mask_type`` 1 and 2
both mean "a group mask follows", and with 2 a twin not sent copies the other.

Choices where the reconstruction is uncertain (also in ``docs/bitstream.md``):

* the marker before every 4th FAP in the new ranges counts every FAP of the group,
  sent or not (as the lineage);
* DCT coding (``coding_type = 1``) and body (BAP) planes are not supported: they raise
  :class:`BitstreamError` ("not supported"), never garbage;
* the plane's time code gives the frame number after a resynchronisation
  (``round(seconds * fps)``, if later than the last frame decoded).
"""
from __future__ import annotations

import collections
import functools
import math
from dataclasses import dataclass, field

import numpy as np

from ..face import tables
from ..limits import MAX_DAMAGE_REPORTS, MAX_FBA_FILE_BYTES, MAX_PLANE_FRAMES_SKIP, MAX_STREAM_FRAMES
from ..reading import read_input_file
from .arith import MAX_FREQUENCY, AdaptiveModel, ArithmeticDecoder, ArithmeticEncoder
from .bits import BitReader, BitstreamError, BitWriter, NeedMoreData
from .fap_file import EXPRESSION_FIELDS, FAP_COUNT, VISEME_FIELDS, FapSequence

__all__ = ["encode_fba", "decode_fba", "FbaStreamDecoder", "EncodeResult", "DecodeReport", "BitstreamError",
           "FBA_OBJECT_START_CODE", "FBA_PLANE_START_CODE", "FBA_OBJECT_START_CODE_OLD", "FBA_PLANE_START_CODE_OLD",
           "OBJECT_START_CODES", "PLANE_START_CODES", "END_CODE", "GROUP_BOUNDS", "range_bound", "blend_max",
           "default_ranges"]

FBA_OBJECT_START_CODE = 0xBA
FBA_PLANE_START_CODE = 0xBB
END_CODE = 0xB1
#: the pre-standard object and plane start codes (0x00000101, 0x00000103) that the
#: reference lineage's decoder still accepts
FBA_OBJECT_START_CODE_OLD = 0x01
FBA_PLANE_START_CODE_OLD = 0x03
OBJECT_START_CODES = (FBA_OBJECT_START_CODE, FBA_OBJECT_START_CODE_OLD)
PLANE_START_CODES = (FBA_PLANE_START_CODE, FBA_PLANE_START_CODE_OLD)
#: FAP groups 1..10 as 0-based FAP index ranges [GROUP_BOUNDS[g], GROUP_BOUNDS[g+1])
GROUP_BOUNDS = (0, 2, 18, 30, 38, 42, 47, 50, 60, 64, 68)
RANGE_DELTA = 60
#: frames held back after a jump before they go out without a time code's word (a stream
#: with no intra plane for that long has nothing to confirm them with)
MAX_HELD_FRAMES = 4096
#: FAP 1 / FAP 2 field ranges: select (max), and the blend/intensity maximum
VISEME_SELECT_MAX, EXPRESSION_SELECT_MAX, BLEND_MAX = 14, 6, 63
#: the new-range flags come as i_max, i_min, p_max, p_min; the range lists are kept as
#: [i_min, i_max, p_min, p_max]
NEW_RANGE_SLOT = (1, 0, 3, 2)


@functools.cache
def lr_pairs() -> tuple[tuple[int, int], ...]:
    """``(left, right)`` FAP indices (0-based) of the left/right twins in one group: what
    ``fap_mask_type`` 2 lets a decoder interpolate (a twin not sent copies the sent one;
    FAP directions make equal values mirror-symmetric motion)."""
    from .fap_interpolation import interpolation_rules

    faps = tables.faps()
    out = set()
    for target, source, factor, kind in interpolation_rules():
        a, b = sorted((target - 1, source - 1))
        if kind == "symmetry" and factor == 1.0 and faps[a].group == faps[b].group:
            out.add((a, b))                      # MPEG-4 numbers the left twin first
    return tuple(sorted(out))


def _group_of(k: int) -> int:
    """The FAP group (0..9) of FAP index ``k``."""
    return int(np.searchsorted(GROUP_BOUNDS, k, side="right")) - 1


def _lr_fill(group_types, mask: np.ndarray) -> tuple[tuple[int, int], ...]:
    """``(dst, src)``: the twins a plane's decoder fills, for the groups sent with
    ``fap_mask_type`` 2 and the transmitted ``mask``."""
    out = []
    for left, right in lr_pairs():
        if group_types[_group_of(left)] != 2:
            continue
        if mask[left] and not mask[right]:
            out.append((right, left))
        elif mask[right] and not mask[left]:
            out.append((left, right))
    return tuple(out)


@functools.cache
def default_quantisation() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per FAP (68 entries, in FAP order): the quantisation step at ``fap_quant`` 1 and
    the largest intra and inter magnitudes, in quantised steps, from the FAP table."""
    faps = tables.faps()
    qp = np.array([f.quant_step for f in faps], np.int64)
    imax = np.array([f.intra_range_q[1] if f.intra_range_q else 0 for f in faps], np.int64)
    pmax = np.array([f.inter_range_q[1] if f.inter_range_q else 0 for f in faps], np.int64)
    return qp, imax, pmax


def _ceil_div(a, b):
    return -(-a // b)


def range_bound(units, fq: int):
    """A range bound in coded levels from one in ``fap_quant`` 1 levels (a multiple of
    ``RANGE_DELTA``): divided by ``fap_quant`` rounding down; unscaled at
    ``fap_quant`` 0 (no quantisation).  Works on arrays."""
    return units // fq if fq else units


def blend_max(fq: int) -> int:
    """The largest coded viseme blend / expression intensity at ``fap_quant``:
    ``(63 + fap_quant // 2) // fap_quant`` (the quantised 63), 63 unquantised."""
    return (BLEND_MAX + fq // 2) // fq if fq else BLEND_MAX


def blend_value(level: int, fq: int) -> int:
    """A coded blend / intensity level as a value 0..63 (the top level at an even
    ``fap_quant`` reads 64: shown as 63)."""
    return min(level * fq, BLEND_MAX) if fq else level


def quantise(v: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The reference encoder's quantiser: ``0`` within ``q/2``, else ``(|v| + q/2) // q``."""
    v = np.asarray(v, np.int64)
    q = np.asarray(q, np.int64)
    level = np.where(np.abs(v) <= q // 2, 0, (np.abs(v) + q // 2) // q)
    return np.sign(v) * level


def _q1(v: int, q: int) -> int:
    """:func:`quantise` for one integer (the encoder's hot path)."""
    a = -v if v < 0 else v
    if a <= q // 2:
        return 0
    level = (a + q // 2) // q
    return -level if v < 0 else level


# --------------------------------------------------------------------------- state
class _Models:
    """Intra and inter models of every FAP and FAP 1/2 field for one intra period."""

    def __init__(self, ranges):
        imin, imax, pmin, pmax, fq = ranges
        self.intra = {}
        self.inter = {}
        self.plans = {}
        self.ranges = ranges
        blend = blend_max(fq)
        self.fields = {  # name: (intra lo, hi, inter lo, hi)
            "vs1": (0, VISEME_SELECT_MAX, -VISEME_SELECT_MAX, VISEME_SELECT_MAX),
            "vs2": (0, VISEME_SELECT_MAX, -VISEME_SELECT_MAX, VISEME_SELECT_MAX),
            "vb": (0, blend, -blend, blend),
            "es1": (0, EXPRESSION_SELECT_MAX, -EXPRESSION_SELECT_MAX, EXPRESSION_SELECT_MAX),
            "ei1": (0, blend, -blend, blend),
            "es2": (0, EXPRESSION_SELECT_MAX, -EXPRESSION_SELECT_MAX, EXPRESSION_SELECT_MAX),
            "ei2": (0, blend, -blend, blend),
        }

    def fap(self, k: int, intra: bool) -> tuple[AdaptiveModel, int]:
        table = self.intra if intra else self.inter
        got = table.get(k)
        if got is None:
            imin, imax, pmin, pmax, _ = self.ranges
            lo, hi = (int(imin[k]), int(imax[k])) if intra else (int(pmin[k]), int(pmax[k]))
            got = table[k] = (AdaptiveModel(hi - lo + 1), lo)
        return got

    def field(self, name: str, intra: bool) -> tuple[AdaptiveModel, int]:
        table = self.intra if intra else self.inter
        got = table.get(name)
        if got is None:
            lo_i, hi_i, lo_p, hi_p = self.fields[name]
            lo, hi = (lo_i, hi_i) if intra else (lo_p, hi_p)
            got = table[name] = (AdaptiveModel(hi - lo + 1), lo)
        return got


def default_ranges(fq: int):
    """The default ranges at ``fap_quant``: each default (``fap_quant`` 1 levels) rounded
    up to a multiple of ``RANGE_DELTA``, then :func:`range_bound` (FAP 63's 680 becomes
    720)."""
    qp, imax, pmax = default_quantisation()
    i = range_bound(_ceil_div(imax, RANGE_DELTA) * RANGE_DELTA, fq)
    p = range_bound(_ceil_div(pmax, RANGE_DELTA) * RANGE_DELTA, fq)
    return [-i.copy(), i.copy(), -p.copy(), p.copy(), fq]


def pad_before_start_code(w: BitWriter, plane_start: int) -> int:
    """Make the plane written from bit ``plane_start`` to the end of ``w`` safe before
    the start code that follows it; returns the bits added (0 or 4).

    A decoder that peeks for the next start code at the next byte boundary (one byte on
    from a boundary) without checking that the bits before it are stuffing, as the
    reference lineage's ``nextbits_bytealigned`` does, skips a plane that ends, with one
    stuffing bit, by that boundary: an inter plane of 6 or 7 bits.  Such a plane gets
    ``skip_frames`` = 1 with a count of 0 frames (4 bits more, the same frames), which
    takes it past the boundary."""
    n = len(w) - plane_start
    boundary = plane_start + 8 if plane_start % 8 == 0 else -(-plane_start // 8) * 8
    if plane_start + n + 1 > boundary:
        return 0
    at = plane_start + 3                        # is_intra (0), paramset_mask (2), skip_frames
    bits = w.bits_at(plane_start, 4)
    if bits != [0, 0, 1, 0]:
        raise ValueError(f"a plane of {n} bits that is not an inter plane without skipped frames")
    w.insert_raw(at, (1, 0, 0, 0, 0))
    return 4


@functools.cache
def default_range_steps() -> tuple[np.ndarray, np.ndarray]:
    """Per FAP, the default intra and inter bounds as new-range values ``m`` (the
    default in ``fap_quant`` 1 levels / 60, rounded up): sent, they mean the default at
    any ``fap_quant``."""
    _, imax, pmax = default_quantisation()
    return _ceil_div(imax, RANGE_DELTA), _ceil_div(pmax, RANGE_DELTA)


# --------------------------------------------------------------------------- encoder
@dataclass
class EncodeResult:
    data: bytes
    reconstructed: FapSequence         # what a decoder reconstructs (quantised values)
    intra_planes: int
    clipped: dict[int, int] = field(default_factory=dict)      # FAP -> values clipped to the range
    transmitted: np.ndarray | None = None  # (F, 68) the FAPs coded in each plane (twins left out)

    @property
    def bits(self) -> int:
        return len(self.data) * 8


def _frame_rate_fields(fps: float) -> tuple[int, int, int]:
    """``(frame_rate, seconds, frequency_offset)``: exact where a rate is a sixteenth
    (or one times 1000/1001), else the nearest sixteenth."""
    candidates = []
    for offset in (0, 1):
        base = fps * (1001 / 1000 if offset else 1.0)
        whole = int(math.floor(base + 1e-9))
        frac = int(round((base - whole) * 16))
        if frac == 16:
            whole, frac = whole + 1, 0
        if 1 <= whole <= 255 and abs((whole + frac / 16) * (1000 / 1001 if offset else 1.0) - fps) < 1e-3:
            return whole, frac, offset
        candidates.append((whole, frac, offset))
    if not 1.0 <= fps < 256.0 - 1 / 32:
        raise ValueError(f"a frame rate of {fps:g} frames/s cannot be coded (1 to 255.94)")
    return candidates[0]                     # the nearest codable rate (within 1/32 frame/s)


def _fps_of(whole: int, frac: int, offset: int) -> float:
    fps = whole + frac / 16.0
    return fps * 1000.0 / 1001.0 if offset else fps


def frame_fields(visemes: np.ndarray, expressions: np.ndarray) -> np.ndarray:
    """The seven arithmetic-coded FAP 1/2 fields of one frame: viseme select 1, select 2,
    blend, expression select 1, intensity 1, select 2, intensity 2."""
    return np.array([visemes[0], visemes[1], visemes[2], expressions[0], expressions[1], expressions[2],
                     expressions[3]], np.int64)


def transmitted_mask(mask: np.ndarray, period: np.ndarray, lr_interpolation: bool = True) -> np.ndarray:
    """What an intra period transmits: ``mask`` less the right twins that equal their left
    twin in every frame of ``period`` (``(frames, 68)`` values) and that the decoder can
    copy (``fap_mask_type`` 2).  A group where a twin is sent alone keeps both twins of
    its equal pairs: the decoder would fill in the lone one's missing twin."""
    tx = np.array(mask, bool)
    if not lr_interpolation:
        return tx
    lone = {_group_of(a) for a, b in lr_pairs() if mask[a] != mask[b]}
    for left, right in lr_pairs():
        if mask[left] and mask[right] and _group_of(left) not in lone and \
                np.array_equal(period[:, left], period[:, right]):
            tx[right] = False
    return tx


class PlaneEncoder:
    """The encoder's side of the closed loop, one plane at a time: the models, ranges and
    reconstructed values of the intra period, and the bits of each plane.

    :func:`encode_fba` drives it over a whole sequence (choosing each period's mask and
    ranges with the period in view); the live encoder (:mod:`.live`) drives it one
    frame at a time, choosing causally.  Either way the planes are the same syntax and a
    decoder cannot tell them apart."""

    def __init__(self, fps: float, quant: int = 1, held=None):
        """``fps``: frames/s (coded to the nearest sixteenth, see :func:`encode_fba`);
        ``quant``: fap_quant 1..31; ``held``: the ranges a decoder that keeps them
        across intra planes holds before the first plane (:attr:`held`; None: the
        stream starts here)."""
        if not 1 <= int(quant) <= 31:
            raise ValueError("fap_quant must be 1..31")
        self.fq = int(quant)
        qp, _, _ = default_quantisation()
        self.qstep = qp * self.fq
        self.rate = _frame_rate_fields(fps)
        self.fps = _fps_of(*self.rate)
        self.prev_vals = np.zeros(FAP_COUNT, np.int64)    # reconstructed values (FAP units)
        self.prev_fields = np.zeros(7, np.int64)
        self.models: _Models | None = None
        self.mask: np.ndarray | None = None               # the mask of the intra period
        self.tx: np.ndarray | None = None                 # ... less the twins the decoder copies
        self.fill: tuple[tuple[int, int], ...] = ()
        self.low = np.zeros(0, np.int64)                  # transmitted FAPs 3..68 (indices)
        self.clipped: dict[int, int] = {}                 # FAP number -> values clipped
        self.intra_planes = 0
        #: the ranges ([i_min, i_max, p_min, p_max], (68,) each, coded levels) that a
        #: decoder keeping them across intra planes holds, as the reference lineage's
        #: does (defaults made once, at the first intra plane's fap_quant; later ones
        #: replace only what they send): every intra plane sends the ranges where that
        #: differs from what it means, so both kinds of decoder read the same values
        self.held = None if held is None else [np.array(a, np.int64) for a in held]
        self.stale_inter_ranges = False                   # this period's inter ranges differ there
        self.plane_start = 0                              # the bit where the last plane began

    def set_quant(self, quant: int) -> None:
        """A new ``fap_quant`` (1..31) from the next plane on, which must be intra."""
        if not 1 <= int(quant) <= 31:
            raise ValueError("fap_quant must be 1..31")
        qp, _, _ = default_quantisation()
        self.fq = int(quant)
        self.qstep = qp * self.fq
        self.models = None                  # the next plane starts a period

    def needed_ranges(self, tx: np.ndarray, period: np.ndarray) -> list:
        """New range bounds for a period (see :func:`_needed_ranges`)."""
        low = np.flatnonzero(tx[2:]) + 2
        return _needed_ranges(period, low, self.qstep, default_ranges(self.fq), self.fq)

    def inter_steps(self, values: np.ndarray) -> np.ndarray:
        """The quantised differences an inter plane would code for ``values`` (68, FAP
        units), for the transmitted FAPs 3..68 (in :attr:`low` order)."""
        low = self.low
        return quantise(np.asarray(values, np.int64)[low] - self.prev_vals[low], self.qstep[low])

    def inter_fits(self, values: np.ndarray) -> bool:
        """Whether an inter plane codes ``values`` without clipping."""
        if self.models is None:
            return False
        d = self.inter_steps(values)
        _, _, pmin, pmax, _ = self.models.ranges
        return bool(np.all(d >= pmin[self.low]) and np.all(d <= pmax[self.low]))

    def plane(self, w: BitWriter, *, intra: bool, frame_number: int, skip: int, mask: np.ndarray,
              values: np.ndarray, visemes: np.ndarray, expressions: np.ndarray,
              tx: np.ndarray | None = None, new_ranges: list | None = None):
        """Write one plane to ``w`` and return what a decoder reconstructs from it:
        ``(values (68,), visemes (4,), expressions (6,))``.

        ``skip``: frames skipped before this one; ``frame_number``: for the intra
        plane's time code.  An intra plane starts a period: ``mask`` is the FAPs it
        carries, ``tx`` the mask less the twins the decoder copies (default ``mask``),
        ``new_ranges`` the new bounds ([i_max, i_min, p_max, p_min] -> {FAP index: m}
        or None; default: intra bounds where the values need them).  An inter plane
        codes the period's FAPs; ``mask`` must be the period's."""
        if skip < 0:
            raise ValueError("frame numbers must increase and start at 0 or later")
        if skip > MAX_PLANE_FRAMES_SKIP:
            raise ValueError(f"a gap of {skip} frames before frame {frame_number}: at most "
                             f"{MAX_PLANE_FRAMES_SKIP} frames can be skipped between planes")
        if not intra and self.models is None:
            raise ValueError("the first plane must be intra")
        if not intra and self.stale_inter_ranges:
            raise ValueError("an inter plane in a period that did not send its inter ranges, which a decoder "
                             "keeping ranges across intra planes holds otherwise")
        self.plane_start = len(w)
        values = np.asarray(values).astype(np.int64)
        fields = frame_fields(visemes, expressions)
        w.bit(1 if intra else 0)
        w.bits(1, 2)                                          # FAPs only
        if intra:
            whole, frac, offset = self.rate
            w.bit(1)
            w.bits(whole, 8), w.bits(frac, 4), w.bit(offset)
            secs = int(frame_number / self.fps + 1e-9)
            if secs < 32 * 3600:                              # 5 bits of hours
                w.bit(1)
                w.bits(secs // 3600, 5), w.bits((secs // 60) % 60, 6), w.bit(1), w.bits(secs % 60, 6)
            else:
                w.bit(0)
        _write_skip(w, skip)
        if intra:
            self._start_period(w, np.array(mask, bool), values, tx, new_ranges)
        models, mask, low = self.models, self.mask, self.low
        enc = ArithmeticEncoder(w)
        imin, imax, pmin, pmax, _ = models.ranges
        out = np.zeros(FAP_COUNT, np.int64)
        vis = np.zeros(VISEME_FIELDS, np.int64)
        exp = np.zeros(EXPRESSION_FIELDS, np.int64)
        # ---- FAP 1
        if mask[0]:
            vis[:3] = self._fields(enc, intra, fields, ("vs1", "vs2", "vb"), (0, 1, 2))
            enc.flush()
            vis[3] = int(visemes[3] != 0)
            w.bit(int(vis[3]))
        if mask[1]:
            exp[:4] = self._fields(enc, intra, fields, ("es1", "ei1", "es2", "ei2"), (3, 4, 5, 6))
            enc.flush()
            exp[4], exp[5] = int(expressions[4] != 0), int(expressions[5] != 0)
            w.bit(int(exp[4]))
            w.bit(int(exp[5]))
        # ---- FAPs 3..68: the block is always coded, even empty (its flush: 2 bits)
        if len(low):
            prev_vals, qstep = self.prev_vals, self.qstep
            for k in low.tolist():
                if intra:
                    q = _q1(int(values[k]), int(qstep[k]))
                    lo, hi = int(imin[k]), int(imax[k])
                    if not lo <= q <= hi:
                        self._count_clipped(k)
                        q = min(max(q, lo), hi)
                    m, lo = models.fap(k, True)
                    enc.encode(q - lo, m)
                    prev_vals[k] = q * qstep[k]
                else:
                    dq = _q1(int(values[k] - prev_vals[k]), int(qstep[k]))
                    lo, hi = int(pmin[k]), int(pmax[k])
                    if not lo <= dq <= hi:
                        self._count_clipped(k)
                        dq = min(max(dq, lo), hi)
                    m, lo = models.fap(k, False)
                    enc.encode(dq - lo, m)
                    m.update(dq - lo)
                    prev_vals[k] += dq * qstep[k]
                out[k] = min(max(prev_vals[k], -2**31 + 1), 2**31 - 1)   # as the decoder stores it
        enc.flush()
        for dst, src in self.fill:
            out[dst] = out[src]
        if mask[0]:
            out[0] = vis[2]
        if mask[1]:
            out[1] = exp[1]
        return out, vis, exp

    def _start_period(self, w: BitWriter, mask: np.ndarray, values: np.ndarray, tx, new) -> None:
        fq = self.fq
        self.intra_planes += 1
        tx = mask.copy() if tx is None else np.array(tx, bool)
        types = [0] * 10
        for g in range(10):
            lo, hi = GROUP_BOUNDS[g], GROUP_BOUNDS[g + 1]
            part = tx[lo:hi]
            types[g] = 2 if not np.array_equal(part, mask[lo:hi]) else \
                3 if part.all() else 0 if not part.any() else 1
        self.fill = _lr_fill(types, tx)
        self.mask, self.tx = mask, tx
        self.low = np.flatnonzero(tx[2:]) + 2
        chosen = new is not None              # by a caller that knows the period's length
        if new is None:
            new = self.needed_ranges(tx, values[None])
        new = list(new)
        ranges = default_ranges(fq)
        for which in range(4):
            for k, m_ in (new[which] or {}).items():
                bound = range_bound(m_ * RANGE_DELTA, fq)
                ranges[NEW_RANGE_SLOT[which]][k] = -bound if which in (1, 3) else bound
        held = self.held
        if held is None or held[1][2] == 0:
            # a decoder holding ranges makes the defaults at its first intra plane (while
            # FAP 3's i_max is 0), at that plane's fap_quant
            held = [np.array(a, np.int64) for a in default_ranges(fq)[:4]]
        low = self.low
        self.stale_inter_ranges = False
        for which in range(4):
            slot = NEW_RANGE_SLOT[which]
            if new[which] is None and len(low) and np.any(held[slot][low] != ranges[slot][low]):
                if which >= 2 and chosen:
                    # the caller's period is one plane: it uses no inter range, and the
                    # next intra plane sends them where needed
                    self.stale_inter_ranges = True
                    continue
                # the default at this fap_quant, sent: (ceil(default / 60) x 60) // fap_quant
                tops = default_range_steps()[0 if which < 2 else 1]
                new[which] = {int(k): int(tops[k]) for k in low}
        w.bits(fq, 5)
        for g in range(10):
            lo, hi = GROUP_BOUNDS[g], GROUP_BOUNDS[g + 1]
            w.bit(1)
            w.bits(types[g], 2)
            if types[g] in (1, 2):
                for b in tx[lo:hi]:
                    w.bit(int(b))
        w.bit(0)                                          # gender
        w.bit(0)                                          # coding_type 0
        flags = [new[k] is not None for k in range(4)]
        for f in flags:
            w.bit(int(f))
        for which in range(4):
            if flags[which]:
                _write_new_range(w, tx, new[which])
                slot = NEW_RANGE_SLOT[which]
                for k in low:               # what the plane sends for every masked FAP
                    bound = range_bound(new[which].get(int(k), 0) * RANGE_DELTA, fq)
                    ranges[slot][k] = held[slot][k] = -bound if which in (1, 3) else bound
        self.held = held
        self.models = _Models(_ranges_tuple(ranges))

    def _count_clipped(self, k: int) -> None:
        """FAP index ``k``, and its twin if the decoder copies it."""
        filled_from = {src: dst for dst, src in self.fill}
        for j in (k, filled_from.get(k)):
            if j is not None:
                self.clipped[j + 1] = self.clipped.get(j + 1, 0) + 1

    def _fields(self, enc, intra, fields, names, idx) -> list[int]:
        """Code FAP 1 or FAP 2 fields; returns what the decoder reconstructs."""
        out = []
        models, fq, prev_fields = self.models, self.fq, self.prev_fields
        for name, j in zip(names, idx):
            v = int(fields[j])
            quantised = name in ("vb", "ei1", "ei2")
            if quantised:
                v = _q1(min(max(v, 0), BLEND_MAX), fq)
            else:
                v = min(max(v, 0), VISEME_SELECT_MAX if name[0] == "v" else EXPRESSION_SELECT_MAX)
            m, lo = models.field(name, intra)
            if intra:
                enc.encode(v - lo, m)
            else:
                dv = v - int(prev_fields[j])
                enc.encode(dv - lo, m)
                m.update(dv - lo)
            prev_fields[j] = v
            out.append(blend_value(v, fq) if quantised else v)
        return out


def encode_fba(seq: FapSequence, quant: int = 1, intra_every: int | None = None,
               plane_start_codes: str = "intra", lr_interpolation: bool = True) -> EncodeResult:
    """Encode a FAP sequence.  ``quant``: fap_quant 1..31; ``intra_every``: frames
    between forced intra planes (default: one second); an intra plane is also sent at
    the first frame and whenever the set of transmitted FAPs changes.
    ``plane_start_codes``: "intra" (before every intra plane) or "all".
    ``lr_interpolation``: where a right FAP equals its left twin for a whole intra
    period, send only the left one, with ``fap_mask_type`` 2 for its group, and let the
    decoder copy it (the decoded stream is the same)."""
    if plane_start_codes not in ("intra", "all"):
        raise ValueError(f"plane_start_codes must be 'intra' or 'all', not {plane_start_codes!r}")
    pe = PlaneEncoder(seq.fps, quant)
    n = len(seq)
    every = max(1, int(intra_every if intra_every is not None else round(seq.fps)))
    w = BitWriter()
    w.start_code(FBA_OBJECT_START_CODE)
    rec = FapSequence(seq.version, seq.name, pe.fps, seq.masks.copy(),
                      np.zeros_like(seq.values), np.zeros_like(seq.visemes), np.zeros_like(seq.expressions),
                      seq.frame_numbers.copy(), source=seq.source)
    period_end = 0
    sent = np.zeros_like(seq.masks, dtype=bool)
    for i in range(n):
        mask = seq.masks[i]
        intra = i >= period_end
        # frames skipped before this plane (before the first: its frame number)
        skip = int(seq.frame_numbers[0]) if i == 0 else int(seq.frame_numbers[i] - seq.frame_numbers[i - 1] - 1)
        if i and (intra or plane_start_codes == "all"):
            pad_before_start_code(w, pe.plane_start)
        if intra or plane_start_codes == "all":
            w.start_code(FBA_PLANE_START_CODE)
        tx = new = None
        if intra:
            # the intra period: the frames up to the next mask change, at most `every`
            end = i + 1
            while end < n and np.array_equal(seq.masks[end], mask) and end - i < every:
                end += 1
            period_end = end
            tx = transmitted_mask(mask, seq.values[i:end], lr_interpolation)
            new = pe.needed_ranges(tx, seq.values[i:end])
        rec.values[i], rec.visemes[i], rec.expressions[i] = pe.plane(
            w, intra=intra, frame_number=int(seq.frame_numbers[i]), skip=skip, mask=mask, values=seq.values[i],
            visemes=seq.visemes[i], expressions=seq.expressions[i], tx=tx, new_ranges=new)
        sent[i] = pe.tx
    if n:
        pad_before_start_code(w, pe.plane_start)
    w.start_code(END_CODE)
    return EncodeResult(w.to_bytes(), rec, pe.intra_planes, pe.clipped, sent)

def _ranges_tuple(r):
    """``[i_min, i_max, p_min, p_max, fq]`` as a tuple."""
    return r[0], r[1], r[2], r[3], r[4]


def _needed_ranges(values: np.ndarray, low: np.ndarray, qstep: np.ndarray, ranges, fq: int):
    """New range bounds (5-bit multiples of RANGE_DELTA / fap_quant) for one intra
    period, per kind: [i_max, i_min, p_max, p_min] -> {fap index: m} or None.

    Intra bounds are sent only where the default is too small.  Inter bounds are always
    sent, as tight as the period's coded differences allow (separately up and down; 0
    for a FAP that does not move that way): a smaller alphabet costs fewer bits for
    every inter value until the models adapt, which is worth the 5 bits per FAP.  The
    coded differences are found by running the encoder's closed loop (quantised
    difference to the previous reconstruction), so the bounds are exact."""
    imin, imax, pmin, pmax, _ = ranges
    out = [None, None, None, None]
    if not len(low) or not len(values):
        return out
    q = qstep[low].astype(np.int64)
    first = quantise(values[0, low], q)

    def ms(need, lo=1):
        return {int(k): int(min(31, max(lo, _ceil_div(int(v) * fq, RANGE_DELTA)))) for k, v in zip(low, need)}

    for which, need, bound in ((0, first, imax[low]), (1, -first, -imin[low])):
        if np.any(need > bound):
            out[which] = ms(np.maximum(need, bound))
    if len(values) > 1:
        top, bottom = imax[low].astype(np.int64), imin[low].astype(np.int64)
        if out[0] is not None:
            top = np.array([range_bound(out[0][int(k)] * RANGE_DELTA, fq) for k in low], np.int64)
        if out[1] is not None:
            bottom = -np.array([range_bound(out[1][int(k)] * RANGE_DELTA, fq) for k in low], np.int64)
        rec = np.clip(first, bottom, top) * q  # the intra reconstruction (clipped like the encoder)
        widest = range_bound(31 * RANGE_DELTA, fq)
        up = np.zeros(len(low), np.int64)
        down = np.zeros(len(low), np.int64)
        for row in values[1:, low].astype(np.int64):
            d = np.clip(quantise(row - rec, q), -widest, widest)
            up = np.maximum(up, d)
            down = np.maximum(down, -d)
            rec = rec + d * q
        out[2] = ms(up, 0)
        out[3] = ms(down, 0)
    return out


def _write_new_range(w: BitWriter, mask: np.ndarray, values: dict[int, int]) -> None:
    for g in range(1, 10):
        for j, k in enumerate(range(GROUP_BOUNDS[g], GROUP_BOUNDS[g + 1])):
            if j % 4 == 0:
                w.bit(1)
            if mask[k]:
                w.bits(values.get(k, 0), 5)


def _write_skip(w: BitWriter, skip: int) -> None:
    if skip <= 0:
        w.bit(0)
        return
    w.bit(1)
    while skip >= 15:
        w.bits(15, 4)
        skip -= 15
    w.bits(skip, 4)


# --------------------------------------------------------------------------- decoder
@dataclass
class DecodeReport:
    planes: int = 0
    intra_planes: int = 0
    damaged: list[str] = field(default_factory=list)     # one message per damaged region (the first 100)
    fps: float = 0.0
    damage_count: int = 0                                  # every damaged region, reported or not


class PlaneState:
    def __init__(self):
        self.mask = None
        self.fq = None
        self.models = None
        self.vals = np.zeros(FAP_COUNT, np.int64)
        self.fields = np.zeros(7, np.int64)
        self.fps = 30.0
        self.frame = -1
        self.fill: tuple[tuple[int, int], ...] = ()
        self.recent: collections.deque = collections.deque(maxlen=4096)   # frame numbers decoded
        self.journal: list | None = None           # inter model updates of the plane being decoded

    def snapshot(self):
        """What decoding one plane may change, to undo a plane that turned out damaged or
        (live) incomplete: an intra plane replaces the models; an inter plane updates the
        inter models in place, and those updates are journalled from here on (undone one
        by one: far cheaper than copying every model for every plane)."""
        self.journal = []
        return (self.mask, self.fq, self.models, self.vals.copy(), self.fields.copy(), self.fps, self.frame,
                self.fill)

    def restore(self, snap) -> None:
        for m, sym, saved in reversed(self.journal or ()):
            if saved is not None:                  # that update rescaled the model
                m.neg, m.total = saved
            else:
                m.neg[: sym + 1] += 1
                m.total -= 1
        self.journal = None
        self.mask, self.fq, self.models, self.vals, self.fields, self.fps, self.frame, self.fill = snap


def decode_fba(data: bytes, source: str = "<bytes>", resync: bool = False) -> tuple[FapSequence, DecodeReport]:
    """Decode an FBA object stream into a FAP sequence.

    Damage (truncation, flipped bits, garbage, unsupported planes) raises
    :class:`BitstreamError` naming the bit position, unless ``resync``: then it is
    reported, the decoder skips to the next plane start code, waits for an intra plane
    and carries on.  With ``resync`` this is exactly :class:`FbaStreamDecoder` fed the
    whole stream at once: the same frames whatever the chunks a live stream came in."""
    dec = FbaStreamDecoder(source, resync=resync)
    dec._whole = True
    frames = dec._decode(bytes(data), final=True)
    if not dec.started:
        raise BitstreamError("no fba_object_start_code (0x000001BA) or plane start code in the data", source, 0)
    if not dec.ended:
        if not resync:
            raise BitstreamError("the stream ends without visual_object_sequence_end_code (truncated)", source,
                                 dec._r.origin + dec._r.n)
        dec._note(f"{source}: the stream ends without an end code (truncated)")
    report = DecodeReport(dec.planes, dec.intra_planes, list(dec.damaged), dec.fps, dec.damage_count)
    return frames.sequence(dec.fps, source), report


def decode_plane(r: BitReader, st: PlaneState, need_intra: bool):
    """One plane.  ``need_intra``: only an intra plane will do (after damage or a late
    join).  Returns ``(frame number, mask shown, values, viseme fields, expression
    fields, intra, bit position, time code in seconds or None)``; the frame number is
    the count (previous frame + 1 + skipped frames)."""
    plane_bit = r.origin + r.pos
    intra = r.bit()
    pmask = r.bits(2)
    if pmask & 2:
        raise r.error("body animation (BAP) planes are not supported")
    if not pmask & 1:
        raise r.error("a plane with neither FAPs nor BAPs")
    if not intra and (need_intra or st.mask is None):
        raise r.error("an inter plane without a preceding intra plane")
    timecode = None
    if intra:
        if r.bit():
            whole, frac, off = r.bits(8), r.bits(4), r.bit()
            if whole == 0:
                raise r.error("frame rate 0")
            st.fps = _fps_of(whole, frac, off)
        if r.bit():
            h, m = r.bits(5), r.bits(6)
            if not r.bit():
                raise r.error("marker bit of the time code is 0")
            s = r.bits(6)
            if m > 59 or s > 59:
                raise r.error(f"time code {h}:{m}:{s} is not a time")
            timecode = h * 3600 + m * 60 + s
    skip = 0
    if r.bit():
        while True:
            k = r.bits(4)
            skip += k
            if k != 15:
                break
            if skip > MAX_PLANE_FRAMES_SKIP:
                raise r.error("absurd number of frames to skip")
    if intra:
        fq = r.bits(5)                                        # 0: no quantisation
        mask = np.zeros(FAP_COUNT, bool)
        types = [0] * 10
        for g in range(10):
            if not r.bit():
                raise r.error(f"marker bit before FAP group {g + 1} is 0")
            t = types[g] = r.bits(2)
            lo, hi = GROUP_BOUNDS[g], GROUP_BOUNDS[g + 1]
            if t == 3:
                mask[lo:hi] = True
            elif t in (1, 2):
                for k in range(lo, hi):
                    mask[k] = bool(r.bit())
        r.bit()                                               # gender
        if r.bit():
            raise r.error("DCT-coded FAP planes (coding_type 1) are not supported")
        flags = [r.bit() for _ in range(4)]
        ranges = default_ranges(fq)
        for which in range(4):
            if flags[which]:
                for g in range(1, 10):
                    for j, k in enumerate(range(GROUP_BOUNDS[g], GROUP_BOUNDS[g + 1])):
                        if j % 4 == 0 and not r.bit():
                            raise r.error("marker bit in the new ranges is 0")
                        if mask[k]:
                            m = r.bits(5)
                            bound = range_bound(m * RANGE_DELTA, fq)
                            ranges[NEW_RANGE_SLOT[which]][k] = -bound if which in (1, 3) else bound
        st.mask, st.fq = mask, fq
        st.fill = _lr_fill(types, mask)
        st.models = _Models(_ranges_tuple(ranges))
    mask, fq, models = st.mask, st.fq, st.models
    qp, _, _ = default_quantisation()
    qstep = qp * fq if fq else np.ones_like(qp)              # fap_quant 0: the value is the level
    imin, imax, pmin, pmax, _ = models.ranges
    dec = ArithmeticDecoder(r)
    vis = np.zeros(VISEME_FIELDS, np.int64)
    exp = np.zeros(EXPRESSION_FIELDS, np.int64)
    if mask[0]:
        dec.start()
        _decode_fields(dec, models, intra, st, ("vs1", "vs2", "vb"), (0, 1, 2), r)
        dec.finish()
        vis[:3] = st.fields[:3]
        vis[2] = blend_value(int(vis[2]), fq)
        vis[3] = r.bit()
    if mask[1]:
        dec.start()
        _decode_fields(dec, models, intra, st, ("es1", "ei1", "es2", "ei2"), (3, 4, 5, 6), r)
        dec.finish()
        exp[:4] = st.fields[3:7]
        exp[1] = blend_value(int(exp[1]), fq)
        exp[3] = blend_value(int(exp[3]), fq)
        exp[4], exp[5] = r.bit(), r.bit()
    low = np.flatnonzero(mask[2:]) + 2
    vals = st.vals
    dec.start()                              # the FAP 3..68 block is always there, even empty
    if len(low):
        decode = dec.decode
        plan = models.plans.get(intra)
        if plan is None:          # (fap index, model, lowest symbol value, step) once per intra period
            plan = models.plans[intra] = [(k, *models.fap(k, bool(intra)), int(qstep[k])) for k in low.tolist()]
        if intra:
            for k, m, lo, step in plan:
                vals[k] = (decode(m) + lo) * step
        else:
            journal = st.journal
            for k, m, lo, step in plan:
                s = decode(m)
                if journal is not None:
                    journal.append((m, s, (m.neg.copy(), m.total) if m.total + 1 >= MAX_FREQUENCY else None))
                m.update(s)
                vals[k] += (s + lo) * step
    dec.finish()
    st.frame = st.frame + 1 + skip
    out = np.zeros(FAP_COUNT, np.int64)
    out[low] = vals[low]
    if mask[0]:
        out[0] = vis[2]
    if mask[1]:
        out[1] = exp[1]
    shown = mask.copy()
    for dst, src in st.fill:                 # fap_mask_type 2: a twin not sent copies the other
        out[dst] = out[src]
        shown[dst] = True
    return (st.frame, shown, out, vis, exp, bool(intra), plane_bit, timecode)


def _decode_fields(dec, models, intra, st, names, idx, r):
    for name, j in zip(names, idx):
        m, lo = models.field(name, intra)
        s = dec.decode(m)
        if intra:
            v = s + lo
        else:
            if st.journal is not None:
                st.journal.append((m, s, (m.neg.copy(), m.total) if m.total + 1 >= MAX_FREQUENCY else None))
            m.update(s)
            v = int(st.fields[j]) + s + lo
        top = (VISEME_SELECT_MAX if name[0] == "v" else EXPRESSION_SELECT_MAX) if name in ("vs1", "vs2", "es1", "es2") \
            else blend_max(st.fq)
        if not 0 <= v <= top:
            raise r.error(f"{name} decodes to {v}, outside 0..{top}")
        st.fields[j] = v


_NO_FRAMES = (np.zeros((0, FAP_COUNT), bool), np.zeros((0, FAP_COUNT), np.int32), np.zeros((0, VISEME_FIELDS), np.int16),
              np.zeros((0, EXPRESSION_FIELDS), np.int16), np.zeros(0, np.int64))


class _Frames:
    """Decoded frames, packed into arrays in batches (about 370 bytes a frame, not a
    tuple of small arrays; one vectorised copy per batch)."""

    BATCH = 2048

    def __init__(self):
        self._pending: list[tuple] = []
        self._done: list[tuple] = []          # packed batches: (masks, values, vis, exp, numbers)
        self.n = 0

    def __len__(self) -> int:
        return self.n

    def append(self, frame: tuple) -> None:
        self._pending.append(frame)
        self.n += 1
        if len(self._pending) >= self.BATCH:
            self._pack()

    def _pack(self) -> None:
        if not self._pending:
            return
        p = self._pending
        self._done.append((np.array([f[1] for f in p], bool),
                           np.clip(np.array([f[2] for f in p], np.int64), -2**31 + 1, 2**31 - 1).astype(np.int32),
                           np.array([f[3] for f in p], np.int16), np.array([f[4] for f in p], np.int16),
                           np.array([f[0] for f in p], np.int64)))
        self._pending = []

    def sequence(self, fps: float, source: str) -> FapSequence:
        if self.n == 0:             # the common answer of a live decoder fed a few bytes: no new arrays
            return FapSequence("2.1", "fba", float(fps), *_NO_FRAMES, source=source)
        self._pack()
        parts = self._done[0] if len(self._done) == 1 else tuple(np.concatenate(a) for a in zip(*self._done))
        return FapSequence("2.1", "fba", float(fps), *parts, source=source)


def read_fba(path, resync: bool = False) -> tuple[FapSequence, DecodeReport]:
    """Read and decode an ``.fba`` file (see :func:`decode_fba`); file problems are
    :class:`InputError`\\ s naming the file."""
    import os

    from ..errors import InputError

    path = os.fspath(path)
    data = read_input_file(path, ".fba file", MAX_FBA_FILE_BYTES)
    if not data:
        raise InputError("the file is empty", path)
    return decode_fba(data, path, resync)


def read_stream(path) -> FapSequence:
    """A FAP stream from a file: an ASCII ``.fap`` file or a binary FBA stream, told
    apart by the ``fba_object_start_code`` (the file is read once)."""
    import os

    from ..errors import InputError
    from ..limits import MAX_FAP_FILE_BYTES
    from .fap_file import parse_fap_bytes

    path = os.fspath(path)
    data = read_input_file(path, "FAP stream", max(MAX_FAP_FILE_BYTES, MAX_FBA_FILE_BYTES))
    if is_fba(data):
        if len(data) > MAX_FBA_FILE_BYTES:
            raise InputError(f"the .fba file is {len(data):,} bytes; at most {MAX_FBA_FILE_BYTES:,} are accepted", path)
        return decode_fba(data, path)[0]
    return parse_fap_bytes(data, path)


def write_fba(path, data: bytes) -> None:
    """Write an encoded stream atomically."""
    from ..atomic import atomic_output

    with atomic_output(path, "wb") as fh:
        fh.write(data)


def is_fba(data: bytes) -> bool:
    return data[:3] == b"\x00\x00\x01" and len(data) > 3 and data[3] in OBJECT_START_CODES


class _TooManyFrames(Exception):
    pass


class FbaStreamDecoder:
    """Incremental decoder for a live FBA stream: feed bytes as they arrive (any chunk
    sizes), get the frames completed so far.

    The frames given out are the same whatever the chunks, damaged stream or not, and
    the same as :func:`decode_fba` with ``resync`` gives for the whole stream; decoding
    costs time linear in the bytes (each byte is unpacked once, decoded bytes are
    dropped).  A plane is decoded only once all its bits (and the bits the arithmetic
    decoder reads ahead) have arrived; the state is restored if a plane turns out to be
    incomplete, and it is tried again when the buffer has grown by half of it.  Damage
    never stops the stream: it is recorded in :attr:`damaged`, the decoder skips to the
    next plane start code and carries on from the next intra plane (a receiver joining
    late does the same).

    Frame numbers only increase.  Undetected damage can miscount them (a flipped bit in
    a skip field); a decoder giving frames out as they come cannot take a frame back, so:

    * after a resynchronisation the frame number follows the intra plane's time code
      where the count disagrees with it;
    * a frame more than a second ahead of the one before, unless an intra plane's time
      code agrees with its count, is held back (with the frames after it) until the
      next intra plane: if that plane's time code puts the held frames in the future,
      they were miscounted (or the time code that numbered them was damaged) and are
      dropped; otherwise they go out (at the end of the stream too);
    * a frame numbered at or before a frame already given out is dropped.
    """

    def __init__(self, source: str = "<stream>", resync: bool = True):
        """``resync=False`` (what :func:`decode_fba` does by default) raises the first
        :class:`BitstreamError` instead of skipping the damage."""
        self.source = source
        self._resync = resync
        self._r = BitReader(b"", source, complete=False)
        self._received = 0            # bytes fed so far
        self._st = PlaneState()
        self._need_intra = True
        self.started = False
        self._seeking = False         # after damage: looking for the next plane start code
        self._seek_from = 0           # ... from this bit of the stream
        self._seek_end_after = 0      # ... for one that ends after this bit
        self._renumber = False        # after damage or a late join: trust the next time code
        self._retry_at = 0            # bytes received at which an incomplete plane is tried again
        self._held: list[tuple] = []  # frames after a jump of more than a second, until confirmed
        self._last_out: int | None = None    # the number of the last frame given out
        self._last_decoded: int | None = None
        self._dropping = False        # inside a run of dropped frames (one message per run)
        self._closed = False
        self.ended = False
        self.damaged: list[str] = []     # the first MAX_DAMAGE_REPORTS messages
        self.damage_count = 0            # every damaged part, reported or not
        self._given = 0                  # frames given out in this call (at most MAX_STREAM_FRAMES)
        self._whole = False              # decode_fba: the whole stream in one call
        self.planes = 0
        self.intra_planes = 0

    @property
    def fps(self) -> float:
        return self._st.fps

    def feed(self, data: bytes) -> FapSequence:
        """Add bytes; returns the frames they completed (possibly none)."""
        if self._closed:
            raise ValueError("feed() after close()")
        return self._decode(bytes(data), final=False).sequence(self._st.fps, self.source)

    def close(self) -> FapSequence:
        """The stream is over: decode what is left (a truncated tail is reported).
        Closing again returns nothing more."""
        if self._closed:
            return _Frames().sequence(self._st.fps, self.source)
        frames = self._decode(b"", final=True)
        if not self.ended:
            self._note(f"{self.source}: the stream ends without an end code")
        return frames.sequence(self._st.fps, self.source)

    # ------------------------------------------------------------------ the engine
    def _note(self, message: str) -> None:
        """Report damage: the first MAX_DAMAGE_REPORTS messages are kept, all are counted."""
        self.damage_count += 1
        if len(self.damaged) < MAX_DAMAGE_REPORTS:
            self.damaged.append(message)

    def _damage(self, err: BitstreamError) -> None:
        if not self._resync:
            raise err
        self._note(str(err))

    def _decode(self, data: bytes, final: bool) -> _Frames:
        r = self._r
        r.extend(data)
        self._received += len(data)
        if final:
            r.complete = True
            self._closed = True
        elif self._received < self._retry_at:
            return _Frames()                      # the plane is still incomplete
        self._retry_at = 0
        self._given = 0
        out = _Frames()
        try:
            self._run(r, out, final)
            if final:
                self._release(out)                # frames still held at the end go out
        except _TooManyFrames:
            if self._whole:
                raise BitstreamError(f"the stream holds more than {MAX_STREAM_FRAMES:,} frames", self.source,
                                     r.origin + r.pos) from None
            # a live decoder keeps going, but never returns more than that from one call
            self._note(f"{self.source} (bit {r.origin + r.pos}): more than {MAX_STREAM_FRAMES:,} frames in one "
                       "call: the rest of what was fed is skipped")
            self._held = []
            self._need_intra = True
            self._renumber = True
            self._seeking = True
            self._seek_from = r.origin + max(0, r.n - 24)
            self._seek_end_after = r.origin + r.n
        return out

    def _run(self, r: BitReader, out: _Frames, final: bool) -> None:
        while not self.ended:
            if not self.started and not self._resync:
                if r.n < 32:
                    if final:
                        raise BitstreamError("not an FBA object stream (it does not begin with "
                                             "fba_object_start_code 0x000001BA)", self.source, 0)
                    break
                if bytes(r.data[:3]) != b"\x00\x00\x01" or r.data[3] not in OBJECT_START_CODES:
                    raise BitstreamError("not an FBA object stream (it does not begin with fba_object_start_code "
                                         "0x000001BA)", self.source, 0)
                r.pos = 32
                self.started = True
                continue
            if not self.started or self._seeking:
                # the object start code or, for a receiver joining late, a plane start
                # code; after damage, the next plane start code (or the end)
                codes = PLANE_START_CODES + (END_CODE,) if self.started else \
                    OBJECT_START_CODES + PLANE_START_CODES
                end_after = self._seek_end_after - r.origin if self._seeking else None
                code = r.seek_start_code(codes, max(0, self._seek_from - r.origin), end_after=end_after)
                if code is None:
                    # resume where a start code may still be arriving (it may straddle chunks)
                    self._seek_from = r.origin + max(0, r.n - 24)
                    self._commit(keep_from=self._seek_from)
                    break
                if not self.started and r.origin + r.pos != 32:
                    self._note(f"{self.source}: {(r.origin + r.pos) // 8 - 4} bytes before the first start code "
                               f"skipped")
                self._renumber = self._renumber or self._seeking or code in PLANE_START_CODES
                self.started = True
                self._seeking = False
                self.ended = code == END_CODE
                self._commit()
                continue
            if r.exhausted:
                break
            sc = r.at_start_code()
            if sc is not None:
                r.take_start_code()
                self._commit()
                if sc == END_CODE:
                    self.ended = True
                elif sc not in OBJECT_START_CODES + PLANE_START_CODES:
                    self._damage(r.error(f"unexpected start code 0x000001{sc:02X}"))
                    self._need_intra = True
                    self._renumber = True
                continue
            if not final and (r.start_code_may_follow() or r.only_padding_left()):
                break                        # wait: a start code (or the end) may be arriving
            if final and r.only_padding_left():
                break                        # only the last byte's stuffing is left: no end code
            start = r.pos
            saved, where = self._st.snapshot(), r.state()
            try:
                frame = decode_plane(r, self._st, self._need_intra)
            except NeedMoreData:
                self._st.restore(saved)
                r.restore(where)
                # try again when the buffer has grown by half the plane so far: decoding
                # a long plane costs linear time whatever the chunks
                tried = r.n // 8 - start // 8
                self._retry_at = self._received + max(1, tried // 2)
                break
            except BitstreamError as err:
                self._st.restore(saved)
                r.restore(where)
                self._damage(err)
                self._st.mask = None
                self._need_intra = True
                self._renumber = True
                self._seeking = True
                # from a few bytes back: undetected damage in the plane before may have
                # run into this plane's start code
                self._seek_from = r.origin + max(0, start - 24)
                self._seek_end_after = r.origin + start
                continue
            self._need_intra = False
            self.planes += 1
            self.intra_planes += bool(frame[5])
            self._place(frame, out)
            self._renumber = False
            self._commit()

    def _place(self, frame: tuple, out: _Frames) -> None:
        """Number a decoded frame (time code checks) and give it out, hold it back or
        drop it."""
        st = self._st
        number, intra, timecode = frame[0], frame[5], frame[7]
        witnessed = False                  # a time code agrees with the count
        if intra and self._resync and timecode is not None:
            first = int(round(timecode * st.fps))
            last = max(first, int(round((timecode + 1) * st.fps)) - 1)
            renumber = self._renumber
            if self._held:
                # a jump this time code confirms, or one that damaged data made
                real = [f for f in self._held if f[0] <= last + 1]
                if len(real) < len(self._held):
                    self._note(f"{self.source}: {len(self._held) - len(real)} frames from frame "
                               f"{self._held[len(real)][0]} dropped: the time code ({timecode} s) of the intra plane "
                               f"at bit {frame[6]} puts them in the future (damaged data miscounted them)")
                    renumber = True
                self._held = real
                self._release(out)
                self._last_decoded = self._last_out
            if first - 1 <= number <= last + 1:                      # a frame of slack for rounding
                witnessed = True
            elif renumber:
                # the count is off: continue after the latest frame given out that the
                # time code allows, at least at the start of the second
                before = [f for f in st.recent if f <= last]
                number = max(first, max(before) + 1 if before else first)
                st.frame = number
                frame = (number,) + frame[1:]
        elif intra and self._held:
            self._release(out)                         # no time code to check them against
        jump = self._last_decoded is not None and number - self._last_decoded > max(1, int(round(st.fps)))
        self._last_decoded = number
        if self._resync and (self._held or (jump and not witnessed)):
            self._held.append(frame)
            if len(self._held) > MAX_HELD_FRAMES:      # no intra plane for that long: nothing to wait for
                self._release(out)
            return
        self._give(frame, out)

    def _release(self, out: _Frames) -> None:
        for f in self._held:
            self._give(f, out)
        self._held = []

    def _give(self, frame: tuple, out: _Frames) -> None:
        if self._last_out is not None and frame[0] <= self._last_out:
            if not self._dropping:
                self._note(f"{self.source}: frame {frame[0]} and the frames up to {self._last_out} after it dropped: "
                           f"numbered at or before frame {self._last_out}, given out already (damaged data "
                           f"miscounted the frames)")
            self._dropping = True
            return
        if self._given >= MAX_STREAM_FRAMES:
            raise _TooManyFrames()
        self._given += 1
        self._dropping = False
        self._last_out = frame[0]
        self._st.recent.append(frame[0])
        out.append(frame)

    def _commit(self, keep_from: int | None = None) -> None:
        """Forget decoded bytes, keeping three behind the position: undetected damage
        may have run into a start code, which a later resynchronisation must still find."""
        r = self._r
        keep = r.pos if keep_from is None else keep_from - r.origin
        drop = max(0, keep // 8 - 3)
        if drop >= 4096 and 2 * drop >= len(r.data):        # amortised: linear in the bytes
            r.discard(drop)
