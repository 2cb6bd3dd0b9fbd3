"""The reference lineage's conventions (Visage SDK's FBA codec, which descends from the
MPEG-4 reference FAP codec), each from a plane built by hand.

The planes are written by :class:`HandWriter`, which lays out every raw field bit by bit
here and codes the symbols with its own copy of the lineage's arithmetic coder
(``AR_Encode``, ``bit_in_psc_layer``, ``encoder_flush``), independent of the project's
writer.  Each plane is then decoded by the project's decoder and compared with the
values the lineage's decoder gives for it.
"""
import pytest
from mpeg4face.decoder.face import tables
from mpeg4face.decoder.stream.bitstream import GROUP_BOUNDS, decode_fba, encode_fba
from mpeg4face.decoder.stream.fap_file import FapSequence

Q1, Q2, Q3, TOP = 16384, 32768, 49152, 65535
QP = [tables.fap(k).quant_step for k in range(1, 69)]


class HandWriter:
    """Bits of an FBA stream, written out one by one."""

    def __init__(self):
        self.bits: list[int] = []
        self.zerorun = 0
        self.low, self.high, self.opposite = 0, TOP, 0
        self.stuffed = 0                     # emulation-prevention 1s inserted

    # raw fields
    def raw(self, value: int, n: int):
        self.bits += [(value >> k) & 1 for k in range(n - 1, -1, -1)]

    def start_code(self, code: int):
        if self.bits:                        # next_start_code(): a 0, then 1s to the byte
            self.bits.append(0)
            while len(self.bits) % 8:
                self.bits.append(1)
        self.raw(0x000001, 24)
        self.raw(code, 8)

    # the arithmetic coder, as the lineage writes it
    def _psc(self, b: int):
        if self.zerorun == 22:
            self.bits.append(1)
            self.stuffed += 1
            self.zerorun = 0
        self.bits.append(b)
        self.zerorun = 0 if b else self.zerorun + 1

    def _opp(self, b: int):
        self._psc(b)
        while self.opposite:
            self._psc(1 - b)
            self.opposite -= 1

    def symbol(self, s: int, n: int):
        """Symbol ``s`` of a fresh uniform model of ``n`` symbols (cumul[j] = n - j)."""
        cumul = [n - j for j in range(n + 1)]
        length = self.high - self.low + 1
        self.high = self.low - 1 + (length * cumul[s]) // cumul[0]
        self.low += (length * cumul[s + 1]) // cumul[0]
        while True:
            if self.high < Q2:
                self._opp(0)
            elif self.low >= Q2:
                self._opp(1)
                self.low -= Q2
                self.high -= Q2
            elif self.low >= Q1 and self.high < Q3:
                self.opposite += 1
                self.low -= Q1
                self.high -= Q1
            else:
                break
            self.low *= 2
            self.high = 2 * self.high + 1

    def flush(self):
        self.opposite += 1
        self._opp(0 if self.low < Q1 else 1)
        self.low, self.high = 0, TOP
        self.zerorun = 0

    def data(self) -> bytes:
        bits = self.bits + [1] * (-len(self.bits) % 8)
        return bytes(int("".join(map(str, bits[i:i + 8])), 2) for i in range(0, len(bits), 8))


def intra_header(w: HandWriter, fq: int, mask: set[int], types: dict[int, int] | None = None,
                 new_i_max: dict[int, int] | None = None):
    """An intra plane's fields up to its arithmetic blocks, at 25 frames/s, no time code,
    no skip; ``mask``: FAP numbers; ``types``: fap_mask_type per group (1-10) where not
    the plain one; ``new_i_max``: FAP number -> 5-bit m."""
    w.raw(1, 1)                              # is_intra
    w.raw(0b01, 2)                           # FAPs
    w.raw(1, 1)                              # is_frame_rate
    w.raw(25, 8), w.raw(0, 4), w.raw(0, 1)
    w.raw(0, 1)                              # is_time_code
    w.raw(0, 1)                              # skip_frames
    w.raw(fq, 5)
    for g in range(10):
        faps = range(GROUP_BOUNDS[g] + 1, GROUP_BOUNDS[g + 1] + 1)
        sent = [k in mask for k in faps]
        t = (types or {}).get(g + 1, 3 if all(sent) else 0 if not any(sent) else 1)
        w.raw(1, 1)                          # marker
        w.raw(t, 2)
        if t in (1, 2):
            for s in sent:
                w.raw(int(s), 1)
    w.raw(0, 1)                              # gender
    w.raw(0, 1)                              # coding_type
    w.raw(int(bool(new_i_max)), 1), w.raw(0, 1), w.raw(0, 1), w.raw(0, 1)
    if new_i_max:
        for g in range(1, 10):
            for j, k in enumerate(range(GROUP_BOUNDS[g] + 1, GROUP_BOUNDS[g + 1] + 1)):
                if j % 4 == 0:
                    w.raw(1, 1)
                if k in mask:
                    w.raw(new_i_max.get(k, 0), 5)


def stream(*planes, object_code=0xBA, plane_code=0xBB) -> bytes:
    """``planes``: callables writing one plane each (after a plane start code when the
    callable's ``start_code`` attribute is true)."""
    w = HandWriter()
    w.start_code(object_code)
    for p in planes:
        if getattr(p, "start_code", True):
            w.start_code(plane_code)
        p(w)
    w.start_code(0xB1)
    return w.data(), w


def decoded(data: bytes) -> FapSequence:
    seq, _ = decode_fba(data, "hand-built plane")
    return seq


def intra_faps(fq: int, levels: dict[int, int], ranges: dict[int, int], **kw):
    """An intra plane sending FAPs ``levels`` (FAP -> quantised level Q) with intra
    ranges ``ranges`` (FAP -> bound b, the model covers -b..b, or (lo, hi))."""
    def plane(w: HandWriter):
        intra_header(w, fq, set(levels), **kw)
        for k in sorted(levels):
            lo, hi = ranges[k] if isinstance(ranges[k], tuple) else (-ranges[k], ranges[k])
            w.symbol(levels[k] - lo, hi - lo + 1)
        w.flush()
    return plane


# --------------------------------------------------------------------------- ranges
@pytest.mark.parametrize("fq, bound", [(1, 1080), (7, 154), (11, 98), (29, 37)])
def test_a_default_range_is_rounded_up_to_60s_then_divided_rounding_down(fq, bound):
    # open_jaw's default intra range is 1080 (a multiple of 60): floor(1080 / fq) levels
    # each way; the old ceil(1080 / fq) would be one more at fap_quant 7, 11 and 29
    data, _ = stream(intra_faps(fq, {3: bound}, {3: bound}))
    seq = decoded(data)
    assert seq.masks[0, 2] and seq.values[0, 2] == bound * QP[2] * fq


@pytest.mark.parametrize("fq", [1, 2, 3, 5, 7])
def test_raise_nose_defaults_to_720_after_rounding(fq):
    # FAP 63's default is 680: rounded up to 720 before the division, at every quant
    bound = 720 // fq
    data, _ = stream(intra_faps(fq, {63: -bound}, {63: bound}))
    assert decoded(data).values[0, 62] == -bound * fq


@pytest.mark.parametrize("fq, m, bound", [(7, 5, 42), (9, 3, 20), (16, 31, 116)])
def test_a_new_range_is_m_times_60_over_fap_quant_rounded_down(fq, m, bound):
    data, _ = stream(intra_faps(fq, {3: bound}, {3: (-(1080 // fq), bound)}, new_i_max={3: m}))
    assert decoded(data).values[0, 2] == bound * QP[2] * fq


# --------------------------------------------------------------------------- FAP 1/2
@pytest.mark.parametrize("fq, top", [(1, 63), (2, 32), (10, 6), (13, 5), (31, 2)])
def test_viseme_blend_and_intensity_top_is_63_plus_half_a_step(fq, top):
    assert top == (63 + fq // 2) // fq

    def plane(w: HandWriter):
        intra_header(w, fq, {1, 2})
        w.symbol(3, 15), w.symbol(7, 15), w.symbol(top, top + 1)      # viseme 3, 7, blend
        w.flush()
        w.raw(1, 1)                                                    # viseme_def
        w.symbol(2, 7), w.symbol(top, top + 1), w.symbol(5, 7), w.symbol(1, top + 1)
        w.flush()
        w.raw(0, 1), w.raw(0, 1)                                       # init_face, expression_def
        w.flush()                                                      # the empty FAP 3..68 block
    data, _ = stream(plane)
    seq = decoded(data)
    assert list(seq.visemes[0]) == [3, 7, min(top * fq, 63), 1]
    assert list(seq.expressions[0]) == [2, min(top * fq, 63), 5, fq, 0, 0]


def test_the_fap_3_to_68_block_is_coded_even_when_empty():
    # a plane of FAP 1 only: its empty last block is a flush (2 bits), and the plane
    # after it starts after those bits
    def visemes_only(w: HandWriter):
        intra_header(w, 1, {1})
        w.symbol(4, 15), w.symbol(0, 15), w.symbol(40, 64)
        w.flush()
        w.raw(0, 1)
        before = len(w.bits)
        w.flush()
        assert len(w.bits) - before == 2

    def inter(w: HandWriter):
        w.raw(0, 1), w.raw(0b01, 2), w.raw(0, 1)        # inter, FAPs, no skip
        w.symbol(14 + 2, 29), w.symbol(14, 29), w.symbol(63 - 5, 127)   # +2, 0, -5 (inter: -top..top)
        w.flush()
        w.raw(1, 1)
        w.flush()
    inter.start_code = False
    data, _ = stream(visemes_only, inter)
    seq = decoded(data)
    assert seq.visemes.tolist() == [[4, 0, 40, 0], [6, 0, 35, 1]]
    # and the project's encoder writes it too: a FAP 1 stream decodes the same
    s = FapSequence.empty(25.0, "v", 2)
    s.masks[:, 0] = True
    s.visemes[:] = seq.visemes
    s.values[:, 0] = seq.visemes[:, 2]
    ours = encode_fba(s, quant=1)
    assert decoded(ours.data).visemes.tolist() == seq.visemes.tolist()


# --------------------------------------------------------------------------- fap_quant 0
def test_fap_quant_0_means_no_quantisation():
    # the value is the coded level; ranges are the defaults unscaled (open_jaw 1080,
    # eyeball yaw 1200 levels, not 1200 x 128), the blend range 63
    def plane(w: HandWriter):
        intra_header(w, 0, {1, 3, 23})
        w.symbol(2, 15), w.symbol(0, 15), w.symbol(50, 64)
        w.flush()
        w.raw(1, 1)
        w.symbol(333 + 1080, 2161)
        w.symbol(-777 + 1200, 2401)
        w.flush()
    data, _ = stream(plane)
    seq = decoded(data)
    assert seq.values[0, 2] == 333 and seq.values[0, 22] == -777
    assert seq.visemes[0].tolist() == [2, 0, 50, 1]


# --------------------------------------------------------------------------- start codes
def test_pre_standard_start_codes_and_intra_planes_without_a_plane_start_code():
    first = intra_faps(1, {3: 100}, {3: 1080})
    second = intra_faps(1, {3: 200}, {3: 1080})
    second.start_code = False                # the lineage writes plane codes only on request
    data, _ = stream(first, second, object_code=0x01, plane_code=0x03)
    assert data[:4] == b"\x00\x00\x01\x01" and b"\x00\x00\x01\x03" in data
    seq = decoded(data)
    assert seq.values[:, 2].tolist() == [400, 800] and seq.frame_numbers.tolist() == [0, 1]
    data, _ = stream(intra_faps(1, {3: 100}, {3: 1080}), second)
    assert decoded(data).values[:, 2].tolist() == [400, 800]


# --------------------------------------------------------------------------- emulation
def test_emulation_prevention_counts_only_the_coded_bits_of_each_block():
    # the eyeballs at the top of their ranges (the lowest symbols) code long runs of zeros: a stuffed 1
    # after 22 coded zeros, counted from the block's start (the raw zeros before it,
    # the new-range fields of m = 0 and the header, are not counted)
    levels = {23: 1200, 24: 1200, 25: 900, 26: 900}
    ranges = {23: 1200, 24: 1200, 25: 900, 26: 900}
    data, w = stream(intra_faps(1, levels, ranges))
    assert w.stuffed >= 1
    seq = decoded(data)
    assert [seq.values[0, k - 1] for k in (23, 24, 25, 26)] == [1200 * 128, 1200 * 128, 900 * 128, 900 * 128]
    # raw zeros right before a block do not count towards its 22: the ears' new ranges
    # (m = 0: 20 raw zeros) end the header, then the block opens with 11 coded zeros
    def zeros_before(w: HandWriter):
        mask = {23, 65, 66, 67, 68}
        intra_header(w, 1, mask, new_i_max={23: 20, 65: 0, 66: 0, 67: 0, 68: 0})
        w.symbol(2400, 2401)                 # yaw_l_eyeball at +1200: 11 coded zeros
        for _ in range(4):
            w.symbol(0, 901)                 # the ears at -900 (their range is -900..0 now)
        w.flush()
    data, w = stream(zeros_before)
    assert w.stuffed == 0
    run = best = 0
    for b in w.bits:
        run = 0 if b else run + 1
        best = max(best, run)
    assert best >= 23                        # an all-bits count would have stuffed a 1 in there
    v = decoded(data).values[0]
    assert v[22] == 1200 * 128 and v[64:68].tolist() == [-900] * 4


# --------------------------------------------------------------------------- twins
@pytest.mark.parametrize("mask_type", [1, 2])
def test_mask_type_2_is_read_like_1_and_a_missing_twin_is_copied_both_ways(mask_type):
    # group 8 (outer lips) sends stretch_l_cornerlip_o (53) and raise_r_cornerlip_o (60)
    levels = {53: 40, 60: -25}
    data, _ = stream(intra_faps(1, levels, {53: 600, 60: 600}, types={8: mask_type}))
    seq = decoded(data)
    v = seq.values[0]
    assert v[52] == 80 and v[59] == -50
    if mask_type == 2:
        assert v[53] == 80 and v[58] == -50           # 54 copies 53, 59 copies 60
        assert seq.masks[0, 53] and seq.masks[0, 58]
    else:
        assert not seq.masks[0, 53] and not seq.masks[0, 58]
