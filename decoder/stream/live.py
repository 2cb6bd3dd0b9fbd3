"""Live FBA coding: one FAP frame in, one access unit out, and back.

An **access unit** (AU) is one plane of the FBA bitstream, cut so that it stands alone
on a network: it starts at a byte boundary with the emulation-prevention count at zero
(as after a start code) and ends with the alignment stuffing (a ``0``, then ``1``\\ s to
the byte boundary) that precedes a start code.  So a sequence of AUs is a file stream
with a plane start code before every plane::

    0x000001BA 0x7F { 0x000001BB AU } 0x000001B1     (:func:`to_fba`; 0x7F: the stuffing
                                                      after the object start code)

and any file stream splits into AUs plane by plane (:func:`split_fba`).  An intra
plane's AU is a random-access point: a receiver may start there.

* :class:`LiveEncoder` codes each frame as it comes and returns its AU at once.  What
  the file encoder chooses with the whole intra period in view, it chooses causally:
  the left/right twins are merged while they are equal, and an intra plane follows
  when they part; the inter ranges of a period are the previous period's widest steps
  with headroom, and a step that would not fit starts an intra plane instead of being
  clipped.  The planes are the file codec's syntax: :func:`to_fba` of the AUs decodes
  with :func:`~.bitstream.decode_fba` to the encoder's reconstruction.
* :class:`LiveDecoder` decodes one complete AU and returns its frame at once: it knows
  where the plane ends, so it never waits for the next plane (the file decoder fed a
  byte stream must, for the arithmetic decoder's look-ahead).
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from ..face.tables import FAP_COUNT
from ..limits import MAX_AU_BYTES
from .bits import BitReader, BitstreamError, BitWriter
from .bitstream import (END_CODE, FBA_OBJECT_START_CODE, FBA_PLANE_START_CODE, OBJECT_START_CODES,
                        PLANE_START_CODES, RANGE_DELTA, PlaneEncoder, pad_before_start_code,
                        PlaneState, decode_plane, lr_pairs, transmitted_mask)
from .fap_file import EXPRESSION_FIELDS, VISEME_FIELDS, FapSequence

__all__ = ["AccessUnit", "LiveFrame", "LiveEncoder", "LiveRateEncoder", "LiveDecoder", "to_fba", "split_fba",
           "MAX_AU_BYTES"]

#: frames a live plane may skip (its skip count then takes at most 3.3 kB, within an AU)
MAX_LIVE_SKIP = 100_000
_START = b"\x00\x00\x01"


@dataclass(frozen=True)
class AccessUnit:
    """One plane: ``frame`` (its frame number, frames since the stream's frame 0),
    ``random_access`` (an intra plane) and ``payload`` (its bytes, stuffed)."""

    frame: int
    random_access: bool
    payload: bytes


@dataclass
class LiveFrame:
    """One decoded frame: the FAPs as a :class:`~.fap_file.FapSequence` row holds them
    (``values`` in FAP units, FAP k in column k-1)."""

    frame: int
    mask: np.ndarray            # (68,) bool: the FAPs this frame sets
    values: np.ndarray          # (68,) int64, FAP units
    visemes: np.ndarray         # (4,)  select1, select2, blend, def
    expressions: np.ndarray     # (6,)  select1, intensity1, select2, intensity2, init_face, def
    random_access: bool
    skipped: int = 0            # frames the sender skipped before this one (its plane says)


class LiveEncoder:
    """Code FAP frames one at a time (see the module notes for the causal choices)."""

    def __init__(self, fps: float, quant: int = 1, intra_every: int | None = None, lr_interpolation: bool = True):
        """``fps``: frames/s; ``quant``: fap_quant 1..31; ``intra_every``: planes between
        forced intra planes (default: one second of frames)."""
        self._pe = PlaneEncoder(fps, quant)
        self.fps = self._pe.fps
        self.quant = self._pe.fq
        self.intra_every = max(1, int(intra_every if intra_every is not None else round(self.fps)))
        self.lr_interpolation = bool(lr_interpolation)
        self._last_frame: int | None = None
        self._since_intra = 0
        self._want_intra = True
        self._up = np.zeros(FAP_COUNT, np.int64)       # widest steps of the period (quantised levels)
        self._down = np.zeros(FAP_COUNT, np.int64)
        self._history = (np.zeros(FAP_COUNT, np.int64), np.zeros(FAP_COUNT, np.int64))   # ... of those before
        self.reasons: dict[str, int] = {"start": 0, "period": 0, "mask": 0, "twins": 0, "range": 0, "request": 0}
        #: the inter ranges of a period: the widest steps before it times this fraction
        #: (up and down apart, or the wider of the two both ways)
        self.range_headroom = (3, 2)
        self.symmetric_ranges = False
        #: the smallest range sent (units of 60 / fap_quant steps; 0: a FAP that did not
        #: move costs nothing until it does, and then an intra plane)
        self.least_range = 1
        #: how much of the earlier periods' widest steps a period remembers
        self.range_memory = (1, 2)

    @property
    def clipped(self) -> dict[int, int]:
        """FAP number -> values clipped (only beyond the largest codable range)."""
        return self._pe.clipped

    def set_quant(self, quant: int) -> None:
        """``fap_quant`` from the next plane on, which is then intra."""
        pe = self._pe
        if quant != pe.fq:
            # the ranges' history is in quantiser levels: rescale it to the new quant
            up, down = self._history
            self._history = (up * pe.fq // quant, down * pe.fq // quant)
            self._up, self._down = self._up * pe.fq // quant, self._down * pe.fq // quant
            pe.set_quant(quant)
            self.quant = pe.fq
        self._want_intra = True

    def request_intra(self) -> None:
        """Make the next plane intra (a receiver joined or lost its place)."""
        self._want_intra = True
        self.reasons["request"] += 1 if self._last_frame is not None else 0

    def encode(self, frame: int, mask, values, visemes=None, expressions=None,
               transmit: np.ndarray | None = None) -> tuple[AccessUnit, LiveFrame]:
        """Code frame number ``frame`` (later than the last one): ``mask`` (68,) bool,
        ``values`` (68,) FAP units, FAP 1/2 fields as in a :class:`FapSequence` row.
        ``transmit``: if this plane is intra, the FAPs it sends (``mask`` less the
        right twins left to the decoder; default: those equal to their left twin now).
        Returns the AU and what a decoder reconstructs from it."""
        pe = self._pe
        frame = int(frame)
        mask = np.asarray(mask, bool)
        values = np.asarray(values, np.int64)
        visemes = np.zeros(VISEME_FIELDS, np.int64) if visemes is None else np.asarray(visemes, np.int64)
        expressions = np.zeros(EXPRESSION_FIELDS, np.int64) if expressions is None else \
            np.asarray(expressions, np.int64)
        if mask.shape != (FAP_COUNT,) or values.shape != (FAP_COUNT,):
            raise ValueError(f"a frame has {FAP_COUNT} mask entries and {FAP_COUNT} values")
        skip = frame if self._last_frame is None else frame - self._last_frame - 1
        if not 0 <= skip <= MAX_LIVE_SKIP:
            raise ValueError(f"frame {frame} after frame {self._last_frame}: frames must increase, by at most "
                             f"{MAX_LIVE_SKIP + 1} (start a new session after a longer pause)")
        reason = self._intra_reason(mask, values)
        tx = new = None
        if reason:
            self.reasons[reason] += 1
            if reason == "range":
                self._observe(values)          # the step that did not fit
            tx = transmitted_mask(mask, values[None], self.lr_interpolation) if transmit is None else \
                np.asarray(transmit, bool) & mask
            new = pe.needed_ranges(tx, values[None])
            # the history: this period's widest steps, and half of what came before
            up, down = self._history
            keep = self.range_memory
            self._history = (np.maximum(self._up, up * keep[0] // keep[1]),
                             np.maximum(self._down, down * keep[0] // keep[1]))
            new[2], new[3] = self._inter_ranges(tx)
            self._up = np.zeros(FAP_COUNT, np.int64)
            self._down = np.zeros(FAP_COUNT, np.int64)
        else:
            self._observe(values)
        w = BitWriter()
        out, vis, exp = pe.plane(w, intra=bool(reason), frame_number=frame, skip=skip, mask=mask, values=values,
                                 visemes=visemes, expressions=expressions, tx=tx, new_ranges=new)
        self._last_frame = frame
        self._since_intra = 1 if reason else self._since_intra + 1
        self._want_intra = False
        shown = pe.mask.copy()
        for dst, _ in pe.fill:
            shown[dst] = True
        return AccessUnit(frame, bool(reason), w.stuffed_bytes()), LiveFrame(frame, shown, out, vis, exp, bool(reason),
                                                                              skip)

    def _observe(self, values: np.ndarray) -> None:
        d = self._pe.inter_steps(values)
        low = self._pe.low
        self._up[low] = np.maximum(self._up[low], d)
        self._down[low] = np.maximum(self._down[low], -d)

    def _intra_reason(self, mask: np.ndarray, values: np.ndarray) -> str:
        pe = self._pe
        if pe.models is None:
            return "start"
        if self._want_intra:
            return "request"
        if not np.array_equal(mask, pe.mask):
            return "mask"
        if self._since_intra >= self.intra_every:
            return "period"
        for left, right in lr_pairs():
            if pe.mask[right] and not pe.tx[right] and values[left] != values[right]:
                return "twins"
        if not pe.inter_fits(values):
            return "range"
        return ""

    def _inter_ranges(self, tx: np.ndarray) -> tuple[dict[int, int], dict[int, int]]:
        """Inter bounds for a new period, chosen before it is seen: the previous period's
        widest steps up and down plus half again (at least one range unit, 60 steps at
        fap_quant 1), so that the alphabets stay small and a step beyond them is rare
        (it starts an intra plane)."""
        fq = self._pe.fq
        low = np.flatnonzero(tx[2:]) + 2
        up, down = self._history
        if self.symmetric_ranges:
            up = down = np.maximum(up, down)
        num, den = self.range_headroom

        least = self.least_range

        def m(need):
            return {int(k): int(min(31, max(least, -(-(int(v) * num // den) * fq // RANGE_DELTA)))) for k, v in
                    zip(low, need[low])}

        return m(up), m(down)


class LiveRateEncoder:
    """Live coding under an error budget: :mod:`.rate`'s control with a causal window.

    :meth:`push` takes frames as they come and returns the planes it can code: a frame
    is coded once ``lookahead`` later frames are known (the latency cost:
    ``lookahead / fps`` seconds; 2 frames, 80 ms at 25 fps, by default).  Per frame and
    FAP the reconstructed level holds while it stays within the budget; a change goes to
    the level, nearest the old one, that stays within budget longest over the window.
    Left/right twins share one level while their budgets overlap (the right one is left
    to the decoder; they part with an intra plane).  ``fap_quant`` is chosen at every
    intra plane, the coarsest the FAPs that moved lately allow.  A FAP that stayed within
    budget of the value the decoder holds is left out at the next intra plane (it comes
    back with an intra plane when it moves).  A FAP never sent that the decoder's
    interpolation rebuilds within budget over the window (outer lips from inner ones:
    :func:`~.rate.interpolation_drops`) is not sent, and its source is held to a band
    that suits both; the moment it no longer fits, it is sent from an intra plane on
    (``interpolation=False``: send every FAP set).  The inter ranges are wide, as a step
    beyond them costs an intra plane.  The planes go out through :class:`LiveEncoder`
    (its intra policy, causal ranges and AUs)."""

    def __init__(self, fps: float, max_error: float | None = None, lookahead: int = 2,
                 intra_every: int | None = None, interpolation: bool = True):
        from .rate import DEFAULT_MAX_ERROR, fap_budgets

        self.max_error = float(DEFAULT_MAX_ERROR if max_error is None else max_error)
        if not (np.isfinite(self.max_error) and self.max_error > 0):
            raise ValueError("the error budget must be a positive number (% of the head's height)")
        if not 0 <= int(lookahead) <= 25:
            raise ValueError("the look-ahead is 0..25 frames")
        self.lookahead = int(lookahead)
        self.encoder = LiveEncoder(fps, 1, intra_every)
        # a step beyond the ranges costs an intra plane (hundreds of bits), a wider
        # alphabet a fraction of a bit a symbol: wide, symmetric ranges
        self.encoder.range_headroom = (5, 2)
        self.encoder.symmetric_ranges = True
        self.encoder.least_range = 0
        self.encoder.range_memory = (1, 1)
        self._moved = np.zeros(FAP_COUNT, bool)       # FAPs whose level changed this period or the last
        self._moving = np.zeros(FAP_COUNT, bool)
        self.fps = self.encoder.fps
        self._tol = fap_budgets(self.max_error)
        self._buffer: list[tuple] = []
        self.interpolation = bool(interpolation)
        self._dropped = np.zeros(FAP_COUNT, bool)           # FAPs never sent: the decoder interpolates them
        self._last = np.zeros(FAP_COUNT, np.int64)          # what the decoder shows, FAPs 3..68
        self._sent = np.zeros(FAP_COUNT, bool)              # FAPs sent at least once
        self._period_mask = np.zeros(FAP_COUNT, bool)       # the FAPs the current period sends
        self._source_mask = np.zeros(FAP_COUNT, bool)       # the FAPs the source set when it began

    @property
    def latency_s(self) -> float:
        """What the look-ahead adds to the delay, in seconds."""
        return self.lookahead / self.fps

    def request_intra(self) -> None:
        self.encoder.request_intra()

    def push(self, frame: int, mask, values, visemes=None, expressions=None) -> list[tuple[AccessUnit, LiveFrame]]:
        """Add frame number ``frame`` (as :meth:`LiveEncoder.encode` takes it); returns
        the ``(AU, LiveFrame)`` of every frame that can now be coded, oldest first."""
        mask = np.array(mask, bool)
        values = np.array(values, np.int64)
        if mask.shape != (FAP_COUNT,) or values.shape != (FAP_COUNT,):
            raise ValueError(f"a frame has {FAP_COUNT} mask entries and {FAP_COUNT} values")
        last = self._buffer[-1][0] if self._buffer else self.encoder._last_frame
        if last is not None and not last < int(frame) <= last + MAX_LIVE_SKIP + 1:
            raise ValueError(f"frame {frame} after frame {last}: frames must increase, by at most "
                             f"{MAX_LIVE_SKIP + 1}")
        self._buffer.append((int(frame), mask, values, visemes, expressions))
        out = []
        while len(self._buffer) > self.lookahead:
            out.append(self._code_next())
        return out

    def flush(self) -> list[tuple[AccessUnit, LiveFrame]]:
        """Code the frames still waiting for their look-ahead (the stream ends)."""
        out = []
        while self._buffer:
            out.append(self._code_next())
        return out

    def _code_next(self) -> tuple[AccessUnit, LiveFrame]:
        from .bitstream import default_quantisation
        from .rate import coarsest_quant, interpolation_drops, interpolation_roots

        enc = self.encoder
        pe = enc._pe
        frame, mask, _, visemes, expressions = self._buffer[0]
        window = []
        for f in self._buffer:                      # the frames ahead with the same FAPs set
            if not np.array_equal(f[1], mask):
                break
            window.append(f[2])
        x = np.stack(window).astype(np.float64)
        tols = np.broadcast_to(self._tol, x.shape).copy()
        high = bool(mask[:2].any())
        keep = interpolation_roots(mask) if high else np.zeros(FAP_COUNT, bool)
        held = self._last.astype(np.float64)
        qp, _, _ = default_quantisation()
        lost = np.zeros(FAP_COUNT, bool)
        if self.interpolation and not high and (self._dropped & mask).any():
            # the FAPs left to the decoder's interpolation must still be rebuilt within
            # budget over the window (their sources' bands narrowed to suit both)
            kept = interpolation_drops(x, mask, tols, qp, candidates=self._dropped & mask)
            lost = self._dropped & mask & ~kept
            self._dropped &= ~lost
        # a FAP left to the decoder's hold must come back once it leaves its budget
        woke = mask & ~self._period_mask & ~self._dropped & (np.abs(x[0] - held) > tols[0])
        woke[:2] = False
        intra = pe.models is None or enc._want_intra or not np.array_equal(mask, self._source_mask) or \
            enc._since_intra >= enc.intra_every or bool(woke.any()) or bool(lost.any())
        pm = self._period_mask
        got = None if intra else self._levels(x, tols, pm, pe.qstep, pe.prev_vals, keep)
        values = None if got is None else got[0]
        if values is not None and not pe.inter_fits(values):
            enc.reasons["range"] += 1
            enc._observe(values)                     # the step that did not fit widens the next ranges
            values = None
        transmit = None
        if values is None:
            # the period's FAPs: those set, less those that stayed within budget of the
            # value the decoder holds over the last period and the window (not with
            # visemes or expressions, which show through FAPs not sent)
            pm = mask.copy()
            if not high:
                if self.interpolation:
                    # FAPs never sent may be left to the interpolation (outer lips, midpoints)
                    x, tols = np.stack(window).astype(np.float64), np.broadcast_to(self._tol, x.shape).copy()
                    self._dropped = interpolation_drops(x, mask, tols, qp, candidates=mask & ~self._sent)
                    pm &= ~self._dropped
                still = self._sent & ~(self._moved | self._moving) & \
                    np.all(np.abs(x - held) <= tols + 1e-9, axis=0)
                still[:2] = False
                pm &= ~still
            # the coarsest quant every FAP sent allows, moving lately or not: one that
            # starts moving later in the period must still fit its budget
            probe = x.copy()
            probe[:, self._moved | self._moving] = 1.0
            fq = coarsest_quant(probe, tols, pm, self._tol)
            self._moved, self._moving = self._moving, np.zeros(FAP_COUNT, bool)
            enc.set_quant(fq)
            got = self._levels(x, tols, pm, pe.qstep, pe.prev_vals, keep)
            if got is None:                          # below the syntax's floor: the nearest levels
                values = np.rint(x[0] / pe.qstep).astype(np.int64) * pe.qstep
                values[:2] = 0
                transmit = pm
            else:
                values, shared = got
                transmit = pm & ~shared
                # the ranges cover at least the steps the window already shows
                enc._up = np.maximum(enc._up, self.window_steps[0])
                enc._down = np.maximum(enc._down, self.window_steps[1])
            self._period_mask, self._source_mask = pm, mask
        self._buffer.pop(0)
        au, rec = enc.encode(frame, pm, values, visemes, expressions, transmit=transmit)
        sent = rec.mask.copy()
        sent[:2] = False
        if transmit is None:
            self._moving |= sent & (rec.values != self._last)
        self._last = np.where(sent, rec.values, self._last)
        self._sent |= sent
        return au, rec

    def _levels(self, x: np.ndarray, tols: np.ndarray, mask: np.ndarray, qstep: np.ndarray, prev: np.ndarray,
                keep: np.ndarray) -> np.ndarray:
        """The values (68,) to code for the window's first frame, and the right twins
        that share their left twin's level over the whole window (68,) bool; None if
        this quant cannot reach a FAP within its budget."""
        from .rate import level_bands

        out = np.zeros(FAP_COUNT, np.int64)
        bands = {k: level_bands(x[:, k], tols[:, k], int(qstep[k]), bool(keep[k]))
                 for k in (np.flatnonzero(mask[2:]) + 2).tolist()}
        for k, (lo, hi) in bands.items():
            if abs(lo[0] * qstep[k] - x[0, k]) > tols[0, k] + 1e-9:
                return None                          # this quant cannot reach it: a new period
        shared = np.zeros(FAP_COUNT, bool)
        for left, right in lr_pairs():
            if left in bands and right in bands and qstep[left] == qstep[right]:
                lo = np.maximum(bands[left][0], bands[right][0])
                hi = np.minimum(bands[left][1], bands[right][1])
                if np.all(lo <= hi):
                    bands[left] = bands[right] = (lo, hi)
                    shared[right] = True
        self.window_steps = np.zeros((2, FAP_COUNT), np.int64)       # widest up / down over the window
        for k, (lo, hi) in bands.items():
            level = int(prev[k]) // int(qstep[k])
            path = []
            i = 0
            while i < len(lo):                        # hold; a change goes to the nearest level
                if lo[i] <= level <= hi[i]:           # of the longest-lasting run seen
                    path.append(level)
                    i += 1
                    continue
                a, b = lo[i], hi[i]
                j = i + 1
                while j < len(lo) and max(a, lo[j]) <= min(b, hi[j]):
                    a, b = max(a, lo[j]), min(b, hi[j])
                    j += 1
                level = int(min(max(level, a), b))
                path.append(level)
                i += 1
            out[k] = path[0] * qstep[k]
            steps = [path[0] - int(prev[k]) // int(qstep[k])] + [b - a for a, b in itertools.pairwise(path)]
            self.window_steps[0, k] = max(0, max(steps))
            self.window_steps[1, k] = max(0, -min(steps))
        for left, right in lr_pairs():
            if shared[right]:
                out[right] = out[left]
        return out, shared


class LiveDecoder:
    """Decode access units one at a time, each returning its frame at once.

    Damage is never fatal: a damaged AU (or an inter AU with nothing to predict from,
    after a loss or a late join) is counted in :attr:`damaged` / :attr:`waiting` and the
    decoder waits for the next random-access point."""

    def __init__(self, source: str = "<live>", drop_damaged: bool = False):
        """``drop_damaged``: a damaged AU is dropped as if it had never arrived, the
        prediction state kept (for a relay, which never passes such an AU on: its
        receivers never see it either); by default the decoder waits for the next
        random-access point, as a receiver must."""
        self.source = source
        self.drop_damaged = drop_damaged
        self._st = PlaneState()
        self._need_intra = True
        self.planes = 0
        self.damaged = 0
        self.waiting = 0              # AUs dropped while waiting for a random-access point
        self.last_error: str | None = None

    @property
    def fps(self) -> float:
        return self._st.fps

    @property
    def synchronised(self) -> bool:
        return not self._need_intra

    def resynchronise(self) -> None:
        """Forget the prediction state (AUs were lost): wait for a random-access point."""
        self._need_intra = True

    def decode(self, payload: bytes, frame: int | None = None) -> LiveFrame | None:
        """Decode one AU's bytes.  ``frame``: its frame number if the transport carries
        one (then it numbers the frame; else the plane's own count does).  Returns the
        frame, or None for an AU that cannot be decoded (counted)."""
        payload = bytes(payload)
        if len(payload) > MAX_AU_BYTES:
            return self._fail(f"an access unit of {len(payload):,} bytes (at most {MAX_AU_BYTES:,})")
        if not payload:
            return self._fail("an empty access unit")
        if self._need_intra and not payload[0] & 0x80:
            self.waiting += 1
            return None
        r = BitReader(payload, self.source, complete=True)
        st = self._st
        saved = st.snapshot()
        before = st.frame
        try:
            number, shown, values, vis, exp, intra, _, _ = decode_plane(r, st, self._need_intra)
            if not r.at_stuffed_end():
                raise r.error("the access unit does not end where its plane does (damage)")
            if frame is not None and not intra and number != frame:
                raise r.error(f"an inter plane for frame {frame} follows frame {before}: planes are missing")
        except BitstreamError as err:
            st.restore(saved)
            if self.drop_damaged:
                self.damaged += 1
                self.last_error = str(err)
                return None
            st.mask = None
            return self._fail(str(err))
        st.journal = None
        skipped = number - before - 1
        if frame is not None:
            number = st.frame = int(frame)
        self._need_intra = False
        self.planes += 1
        return LiveFrame(number, shown, values, vis, exp, bool(intra), skipped)

    def _fail(self, message: str) -> None:
        self.damaged += 1
        self.last_error = message
        self._need_intra = True
        return None


def to_fba(units) -> bytes:
    """A file stream of access units (a plane start code before each).  An AU of one
    byte (an inter plane of 6 or 7 bits and its stuffing) is written as two, with a
    count of 0 frames skipped: a decoder that takes the bits before the next byte
    boundary for stuffing without checking them (the reference lineage's) would skip
    it otherwise (:func:`~.bitstream.pad_before_start_code`)."""
    parts = [_START + bytes([FBA_OBJECT_START_CODE]), b"\x7f"]       # the stuffing before the next code
    for au in units:
        parts.append(_START + bytes([FBA_PLANE_START_CODE]))
        parts.append(padded_payload(au.payload))
    parts.append(_START + bytes([END_CODE]))
    return b"".join(parts)


def padded_payload(payload: bytes) -> bytes:
    """An AU's payload as a file writes it after a start code: the same, or, for one
    byte, the plane with ``skip_frames`` = 1 and a count of 0 (two bytes)."""
    if len(payload) != 1:
        return payload
    w = BitWriter()
    bits = [(payload[0] >> k) & 1 for k in range(7, -1, -1)]
    end = max(i for i, b in enumerate(bits) if b == 0)              # the stuffing's 0
    for b in bits[:end]:
        w.bit(b)
    if pad_before_start_code(w, 0) == 0:
        return payload
    return w.stuffed_bytes()


def split_fba(data: bytes, source: str = "<bytes>") -> tuple[float, list[AccessUnit]]:
    """Cut a file stream into access units, plane by plane (the bits of each plane are
    copied, not re-coded).  Returns ``(frames/s, units)``; damage raises
    :class:`BitstreamError` naming the bit."""
    r = BitReader(data, source, complete=True)
    if bytes(data[:3]) != _START or len(data) < 4 or data[3] not in OBJECT_START_CODES:
        raise BitstreamError("not an FBA object stream (it does not begin with fba_object_start_code 0x000001BA)",
                             source, 0)
    r.pos = 32
    st = PlaneState()
    units: list[AccessUnit] = []
    need_intra = True
    while True:
        if r.exhausted or r.only_padding_left():
            raise r.error("the stream ends without visual_object_sequence_end_code (truncated)")
        code = r.at_start_code()
        if code is not None:
            r.take_start_code()
            if code == END_CODE:
                break
            if code not in PLANE_START_CODES + OBJECT_START_CODES:
                raise r.error(f"unexpected start code 0x000001{code:02X}")
            continue
        where = r.state()
        st.snapshot()
        number, *_rest = decode_plane(r, st, need_intra)
        st.journal = None
        need_intra = False
        end = r.pos
        r.restore(where)
        w = BitWriter()
        while r.pos < end:
            w.bit(r.bit())
        units.append(AccessUnit(int(number), bool(_rest[4]), w.stuffed_bytes()))
    return st.fps, units


def sequence_of(frames: list[LiveFrame], fps: float, source: str = "<live>") -> FapSequence:
    """Decoded frames as a FAP sequence (to write as ``.fap``)."""
    n = len(frames)
    return FapSequence("2.1", "live", float(fps),
                       np.array([f.mask for f in frames], bool).reshape(n, FAP_COUNT),
                       np.array([f.values for f in frames], np.int64).reshape(n, FAP_COUNT).astype(np.int32),
                       np.array([f.visemes for f in frames], np.int16).reshape(n, VISEME_FIELDS),
                       np.array([f.expressions for f in frames], np.int16).reshape(n, EXPRESSION_FIELDS),
                       np.array([f.frame for f in frames], np.int64), source=source)
