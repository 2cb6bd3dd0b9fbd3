"""The adaptive arithmetic coder and the bit layer (start codes, emulation prevention)."""
import numpy as np
import pytest
from mpeg4face.decoder.stream.arith import MAX_FREQUENCY, AdaptiveModel, ArithmeticDecoder, ArithmeticEncoder
from mpeg4face.decoder.stream.bits import MAX_ZEROS, BitReader, BitstreamError, BitWriter


def _round_trip(symbol_lists, sizes, adapt=True, raw_between=True):
    w = BitWriter()
    w.start_code(0xBA)
    for syms, n in zip(symbol_lists, sizes):
        enc, m = ArithmeticEncoder(w), AdaptiveModel(n)
        for s in syms:
            enc.encode(int(s), m)
            if adapt:
                m.update(int(s))
        enc.flush()
        if raw_between:
            w.bits(0b101, 3)
    w.start_code(0xB1)
    data = w.to_bytes()
    r = BitReader(data)
    assert r.take_start_code() == 0xBA if r.at_start_code() else data[:4] == b"\0\0\x01\xba"
    r.pos = 32
    out = []
    for syms, n in zip(symbol_lists, sizes):
        dec, m = ArithmeticDecoder(r), AdaptiveModel(n)
        dec.start()
        got = []
        for _ in syms:
            s = dec.decode(m)
            if adapt:
                m.update(s)
            got.append(s)
        dec.finish()
        if raw_between:
            assert r.bits(3) == 0b101
        out.append(got)
    assert r.at_start_code() == 0xB1
    return out, data


def test_random_symbol_streams_are_lossless():
    rng = np.random.default_rng(0)
    for trial in range(40):
        k = int(rng.integers(1, 4))
        sizes = [int(rng.integers(1, 3000)) for _ in range(k)]
        lists = [rng.integers(0, n, int(rng.integers(0, 300))) for n in sizes]
        out, _ = _round_trip(lists, sizes, adapt=bool(trial % 2))
        assert [list(x) for x in lists] == out


def test_skewed_streams_compress_and_models_rescale():
    rng = np.random.default_rng(1)
    n = 50
    syms = np.minimum(rng.geometric(0.6, 40000) - 1, n - 1)     # 40,000 updates: several rescalings
    out, data = _round_trip([syms], [n])
    assert out[0] == list(syms)
    assert len(data) * 8 / len(syms) < 2.0                      # far below log2(50) = 5.6 bits
    m = AdaptiveModel(n)
    for s in syms:
        m.update(int(s))
        assert m.cumul[0] < MAX_FREQUENCY
    assert np.all(np.diff(m.cumul) <= 0) and m.cumul[-1] == 0 and m.cumul[0] == m.freq.sum()


def test_long_zero_runs_never_emulate_a_start_code():
    # symbol 0 of a huge, static model: the coder emits long runs of zero bits
    syms = np.zeros(5000, np.int64)
    out, data = _round_trip([syms], [16000], adapt=False)
    assert out[0] == list(syms)
    bits = np.unpackbits(np.frombuffer(data, np.uint8))
    # no 23 zeros anywhere except inside the start codes themselves
    body = bits[32:-40]
    run = best = 0
    for b in body:
        run = run + 1 if b == 0 else 0
        best = max(best, run)
    assert best <= MAX_ZEROS
    assert data[4:-5].find(b"\x00\x00\x01") < 0


def test_writer_inserts_and_reader_drops_the_emulation_bit():
    w = BitWriter()
    w.bits(0, 30)
    w.bit(1)
    assert len(w) == 32                     # one 1 inserted after 22 zeros
    r = BitReader(w.to_bytes())
    assert r.bits(30) == 0 and r.bit() == 1
    broken = np.zeros(40, np.uint8)
    r = BitReader(np.packbits(broken).tobytes())
    with pytest.raises(BitstreamError, match="23 zero bits"):
        r.bits(30)


def test_truncated_input_is_a_clear_error():
    r = BitReader(b"\xff")
    r.bits(8)
    with pytest.raises(BitstreamError, match="truncated"):
        r.bit()
