"""The binary FBA bitstream: round trips, every field, damage, the CLI."""
import os
import time

import numpy as np
import pytest
from conftest import run_cli
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mpeg4face.decoder.face import tables
from mpeg4face.decoder.stream.bitstream import (
    GROUP_BOUNDS,
    BitstreamError,
    FbaStreamDecoder,
    decode_fba,
    encode_fba,
    quantise,
)
from mpeg4face.decoder.stream.fap_file import FapSequence, read_fap, write_fap
from mpeg4face.decoder.stream.high_level import resolve_sequence

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLES = [os.path.join(ROOT, "samples", f) for f in ("speech.fap", "smile.fap", "blink.fap", "head_turn.fap",
                                                       "look_around.fap")]


def _same(decoded, reference):
    assert np.array_equal(decoded.frame_numbers, reference.frame_numbers)
    assert np.array_equal(decoded.masks, reference.masks)
    assert np.array_equal(decoded.values[decoded.masks[:, :]][...], reference.values[reference.masks])
    m1, m2 = reference.masks[:, 0], reference.masks[:, 1]
    assert np.array_equal(decoded.visemes[m1], reference.visemes[m1])
    assert np.array_equal(decoded.expressions[m2], reference.expressions[m2])


def _random_sequence(rng, frames=60, fps=25.0, groups=None, high=True, skips=False):
    seq = FapSequence.empty(fps, "random", frames)
    faps = tables.faps()
    chosen = [k for k in range(2, 68) if rng.random() < 0.5 and (groups is None or faps[k].group in groups)]
    for k in chosen:
        lo, hi = faps[k].intra_range
        walk = np.cumsum(rng.normal(0, (hi - lo) / 80, frames))
        seq.values[:, k] = np.clip(walk, lo, hi).astype(np.int32)
        seq.masks[:, k] = True
    if high:
        seq.masks[:, 0] = seq.masks[:, 1] = True
        seq.visemes[:, 0] = rng.integers(0, 15, frames)
        seq.visemes[:, 1] = rng.integers(0, 15, frames)
        seq.visemes[:, 2] = rng.integers(0, 64, frames)
        seq.visemes[:, 3] = rng.random(frames) < 0.1
        seq.expressions[:, 0] = rng.integers(0, 7, frames)
        seq.expressions[:, 1] = rng.integers(0, 64, frames)
        seq.expressions[:, 2] = rng.integers(0, 7, frames)
        seq.expressions[:, 3] = rng.integers(0, 64, frames)
        seq.expressions[:, 4] = rng.random(frames) < 0.1
        seq.expressions[:, 5] = rng.random(frames) < 0.1
        seq.values[:, 0] = seq.visemes[:, 2]
        seq.values[:, 1] = seq.expressions[:, 1]
    if skips:
        seq.frame_numbers = np.cumsum(rng.integers(1, 40, frames)).astype(np.int64)
    return seq


@pytest.mark.parametrize("quant", [1, 2, 4, 8, 31])
def test_random_sequences_round_trip_exactly(quant):
    rng = np.random.default_rng(quant)
    for trial in range(4):
        seq = _random_sequence(rng, frames=int(rng.integers(1, 80)), skips=trial % 2 == 1)
        res = encode_fba(seq, quant=quant, intra_every=int(rng.integers(1, 30)))
        dec, report = decode_fba(res.data)
        _same(dec, res.reconstructed)
        assert not report.damaged and not res.clipped


def _spoken():
    from mpeg4face.encoder.lipsync import Phoneme, lipsync_sequence

    names = "_ h @ l oU m aI n eI m I z b 0 b _".split()
    seq, _ = lipsync_sequence([Phoneme(n, 0.05 + 0.08 * i) for i, n in enumerate(names)], 1.6, 25.0, [(1, 30)])
    return seq


@pytest.mark.parametrize("path", SAMPLES + ["spoken"])
def test_real_sequences_round_trip_within_half_a_step_at_quant_1(path):
    seq = _spoken() if path == "spoken" else read_fap(path)
    res = encode_fba(seq, quant=1)
    dec, _ = decode_fba(res.data)
    _same(dec, res.reconstructed)
    qp = np.array([f.quant_step for f in tables.faps()])
    err = np.abs(dec.values.astype(int) - seq.values.astype(int))
    assert np.all(err[seq.masks[:, 2:].nonzero()[0], seq.masks[:, 2:].nonzero()[1] + 2]
                  <= qp[seq.masks[:, 2:].nonzero()[1] + 2] // 2)
    # and it plays the same: the resolved streams agree to half a step
    a, b = resolve_sequence(seq), resolve_sequence(dec)
    assert np.all(np.abs(a - b) <= qp // 2 + 1e-6)


def test_every_group_visemes_expressions_skips_and_time_codes():
    rng = np.random.default_rng(7)
    for g in range(2, 11):
        seq = _random_sequence(rng, frames=30, groups={g}, high=False)
        lo, hi = GROUP_BOUNDS[g - 1], GROUP_BOUNDS[g]
        seq.masks[:, lo:hi] = True
        seq.values[:, lo:hi] = rng.integers(-100, 100, (30, hi - lo))
        res = encode_fba(seq, quant=2)
        _same(decode_fba(res.data)[0], res.reconstructed)
    seq = _random_sequence(rng, frames=200, fps=25.0, skips=True)       # frames up to ~4000: minutes
    res = encode_fba(seq, quant=1)
    dec, report = decode_fba(res.data)
    _same(dec, res.reconstructed)
    assert report.fps == 25.0
    # odd frame rates survive (fractional and 1000/1001)
    for fps in (12.5, 29.97, 30.0, 60.0):
        seq = _random_sequence(rng, frames=10, fps=fps)
        assert decode_fba(encode_fba(seq).data)[0].fps == pytest.approx(fps, abs=1e-3)


def test_intra_planes_at_the_interval_and_at_mask_changes():
    seq = read_fap(SAMPLES[0])
    assert encode_fba(seq, intra_every=10).intra_planes == int(np.ceil(len(seq) / 10))
    assert not seq.masks[:, 60].any()
    seq.masks[50:, 60] = True                                   # one more FAP from frame 50
    res = encode_fba(seq, intra_every=1000)
    assert res.intra_planes == 2
    _same(decode_fba(res.data)[0], res.reconstructed)


def test_quantiser_steps_and_bitrate_fall_with_coarser_quant():
    seq = read_fap(SAMPLES[0])
    sizes = [len(encode_fba(seq, quant=q).data) for q in (1, 2, 4, 8)]
    assert sizes == sorted(sizes, reverse=True) and sizes[-1] < sizes[0]
    assert quantise(np.array([0, 1, 2, 3, -3, 5]), np.array(4)).tolist() == [0, 0, 0, 1, -1, 1]


def test_inter_ranges_are_exact_and_a_still_fap_costs_no_inter_bits():
    """The encoder sends the tightest inter ranges its closed loop needs (never
    clipping), down to 0: a FAP that does not move in an intra period costs its intra
    value and its range fields only."""
    rng = np.random.default_rng(7)
    seq = FapSequence.empty(25.0, "still", 100)
    seq.masks[:, 2] = True
    seq.values[:, 2] = np.clip(np.cumsum(rng.normal(0, 12, 100)), 0, 1000).astype(np.int32)
    for quant in (1, 4, 8):
        moving = encode_fba(seq, quant=quant, intra_every=100)
        assert not moving.clipped
        _same(decode_fba(moving.data)[0], moving.reconstructed)
        still = FapSequence(seq.version, seq.name, seq.fps, seq.masks.copy(), seq.values.copy(),
                            seq.visemes.copy(), seq.expressions.copy(), seq.frame_numbers.copy())
        still.masks[:, 30] = True
        still.values[:, 30] = 200                     # raise_l_i_eyebrow, held for all 100 frames
        res = encode_fba(still, quant=quant, intra_every=100)
        _same(decode_fba(res.data)[0], res.reconstructed)
        # intra value (at most 11 bits), 5 bits per range flag and its marker bits
        assert res.bits - moving.bits <= 11 + 4 * 5 + 8, (quant, res.bits - moving.bits)


def test_left_right_twins_are_left_to_the_decoder_where_they_are_equal():
    """fap_mask_type 2: a right FAP equal to its left twin for a whole intra period is
    not sent, and the decoder copies it back; the decoded stream is the same."""
    rng = np.random.default_rng(3)
    seq = FapSequence.empty(25.0, "lr", 50)
    walk = np.clip(np.cumsum(rng.normal(0, 20, 50)), -500, 500).astype(np.int32)
    for name in ("stretch_l_cornerlip", "stretch_r_cornerlip", "raise_l_i_eyebrow", "raise_r_i_eyebrow"):
        k = tables.fap(name).number - 1
        seq.masks[:, k] = True
        seq.values[:, k] = walk
    brow_r = tables.fap("raise_r_i_eyebrow").number - 1
    seq.values[30:, brow_r] += 40                      # the brows differ in the second period
    both = encode_fba(seq, intra_every=25, lr_interpolation=False)
    twins = encode_fba(seq, intra_every=25)
    for res in (both, twins):
        got, _ = decode_fba(res.data)
        _same(got, res.reconstructed)
        assert np.array_equal(got.masks, seq.masks)
        assert np.abs(got.values[seq.masks] - seq.values[seq.masks]).max() <= 1
    assert np.array_equal(decode_fba(twins.data)[0].values, decode_fba(both.data)[0].values)
    # three twins of four left out for the first second, one of two for the second
    assert twins.bits < both.bits * 0.85
    # a group whose twins are left out is sent with fap_mask_type 2 (binary 10)
    from mpeg4face.decoder.stream.bits import BitReader

    r = BitReader(twins.data)
    r.seek_start_code((0xBA,)), r.seek_start_code((0xBB,))   # object and plane start codes
    r.bits(3), r.bits(1), r.bits(13), r.bits(1), r.bits(18), r.bits(1)   # plane header, no skip
    r.bits(5)                                          # fap_quant
    assert r.bit() == 1 and r.bits(2) == 0             # group 1 (FAPs 1, 2): none
    assert r.bit() == 1 and r.bits(2) == 2             # group 2 (jaw, chin, lips): a mask for interpolation


def test_unsupported_and_foreign_data_give_clear_errors():
    with pytest.raises(BitstreamError, match="not an FBA object stream"):
        decode_fba(b"2.1 speech 25 10\n")
    seq = read_fap(SAMPLES[2])
    data = bytearray(encode_fba(seq).data)
    # set coding_type = 1 in the first intra plane by re-encoding the header bits is
    # fiddly; instead craft a minimal plane: start codes + intra header with DCT
    from mpeg4face.decoder.stream.bits import BitWriter
    w = BitWriter()
    w.start_code(0xBA)
    w.start_code(0xBB)
    w.bit(1), w.bits(1, 2), w.bit(0), w.bit(0), w.bit(0), w.bits(1, 5)
    for _ in range(10):
        w.bit(1), w.bits(0, 2)
    w.bit(0), w.bit(1)                    # gender, coding_type = DCT
    w.start_code(0xB1)
    with pytest.raises(BitstreamError, match="not supported"):
        decode_fba(w.to_bytes())
    assert bytes(data[:4]) == b"\x00\x00\x01\xba"


def _damage_cases():
    seq = read_fap(SAMPLES[0])
    return seq, encode_fba(seq, quant=2)         # intra planes every second (25 frames)


_SEQ, _RES = _damage_cases()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cut=st.integers(0, len(_RES.data) - 1), flips=st.lists(st.integers(0, len(_RES.data) * 8 - 1), max_size=6),
       garbage=st.binary(max_size=40), where=st.integers(0, len(_RES.data)))
def test_damaged_streams_never_crash_or_hang(cut, flips, garbage, where):
    data = bytearray(_RES.data)
    for b in flips:
        data[b // 8] ^= 1 << (7 - b % 8)
    data = bytes(data[:where]) + garbage + bytes(data[where:])
    data = data[: max(cut, 1)] if cut < len(data) // 2 else data
    started = time.perf_counter()
    for resync in (False, True):
        try:
            seq, report = decode_fba(data, resync=resync)
        except BitstreamError:
            continue
        assert np.isfinite(seq.values).all()
        assert np.all(np.diff(seq.frame_numbers) > 0)
    # the streaming decoder never raises at all: damage is recorded and skipped; its
    # frames only ever increase
    from mpeg4face.decoder.stream.bitstream import FbaStreamDecoder

    dec = FbaStreamDecoder()
    numbers = []
    for i in range(0, len(data), 13):
        numbers += dec.feed(data[i:i + 13]).frame_numbers.tolist()
    numbers += dec.close().frame_numbers.tolist()
    assert np.all(np.diff(numbers) > 0)
    assert time.perf_counter() - started < 5.0


def _frames_streamed(data, sizes):
    """Concatenated numbers, masks and values of a stream fed in chunks of ``sizes``
    (cycled), and the decoder."""
    dec = FbaStreamDecoder()
    parts, i, k = [], 0, 0
    while i < len(data):
        n = sizes[k % len(sizes)]
        parts.append(dec.feed(data[i:i + n]))
        i, k = i + n, k + 1
    parts.append(dec.close())
    return (np.concatenate([p.frame_numbers for p in parts]), np.concatenate([p.masks for p in parts]),
            np.concatenate([p.values for p in parts])), dec


def _same_frames(a, b):
    return all(np.array_equal(x, y) for x, y in zip(a, b))


def test_a_damaged_stream_gives_the_same_frames_fed_whole_or_byte_by_byte():
    """Regression (fuzzing campaign): flipped bits damaged a time code, so the
    resynchronised numbering jumped to frame 425; the file decoder dropped those frames
    afterwards, the streaming one had given them out already (and the two disagreed).
    Now a jump is held back until the next intra plane's time code confirms it."""
    data = bytearray(encode_fba(read_fap(SAMPLES[1]), quant=4, intra_every=25).data)
    for b in (1719, 713, 2268):
        data[b // 8] ^= 1 << (7 - b % 8)
    data = bytes(data)
    seq, report = decode_fba(data, resync=True)
    assert seq.frame_numbers.tolist()[:7] == [0, 1, 2, 3, 4, 50, 51]
    assert any("frame 425" in d for d in report.damaged)
    want = (seq.frame_numbers, seq.masks, seq.values)
    for sizes in ([1], [len(data)], [3, 50, 1, 7]):
        got, dec = _frames_streamed(data, sizes)
        assert _same_frames(got, want), sizes
        assert [d.replace("<stream>", "<bytes>") for d in dec.damaged[:len(report.damaged)]] == report.damaged


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(which=st.integers(0, 3), flips=st.lists(st.integers(0, 10**6), min_size=1, max_size=5),
       garbage=st.binary(max_size=30), where=st.integers(0, 10**6),
       sizes=st.lists(st.integers(1, 300), min_size=1, max_size=6))
def test_damaged_streams_give_the_same_frames_for_any_chunking(which, flips, garbage, where, sizes):
    """The streaming decoder at any chunking gives exactly what the file decoder with
    resync gives, damaged or not, and frame numbers only increase."""
    data = bytearray(_STREAMS[which])
    for b in flips:
        b %= len(data) * 8
        data[b // 8] ^= 1 << (7 - b % 8)
    where %= len(data) + 1
    data = bytes(data[:where]) + garbage + bytes(data[where:])
    try:
        seq, _ = decode_fba(data, resync=True)
    except BitstreamError:
        return                                         # no start code survived
    want = (seq.frame_numbers, seq.masks, seq.values)
    assert np.all(np.diff(seq.frame_numbers) > 0)
    for chunks in (sizes, [1]):
        got, _ = _frames_streamed(data, chunks)
        assert _same_frames(got, want), chunks


_STREAMS = [encode_fba(read_fap(SAMPLES[k]), quant=q, intra_every=ie).data
            for k, q, ie in ((0, 2, 25), (1, 4, 5), (2, 1, 25), (0, 4, 10))]


def test_streaming_costs_linear_time_whatever_the_chunk_size(monkeypatch):
    """Every byte is unpacked once and decoded bytes are dropped: feeding a long stream
    in 1 MB chunks or 4 kB chunks unpacks the same bytes, and the buffer stays small."""
    import mpeg4face.decoder.stream.bits as bits

    seq = read_fap(SAMPLES[0])
    reps = 40
    long = FapSequence(seq.version, seq.name, seq.fps, np.tile(seq.masks, (reps, 1)), np.tile(seq.values, (reps, 1)),
                       np.tile(seq.visemes, (reps, 1)), np.tile(seq.expressions, (reps, 1)),
                       np.arange(len(seq) * reps))
    data = encode_fba(long, quant=2).data
    unpacked = []
    real = bits.np.unpackbits
    monkeypatch.setattr(bits.np, "unpackbits", lambda a, *k, **kw: unpacked.append(len(a)) or real(a, *k, **kw))
    for chunk in (4096, 1 << 20):
        unpacked.clear()
        dec = FbaStreamDecoder()
        biggest = 0
        n = 0
        for i in range(0, len(data), chunk):
            n += len(dec.feed(data[i:i + chunk]))
            biggest = max(biggest, len(dec._r.data))
        n += len(dec.close())
        assert n == len(long) and not dec.damaged
        assert sum(unpacked) == len(data), chunk
        assert biggest <= chunk + 8192, (chunk, biggest)


def test_decoder_recovers_at_the_next_intra_plane():
    data = bytearray(_RES.data)
    # damage the first intra period
    mid = len(data) // 5
    for k in range(mid, mid + 6):
        data[k] ^= 0x5A
    with pytest.raises(BitstreamError):
        decode_fba(bytes(data))
    seq, report = decode_fba(bytes(data), resync=True)
    assert report.damaged
    rec = _RES.reconstructed
    # the frames after the damage are back, exactly, from the next intra plane on
    last = seq.frame_numbers[-1]
    assert last == rec.frame_numbers[-1]
    tail = np.flatnonzero(rec.frame_numbers >= 50)
    got = {int(f): i for i, f in enumerate(seq.frame_numbers)}
    for i in tail:
        j = got[int(rec.frame_numbers[i])]
        assert np.array_equal(seq.values[j][rec.masks[i]], rec.values[i][rec.masks[i]])


def test_cli_encode_decode_and_play_paths(tmp_path):
    fba, back = tmp_path / "s.fba", tmp_path / "s.fap"
    proc = run_cli("encode", SAMPLES[0], str(fba), "--quant", "2", "--intra-every", "25")
    assert proc.returncode == 0, proc.stderr
    assert "kbit/s" in proc.stderr and "open_jaw (3):" in proc.stderr
    proc = run_cli("decode", str(fba), str(back))
    assert proc.returncode == 0, proc.stderr
    a = read_fap(back)
    assert len(a) == len(read_fap(SAMPLES[0]))
    png1, png2 = tmp_path / "a.png", tmp_path / "b.png"
    assert run_cli("render", "--fba", str(fba), "--frame", "20", "--out", str(png1), "--size", "64x64").returncode == 0
    assert run_cli("render", "--fap", str(back), "--frame", "20", "--out", str(png2), "--size", "64x64").returncode == 0
    assert png1.read_bytes() == png2.read_bytes()
    bad = tmp_path / "bad.fba"
    bad.write_bytes(fba.read_bytes()[:40])
    proc = run_cli("decode", str(bad), str(tmp_path / "x.fap"))
    assert proc.returncode == 2 and "bad.fba" in proc.stderr and "byte" in proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "x.fap").exists()
    proc = run_cli("decode", str(bad), str(tmp_path / "y.fap"), "--resync")
    assert proc.returncode == 0 and "damaged" in proc.stderr
    proc = run_cli("encode", SAMPLES[0], str(tmp_path / "q.fba"), "--quant", "0")
    assert proc.returncode == 2 and "1..31" in proc.stderr
    fast = tmp_path / "fast.fap"                       # a frame rate the syntax cannot carry
    fast.write_text(open(SAMPLES[1]).read().replace("smile 25 ", "smile 1000 ", 1))
    proc = run_cli("encode", str(fast), str(tmp_path / "fast.fba"))
    assert proc.returncode == 2 and "fast.fap" in proc.stderr and "frame rate" in proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "fast.fba").exists()
    both = tmp_path / "both.fba"
    proc = run_cli("encode", SAMPLES[0], str(both), "--quant", "2", "--intra-every", "25", "--no-lr-interpolation")
    assert proc.returncode == 0, proc.stderr
    assert both.stat().st_size > fba.stat().st_size
    assert run_cli("decode", str(both), str(tmp_path / "both.fap")).returncode == 0
    assert read_fap(tmp_path / "both.fap").values.tolist() == a.values.tolist()


def _stream_all(data, chunks, rng, decoder=None):
    from mpeg4face.decoder.stream.bitstream import FbaStreamDecoder

    dec = decoder or FbaStreamDecoder()
    got, i = [], 0
    while i < len(data):
        k = int(rng.integers(1, chunks))
        got.append(dec.feed(data[i:i + k]))
        i += k
    got.append(dec.close())
    nums = np.concatenate([g.frame_numbers for g in got])
    vals = np.concatenate([g.values for g in got])
    return dec, nums, vals


def test_streaming_decoder_equals_the_file_decoder_for_any_chunking():
    rng = np.random.default_rng(11)
    ref, _ = decode_fba(_RES.data)
    for chunks in (2, 7, 64, 1000):
        dec, nums, vals = _stream_all(_RES.data, chunks, rng)
        assert np.array_equal(nums, ref.frame_numbers) and np.array_equal(vals, ref.values)
        assert dec.ended and not dec.damaged


def test_streaming_decoder_joins_late_and_carries_on_after_damage():
    rng = np.random.default_rng(12)
    ref, _ = decode_fba(_RES.data)
    data = _RES.data
    # join in the middle of the first second: the first frames come at the next intra plane
    dec, nums, vals = _stream_all(data[len(data) // 8:], 50, rng)
    assert nums[0] == 25 and nums[-1] == ref.frame_numbers[-1]
    keep = np.isin(ref.frame_numbers, nums)
    assert np.array_equal(vals, ref.values[keep])
    # damage in the middle: reported, and the later seconds come back exactly
    broken = bytearray(data)
    for k in range(len(data) // 2, len(data) // 2 + 5):
        broken[k] ^= 0xA5
    dec, nums, vals = _stream_all(bytes(broken), 30, rng)
    assert dec.damaged and dec.ended
    late = ref.frame_numbers >= 75
    got = dict(zip(nums.tolist(), range(len(nums))))
    for i in np.flatnonzero(late):
        assert np.array_equal(vals[got[int(ref.frame_numbers[i])]], ref.values[i])


def _single_bit_damage(res, rng, count):
    """``count`` copies of ``res.data``, each with one bit flipped in the 48 bytes before
    a plane start code (where undetected damage can run into the start code)."""
    data = res.data
    codes = [k for k in range(len(data) - 3) if data[k:k + 4] == b"\x00\x00\x01\xbb"]
    out = []
    for _ in range(count):
        j = int(rng.integers(1, len(codes)))
        b = int(rng.integers(max(codes[j - 1] + 4, codes[j] - 48), codes[j]))
        broken = bytearray(data)
        broken[b] ^= 1 << int(rng.integers(0, 8))
        out.append((bytes(broken), b, [k for k in codes if k > b]))
    return out


def test_resync_finds_a_start_code_that_damaged_data_ran_into():
    """A flipped bit just before a plane start code may go undetected and make the
    damaged plane read into the start code.  The decoder must still find that start
    code: every intra period that starts after the damage comes back exactly, in the
    file decoder and in the streaming decoder, for any chunking."""
    seq = read_fap(SAMPLES[0])
    res = encode_fba(seq, intra_every=25)
    rec = res.reconstructed
    rng = np.random.default_rng(5)
    for case, (broken, b, later) in enumerate(_single_bit_damage(res, rng, 40)):
        got, report = decode_fba(broken, resync=True)
        # the plane start codes after the damage begin intra periods at frames 25, 50, 75
        codes = [k for k in range(len(res.data) - 3) if res.data[k:k + 4] == b"\x00\x00\x01\xbb"]
        first = 25 * codes.index(later[0]) if later else len(rec)
        want = rec.frame_numbers >= first
        # (undetected damage may have miscounted frames: the time code then keeps the
        # numbering within its second)
        n = int(want.sum())
        assert len(got) >= n, (b, report.damaged)
        assert np.array_equal(got.values[-n:], rec.values[want]), (b, report.damaged)
        assert np.abs(got.frame_numbers[-n:] - rec.frame_numbers[want]).max() < 25
        for chunk in ((1, 1000) if case % 8 == 0 else (5, 1000)):
            dec = FbaStreamDecoder()
            parts = [dec.feed(broken[i:i + chunk]) for i in range(0, len(broken), chunk)] + [dec.close()]
            assert np.array_equal(np.concatenate([p.values for p in parts]), got.values), (b, chunk)
            # damage is reported at the same place as by the file decoder
            assert [d.split(")")[0] for d in dec.damaged[:1]] == [d.split(")")[0].replace("<bytes>", "<stream>")
                                                                  for d in report.damaged[:1]]


def test_streaming_decoder_sees_the_end_code_and_the_last_frame_at_once():
    for n in range(1, 9):
        seq = FapSequence.empty(25.0, "still", n)
        res = encode_fba(seq, intra_every=100)
        dec = FbaStreamDecoder()
        assert len(dec.feed(res.data)) == n and dec.ended, n
        assert len(dec.close()) == 0 and not dec.damaged
        assert len(dec.close()) == 0                   # closing twice adds nothing


def test_encoder_refuses_what_the_syntax_cannot_carry_and_stores_what_the_decoder_gives():
    seq = FapSequence.empty(25.0, "gap", 2)
    seq.masks[:, 2] = True
    seq.frame_numbers = np.array([0, 2_000_000])
    with pytest.raises(ValueError, match="skipped"):
        encode_fba(seq)
    with pytest.raises(ValueError, match="frame rate"):
        encode_fba(FapSequence.empty(1000.0, "fast", 2))
    with pytest.raises(ValueError, match="plane_start_codes"):
        encode_fba(FapSequence.empty(25.0, "x", 2), plane_start_codes="some")
    # a rate that is not a sixteenth: the nearest sixteenth, not the nearest integer
    dec, _ = decode_fba(encode_fba(FapSequence.empty(12.34, "odd", 3)).data)
    assert dec.fps == pytest.approx(12.3125)
    # values near the int32 limit: the reconstruction is stored as the decoder stores it
    big = FapSequence.empty(25.0, "big", 3000)
    big.masks[:, 46] = True                                  # FAP 47, QP 512
    big.values[:, 46] = np.minimum(np.arange(3000, dtype=np.int64) * 900_000, 2**31 - 1)
    res = encode_fba(big, quant=1, intra_every=10**6)
    _same(decode_fba(res.data)[0], res.reconstructed)
    # blend and intensity 63 stay 63 at a coarse fap_quant (63 / 2 rounds to 32 steps)
    hl = FapSequence.empty(25.0, "hl", 2)
    hl.masks[:, :2] = True
    hl.visemes[:, 2] = 63
    hl.expressions[:, 1] = 63
    hl.values[:, 0] = hl.values[:, 1] = 63
    for quant in (2, 4):
        res = encode_fba(hl, quant=quant)
        got, _ = decode_fba(res.data)
        assert got.visemes[:, 2].max() == 63 and got.expressions[:, 1].max() == 63
        _same(got, res.reconstructed)


def test_a_twin_sent_alone_is_never_invented_by_the_decoder():
    """fap_mask_type 2 fills in every missing twin of its group, so a group with a twin
    sent alone keeps both twins of its equal pairs."""
    seq = FapSequence.empty(25.0, "lone", 5)
    l, r = tables.fap("stretch_l_cornerlip").number - 1, tables.fap("stretch_r_cornerlip").number - 1
    lone = tables.fap("lower_t_lip_lm").number - 1                  # its twin lower_t_lip_rm is not sent
    seq.masks[:, [l, r, lone]] = True
    seq.values[:, l] = seq.values[:, r] = 100
    seq.values[:, lone] = 50
    res = encode_fba(seq)
    got, _ = decode_fba(res.data)
    assert np.array_equal(got.masks, seq.masks)
    _same(got, res.reconstructed)


def test_streams_past_32_hours_and_far_frame_numbers_decode_alike():
    """The time code has 5 bits of hours: later intra planes go without one.  Both
    decoders number an undamaged stream from its skips, whatever its time codes say."""
    for fps, numbers in ((1.0, [200_000, 200_001, 200_002]),            # 55 hours at 1 fps
                         (25.0, [1_000_000, 2_000_000, 3_000_000])):     # past 32 hours at 25 fps
        seq = FapSequence.empty(fps, "far", 3)
        seq.masks[:, 5] = True
        seq.values[:, 5] = [10, 20, 30]
        seq.frame_numbers = np.array(numbers, np.int64)
        res = encode_fba(seq, intra_every=1)
        ref, report = decode_fba(res.data)
        assert ref.frame_numbers.tolist() == seq.frame_numbers.tolist() and not report.damaged
        dec = FbaStreamDecoder()
        parts = [dec.feed(res.data), dec.close()]
        assert np.concatenate([p.frame_numbers for p in parts]).tolist() == seq.frame_numbers.tolist()


def test_streaming_a_long_plane_byte_by_byte_takes_few_attempts(monkeypatch):
    """An incomplete plane is tried again only when the buffer has grown by half of it,
    so a 33 kB plane (a skip of a million frames) fed byte by byte costs a few dozen
    attempts, not one per byte."""
    import mpeg4face.decoder.stream.bitstream as bs

    seq = FapSequence.empty(25.0, "gap", 2)
    seq.masks[:, 5] = True
    seq.frame_numbers = np.array([0, 1_000_000], np.int64)
    data = encode_fba(seq).data
    assert len(data) > 30_000
    calls = []
    real = bs.decode_plane
    monkeypatch.setattr(bs, "decode_plane", lambda *a, **k: calls.append(1) or real(*a, **k))
    dec = FbaStreamDecoder()
    got = [dec.feed(data[i:i + 1]) for i in range(len(data))] + [dec.close()]
    assert sum(len(g) for g in got) == 2 and not dec.damaged
    assert len(calls) < 100, len(calls)
