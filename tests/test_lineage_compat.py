"""Every stream the project writes reads in a decoder with the reference lineage's
behaviour (tests/lineage_model.py) as in ours: the same frames, every value both give
the same, and what only the lineage shows (twins it copies) within the stream's budget.
On every sample and every real-world .fap (those skip cleanly without ../shared), at 3
quantisers, 3 budgets, the encoder's options, and the live encoders' access units
joined into a file."""
import glob
import os

import numpy as np
import pytest
from lineage_model import LineageError, lineage_decode, peek_start_code
from mpeg4face.decoder.stream.bits import BitWriter
from mpeg4face.decoder.stream.bitstream import decode_fba, encode_fba, pad_before_start_code
from mpeg4face.decoder.stream.fap_file import FapSequence, read_fap
from mpeg4face.decoder.stream.high_level import resolve_sequence
from mpeg4face.decoder.stream.live import LiveEncoder, LiveRateEncoder, to_fba
from mpeg4face.decoder.stream.rate import encode_rd, fap_budgets, stream_error

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLES = sorted(glob.glob(os.path.join(ROOT, "samples", "*.fap")))
SHARED = os.path.join(os.path.dirname(ROOT), "shared", "realworld", "fap")
REAL = sorted(glob.glob(os.path.join(SHARED, "*.fap")))
QUANTS = (1, 4, 12)
BUDGETS = (0.05, 0.1, 0.3)


def _files():
    out = [pytest.param(p, id=os.path.basename(p)) for p in SAMPLES]
    if REAL:
        out += [pytest.param(p, id=os.path.basename(p)) for p in REAL]
    else:
        out.append(pytest.param(None, id="realworld", marks=pytest.mark.skip(reason="no ../shared/realworld/fap")))
    return out


def _as_sequence(lin, fps: float) -> FapSequence:
    """The lineage's frames as a sequence: what it shows (sent or copied), its blends of
    64 (the top level at an even fap_quant) shown as 63."""
    values = lin.values.copy()
    values[:, :2] = np.minimum(values[:, :2], 63)
    vis, exp = lin.visemes.copy(), lin.expressions.copy()
    vis[:, 2] = np.minimum(vis[:, 2], 63)
    exp[:, [1, 3]] = np.minimum(exp[:, [1, 3]], 63)
    return FapSequence("2.1", "lineage", fps, lin.shown, values.astype(np.int32), vis.astype(np.int16),
                       exp.astype(np.int16), lin.numbers)


def check(source: FapSequence, data, budget: float | None, what: str) -> dict:
    """The lineage model against our decoder on ``data`` (bytes, or an encode_rd result,
    whose floor then counts); ``budget``: the stream's (% of H), else the values it
    shows alone must be what our player shows."""
    floor = getattr(data, "error_floor", 0.0)
    data = getattr(data, "data", data)
    ours, _ = decode_fba(data)
    try:
        lin = lineage_decode(data)
    except LineageError as exc:
        raise AssertionError(f"{what}: the lineage decoder fails: {exc}") from None
    assert len(lin.numbers) == len(ours), f"{what}: {len(lin.numbers)} frames in the lineage, {len(ours)} in ours"
    assert np.array_equal(lin.numbers, ours.frame_numbers), f"{what}: other frame numbers"
    # every value ours gives, the lineage gives the same
    m = ours.masks[:, 2:]
    missing = m & ~lin.shown[:, 2:]
    assert not missing.any(), f"{what}: the lineage lacks FAP {np.argwhere(missing)[0][1] + 3}"
    differ = m & (lin.values[:, 2:] != ours.values[:, 2:])
    if differ.any():
        i, k = np.argwhere(differ)[0]
        raise AssertionError(f"{what}: frame {i}, FAP {k + 3}: lineage {lin.values[i, k + 2]}, ours "
                             f"{ours.values[i, k + 2]}")
    for col in (0, 1):
        sent = ours.masks[:, col]
        assert np.array_equal(lin.sent[:, col], sent), f"{what}: FAP {col + 1} masks differ"
    vis = np.minimum(lin.visemes, 63)
    assert np.array_equal(vis[ours.masks[:, 0]][:, :3], ours.visemes[ours.masks[:, 0]][:, :3]), what
    assert np.array_equal(np.minimum(lin.expressions, 63)[ours.masks[:, 1]][:, :4],
                          ours.expressions[ours.masks[:, 1]][:, :4]), what
    only = lin.copied[:, 2:] & ~m
    if budget is None:
        # no budget (fixed quantiser): a copy is what our player shows for that FAP
        shown = resolve_sequence(ours)[:, 2:]
        bad = only & (np.abs(lin.values[:, 2:] - shown) > 0)
        assert not bad.any(), f"{what}: a copied twin the player shows otherwise"
    else:
        err = stream_error(source, _as_sequence(lin, ours.fps))
        assert err.max() <= max(budget, floor) + 1e-9, f"{what}: {err.max():.4f} % in the lineage"
    return {"copies": int(only.sum())}


def _live(seq, quant=None, max_error=None):
    if max_error is None:
        enc = LiveEncoder(seq.fps, quant)
        return [enc.encode(int(seq.frame_numbers[i]), seq.masks[i], seq.values[i], seq.visemes[i],
                           seq.expressions[i])[0] for i in range(len(seq))]
    enc = LiveRateEncoder(seq.fps, max_error)
    units = []
    for i in range(len(seq)):
        units += [u for u, _ in enc.push(int(seq.frame_numbers[i]), seq.masks[i], seq.values[i], seq.visemes[i],
                                         seq.expressions[i])]
    return units + [u for u, _ in enc.flush()]


@pytest.mark.parametrize("path", _files())
def test_every_stream_we_write_reads_in_the_lineage_as_in_ours(path):
    seq = read_fap(path)
    name = os.path.basename(path)
    for q in QUANTS:
        check(seq, encode_fba(seq, quant=q).data, None, f"{name} --quant {q}")
    for e in BUDGETS:
        check(seq, encode_rd(seq, e), e, f"{name} --max-error {e}")
    check(seq, encode_rd(seq, 0.1, interpolation=False), 0.1, f"{name} --send-interpolated")
    check(seq, to_fba(_live(seq, quant=12)), None, f"{name} live --quant 12")
    check(seq, to_fba(_live(seq, max_error=0.1)), 0.1, f"{name} live --max-error 0.1")
    if path in SAMPLES:
        # the other options once per sample (they share the code paths above)
        check(seq, encode_fba(seq, quant=4, plane_start_codes="all").data, None,
              f"{name} --quant 4, every plane's code")
        check(seq, encode_rd(seq, 0.1, max_intra_period=100), 0.1, f"{name} --max-intra-period 4")
        check(seq, to_fba(_live(seq, quant=1)), None, f"{name} live --quant 1")


# ---------------------------------------------------------------------- each cause alone
def _plane_bits(bits):
    w = BitWriter()
    for b in bits:
        w.bit(b)
    return w


@pytest.mark.parametrize("start", range(0, 16))
@pytest.mark.parametrize("length", (6, 7, 8, 10))
def test_a_short_plane_before_a_start_code_is_padded_exactly_when_a_peek_would_skip_it(start, length):
    """The lineage's peek looks at the next byte boundary (one byte on from a boundary)
    for a start code; a plane that fits before it with one stuffing bit is skipped.  The
    padding (skip_frames 1, a count of 0) is added exactly then, and then no peek finds
    the code before the plane's end."""
    w = _plane_bits([1] * start)                     # whatever came before
    plane = [0, 0, 1, 0] + [1, 0, 1, 1, 0, 1][:length - 4]
    for b in plane:
        w.bit(b)
    added = pad_before_start_code(w, start)
    w.start_code(0xB1)
    data = w.to_bytes()
    found = peek_start_code(data, start)
    skipped = found is not None and found[1] - 32 < 8 * len(data) - 32
    boundary = start + 8 if start % 8 == 0 else -(-start // 8) * 8
    would_skip = start + length + 1 <= boundary
    assert added == (4 if would_skip else 0)
    assert not skipped or found[1] == 8 * len(data), (start, length)     # only the real code, at the end
    if added:
        assert w.bits_at(start, 8) == [0, 0, 1, 1, 0, 0, 0, 0]           # skip_frames 1, a count of 0


def test_our_decoder_reads_a_padded_plane_as_the_plane():
    seq = read_fap(SAMPLES[0])
    plain = encode_fba(seq, quant=12)
    ours, _ = decode_fba(plain.data)
    assert np.array_equal(ours.values, plain.reconstructed.values)
    assert np.array_equal(ours.frame_numbers, seq.frame_numbers)


def _twins_seq():
    """Left and right inner brows (FAPs 31/32, raise_l/r_i_eyebrow) both set; in the
    second second the left one moves while the right stays where it was."""
    n = 50
    masks = np.zeros((n, 68), bool)
    masks[:, [30, 31]] = True
    values = np.zeros((n, 68), np.int32)
    values[:25, 30] = values[:25, 31] = 200
    values[25:, 30] = np.linspace(200, 600, 25).astype(np.int32)
    values[25:, 31] = 200
    return FapSequence("2.1", "twins", 25.0, masks, values, np.zeros((n, 4), np.int16),
                       np.zeros((n, 6), np.int16), np.arange(n))


def test_a_twin_held_while_the_other_moves_is_sent():
    """A decoder that copies a sent twin into one not sent, whatever the mask type, would
    show the moving brow on both sides: the held one is sent too."""
    seq = _twins_seq()
    res = encode_rd(seq, 0.1)
    stats = check(seq, res, 0.1, "twins")
    assert stats["copies"] == 0
    ours, _ = decode_fba(res.data)
    assert ours.masks[30:, 31].all() and np.abs(ours.values[30:, 31] - 200).max() <= fap_budgets(0.1)[31]


def test_a_quantiser_change_sends_the_ranges_a_holding_decoder_needs():
    """disgust-like: fap_quant changes between periods; the intra ranges meant (the
    defaults at the new quantiser) are sent, so a decoder holding the first period's
    ranges reads the same values."""
    from mpeg4face.decoder.stream.bitstream import PlaneEncoder

    seq = read_fap(os.path.join(ROOT, "samples", "smile.fap"))
    w = BitWriter()
    w.start_code(0xBA)
    pe = PlaneEncoder(seq.fps, 1)
    for i in range(len(seq)):
        if i == 40:
            pe.set_quant(3)
        intra = i in (0, 40)
        if intra:
            if i:
                pad_before_start_code(w, pe.plane_start)
            w.start_code(0xBB)
        pe.plane(w, intra=intra, frame_number=i, skip=0, mask=seq.masks[i], values=seq.values[i],
                 visemes=seq.visemes[i], expressions=seq.expressions[i])
    pad_before_start_code(w, pe.plane_start)
    w.start_code(0xB1)
    check(seq, w.to_bytes(), None, "a quantiser change")
    low = np.flatnonzero(seq.masks[40, 2:]) + 2
    from mpeg4face.decoder.stream.bitstream import default_ranges

    assert np.array_equal(pe.held[1][low], default_ranges(3)[1][low])       # what a holding decoder now has


@pytest.mark.parametrize("pad", [False, True])
def test_the_model_skips_what_the_lineage_skips(pad):
    """The model itself: an inter plane of 6 or 7 bits that starts right after a plane
    start code (at a byte boundary) and is followed by the end code is skipped by the
    model, as by the lineage, and read by ours; padded, both read it."""
    from mpeg4face.decoder.stream.bitstream import PlaneEncoder

    pe = PlaneEncoder(25.0, 1)
    w = BitWriter()
    w.start_code(0xBA)
    w.start_code(0xBB)
    zero, mask = np.zeros(68, np.int32), np.zeros(68, bool)
    for frame in (0, 1):
        if frame:
            w.start_code(0xBB)                      # (a plane start code before an inter plane is legal)
        pe.plane(w, intra=not frame, frame_number=frame, skip=0, mask=mask, values=zero, visemes=np.zeros(4),
                 expressions=np.zeros(6))
    assert pe.plane_start % 8 == 0 and len(w) - pe.plane_start <= 7
    if pad:
        assert pad_before_start_code(w, pe.plane_start) == 4
    w.start_code(0xB1)
    data = w.to_bytes()
    ours, _ = decode_fba(data)
    assert list(ours.frame_numbers) == [0, 1]
    assert list(lineage_decode(data).numbers) == ([0, 1] if pad else [0])
