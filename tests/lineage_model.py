"""A model of the reference lineage's FAP decoder (the Visage|SDK FBA codec's decoding
path), for the compatibility tests.  It is written from that decoder's behaviours as
``docs/bitstream.md`` and issue 31 describe them, not from its source, and it parses
planes on its own (only the bit reader and the arithmetic decoder are the project's,
whose agreement with the lineage is measured on its own streams).

Where it behaves otherwise than the project's decoder:

1. **The start-code peek** (``nextbits_bytealigned``).  At every plane boundary it
   looks at the next byte-aligned position: here, if here is byte-aligned and a start
   code is here; else the next byte boundary (one byte on, when here is aligned).  If a
   start code is there, it goes to it, without checking that the bits up to it are
   stuffing (``0`` then ``1``\\ s): a plane short enough to end, with one stuffing bit,
   by that boundary is skipped.
2. **Ranges held across intra planes.**  The default ranges are made once, at the first
   intra plane (while FAP 3's ``i_max`` is still 0), at that plane's ``fap_quant``.
   Later intra planes keep the ranges held and replace only those they send, however
   their ``fap_quant`` differs.
3. **interpolateLR.**  After every frame, a left/right twin not in the plane's mask
   copies the twin in it, whatever the group's ``fap_mask_type``; the copy is not
   marked in the mask.

It does not resynchronise: damage raises :class:`LineageError`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from mpeg4face.decoder.stream.arith import AdaptiveModel, ArithmeticDecoder
from mpeg4face.decoder.stream.bits import BitReader, BitstreamError
from mpeg4face.decoder.stream.bitstream import (GROUP_BOUNDS, RANGE_DELTA, default_quantisation, default_ranges,
                                                lr_pairs, range_bound)

OBJECT_CODES = (0xBA, 0x01)
PLANE_CODES = (0xBB, 0x03)
END_CODE = 0xB1
#: (intra lo, hi, inter lo, hi) of the FAP 1 / FAP 2 fields at a blend top ``b``
SELECT = {"vs": 14, "es": 6}


class LineageError(Exception):
    pass


@dataclass
class LineageFrames:
    """What the model decodes: per frame, its number, the 68 values (FAP 1 and 2: the
    viseme blend and the expression intensity as levels x fap_quant, as the lineage
    shows them), the mask sent and the twins copied into (not in the mask)."""

    numbers: np.ndarray          # (F,)
    values: np.ndarray           # (F, 68) int64
    sent: np.ndarray             # (F, 68) bool
    copied: np.ndarray           # (F, 68) bool
    visemes: np.ndarray          # (F, 4): select1, select2, blend (x fap_quant), def
    expressions: np.ndarray      # (F, 6): select1, intensity1, select2, intensity2 (x fap_quant), init, def

    @property
    def shown(self) -> np.ndarray:
        return self.sent | self.copied


def _code_at(data: bytes, byte: int):
    if byte + 4 <= len(data) and data[byte:byte + 3] == b"\x00\x00\x01":
        return data[byte + 3]
    return None


def peek_start_code(data: bytes, pos: int):
    """``(code, bit after it)`` that the lineage's peek finds from bit ``pos``, or None."""
    if pos % 8 == 0:
        got = _code_at(data, pos // 8)
        if got is not None:
            return got, pos + 32
        boundary = pos + 8
    else:
        boundary = -(-pos // 8) * 8
    got = _code_at(data, boundary // 8)
    return (got, boundary + 32) if got is not None else None


class _State:
    def __init__(self):
        self.ranges = None            # [i_min, i_max, p_min, p_max] (68,) each, held across intra planes
        self.mask = None
        self.fq = None
        self.models = None
        self.vals = np.zeros(68, np.int64)
        self.fields = np.zeros(7, np.int64)
        self.frame = -1


def _field_range(name: str, fq: int, intra: bool) -> tuple[int, int]:
    if name in ("vb", "ei1", "ei2"):
        top = (63 + fq // 2) // fq if fq else 63
    else:
        top = SELECT[name[:2]]
    return (0, top) if intra else (-top, top)


def _model(st: _State, key, intra: bool, lo: int, hi: int):
    table = st.models[intra]
    got = table.get(key)
    if got is None:
        got = table[key] = (AdaptiveModel(hi - lo + 1), lo)
    return got


def _plane(r: BitReader, st: _State, qp: np.ndarray):
    intra = r.bit()
    pmask = r.bits(2)
    if pmask != 1:
        raise LineageError(f"a plane of paramset_mask {pmask} (BAP) at bit {r.pos}")
    if not intra and st.mask is None:
        raise LineageError("an inter plane first")
    if intra:
        if r.bit():
            r.bits(8), r.bits(4), r.bit()
        if r.bit():
            r.bits(5), r.bits(6), r.bit(), r.bits(6)
    skip = 0
    if r.bit():
        while True:
            k = r.bits(4)
            skip += k
            if k != 15:
                break
    if intra:
        fq = r.bits(5)
        mask = np.zeros(68, bool)
        for g in range(10):
            if not r.bit():
                raise LineageError("a zero marker before a FAP group")
            t = r.bits(2)
            lo, hi = GROUP_BOUNDS[g], GROUP_BOUNDS[g + 1]
            if t == 3:
                mask[lo:hi] = True
            elif t:
                for k in range(lo, hi):
                    mask[k] = bool(r.bit())
        r.bit()                                   # gender
        if r.bit():
            raise LineageError("DCT coding")
        flags = [r.bit() for _ in range(4)]       # i_max, i_min, p_max, p_min
        if st.ranges is None or st.ranges[1][2] == 0:
            st.ranges = [np.array(a, np.int64) for a in default_ranges(fq)[:4]]
        slot = (1, 0, 3, 2)
        for which in range(4):
            if flags[which]:
                for g in range(1, 10):
                    for j, k in enumerate(range(GROUP_BOUNDS[g], GROUP_BOUNDS[g + 1])):
                        if j % 4 == 0 and not r.bit():
                            raise LineageError("a zero marker in the new ranges")
                        if mask[k]:
                            bound = int(range_bound(r.bits(5) * RANGE_DELTA, fq))
                            st.ranges[slot[which]][k] = -bound if which in (1, 3) else bound
        st.mask, st.fq = mask, fq
        st.models = {True: {}, False: {}}
    mask, fq = st.mask, st.fq
    step = qp * fq if fq else np.ones_like(qp)
    imin, imax, pmin, pmax = st.ranges
    dec = ArithmeticDecoder(r)
    vis = np.zeros(4, np.int64)
    exp = np.zeros(6, np.int64)

    def fields(names, idx):
        for name, j in zip(names, idx):
            lo, hi = _field_range(name, fq, bool(intra))
            m, lo = _model(st, name, bool(intra), lo, hi)
            s = dec.decode(m)
            if intra:
                st.fields[j] = s + lo
            else:
                m.update(s)
                st.fields[j] += s + lo

    if mask[0]:
        dec.start()
        fields(("vs1", "vs2", "vb"), (0, 1, 2))
        dec.finish()
        vis[:3] = st.fields[:3]
        vis[2] *= fq or 1
        vis[3] = r.bit()
    if mask[1]:
        dec.start()
        fields(("es1", "ei1", "es2", "ei2"), (3, 4, 5, 6))
        dec.finish()
        exp[:4] = st.fields[3:7]
        exp[1] *= fq or 1
        exp[3] *= fq or 1
        exp[4], exp[5] = r.bit(), r.bit()
    dec.start()
    for k in np.flatnonzero(mask[2:]) + 2:
        if intra:
            m, lo = _model(st, int(k), True, int(imin[k]), int(imax[k]))
            st.vals[k] = (dec.decode(m) + lo) * step[k]
        else:
            m, lo = _model(st, int(k), False, int(pmin[k]), int(pmax[k]))
            s = dec.decode(m)
            m.update(s)
            st.vals[k] += (s + lo) * step[k]
    dec.finish()
    st.frame += 1 + skip
    out = np.where(mask, st.vals, 0)
    out[0] = vis[2] if mask[0] else 0
    out[1] = exp[1] if mask[1] else 0
    copied = np.zeros(68, bool)
    for left, right in lr_pairs():                # interpolateLR, whatever the mask type
        if mask[left] and not mask[right]:
            out[right], copied[right] = out[left], True
        elif mask[right] and not mask[left]:
            out[left], copied[left] = out[right], True
    return st.frame, out, mask.copy(), copied, vis, exp


def lineage_decode(data: bytes) -> LineageFrames:
    """Decode an FBA object stream as the lineage's decoder does (module notes)."""
    data = bytes(data)
    if _code_at(data, 0) not in OBJECT_CODES:
        raise LineageError("no object start code")
    r = BitReader(data, "<lineage>")
    r.pos = 32
    st = _State()
    qp, _, _ = default_quantisation()
    frames = []
    while True:
        got = peek_start_code(data, r.pos)
        if got is not None:
            code, after = got
            r.pos = after
            if code == END_CODE:
                break
            if code not in PLANE_CODES + OBJECT_CODES:
                raise LineageError(f"start code 0x{code:02X} at bit {after - 32}")
            continue
        if r.n - r.pos < 8:
            break                                 # the data ends without an end code
        try:
            frames.append(_plane(r, st, qp))
        except BitstreamError as exc:
            raise LineageError(str(exc)) from exc
    if not frames:
        z = np.zeros((0, 68))
        return LineageFrames(np.zeros(0, np.int64), z.astype(np.int64), z.astype(bool), z.astype(bool),
                             np.zeros((0, 4), np.int64), np.zeros((0, 6), np.int64))
    n, v, s, c, vi, ex = (np.array(a) for a in zip(*frames))
    return LineageFrames(n.astype(np.int64), v.astype(np.int64), s, c, vi, ex)
