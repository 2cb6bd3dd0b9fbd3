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


def test_emulation_prevention_counts_only_coded_bits_and_stuffs_before_the_next():
    # the reference lineage: 22 coded zeros, then a stuffed 1 before the next coded bit
    w = BitWriter()
    for _ in range(22):
        w.coded_bit(0)
    assert len(w) == 22                     # nothing stuffed yet: no coded bit follows
    w.coded_bit(0)
    assert len(w) == 24                     # the 1 went in before the 23rd zero
    r = BitReader(w.to_bytes())
    r.begin_block()
    assert [r.coded_bit() for _ in range(23)] == [0] * 23 and r.pos == 24
    # raw bits are never counted, and a flush starts the count again
    w = BitWriter()
    w.bits(0, 30)
    assert len(w) == 30
    for _ in range(20):
        w.coded_bit(0)
    w.end_block()
    for _ in range(20):
        w.coded_bit(0)
    assert len(w) == 70
    # a coded zero where the stuffed 1 must be: the block ran into a start code
    r = BitReader(bytes(8))
    r.begin_block()
    for _ in range(30):
        r.coded_bit()
    with pytest.raises(BitstreamError, match="start code"):
        r.rewind(0)


def test_truncated_input_is_a_clear_error():
    r = BitReader(b"\xff")
    r.bits(8)
    with pytest.raises(BitstreamError, match="truncated"):
        r.bit()
