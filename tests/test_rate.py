"""Rate-distortion control (``encode --max-error``): every stream it writes decodes with
the unchanged decoder within the budget, measured here independently of the encoder."""
import os

import numpy as np
import pytest
from conftest import run_cli
from mpeg4face.decoder.errors import InputError
from mpeg4face.decoder.face import tables
from mpeg4face.decoder.face.rig import generic_rig
from mpeg4face.decoder.stream.bitstream import decode_fba, encode_fba
from mpeg4face.decoder.stream.fap_file import FapSequence, read_fap
from mpeg4face.decoder.stream.high_level import resolve_sequence
from mpeg4face.decoder.stream.rate import encode_rd

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLES = ("speech.fap", "smile.fap", "blink.fap", "head_turn.fap", "look_around.fap")


def _weights():
    """Model units of feature-point motion per FAP unit on the generic head, computed here:
    translations by their FAPU, rotations by posing the rig."""
    rig = generic_rig()
    fp = rig.head.feature_points
    rest = fp.positions(rig.pose(np.zeros(68, np.float32)).positions)
    w = np.zeros(68)
    for k, fap in enumerate(tables.faps()):
        if k < 2:
            continue
        if fap.is_rotation:
            v = np.zeros(68, np.float32)
            v[k] = 0.01 / tables.AU
            w[k] = np.linalg.norm(fp.positions(rig.pose(v).positions) - rest, axis=1).max() / v[k]
        else:
            w[k] = rig.fapu.unit(fap.fapu)
    return w, float(np.ptp(rig.head.positions[:, 1]))


WEIGHTS, HEIGHT = _weights()


def worst_error(source: FapSequence, data: bytes) -> float:
    """% of the head's height: the decoded stream's resolved values against the source's."""
    dec, report = decode_fba(data, "rd stream")
    assert not report.damaged
    assert np.array_equal(dec.frame_numbers, source.frame_numbers)
    a = resolve_sequence(source).astype(float)
    b = resolve_sequence(dec).astype(float)
    return float((np.abs(a - b) * WEIGHTS).max()) / HEIGHT * 100


def random_stream(seed: int, frames: int = 80, visemes: bool = False) -> FapSequence:
    rng = np.random.default_rng(seed)
    seq = FapSequence.empty(25.0, "random", frames)
    for k in range(2, 68):
        if rng.random() < 0.4:
            lo, hi = tables.faps()[k].intra_range
            span = (hi - lo) / 4
            walk = np.cumsum(rng.normal(0, span / 30, frames)) + rng.normal(0, span / 4)
            if rng.random() < 0.3:
                walk[:] = walk[0]                         # still
            seq.values[:, k] = np.clip(walk, lo, hi).astype(np.int32)
            seq.masks[:, k] = True
            if rng.random() < 0.2:                        # set only from a later frame on
                start = int(rng.integers(1, frames))
                seq.masks[:start, k] = False
                seq.values[:start, k] = 0
    if visemes:
        seq.masks[:, 0] = True
        seq.visemes[:, 0] = rng.integers(0, 15, frames)
        seq.visemes[:, 1] = rng.integers(0, 15, frames)
        seq.visemes[:, 2] = np.clip(np.cumsum(rng.integers(-6, 7, frames)) + 30, 0, 63)
        seq.values[:, 0] = seq.visemes[:, 2]
    return seq


@pytest.mark.parametrize("budget", [0.02, 0.1, 0.3, 1.0])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_random_streams_stay_within_the_budget(seed, budget):
    seq = random_stream(seed, visemes=seed == 3)
    res = encode_rd(seq, budget)
    # below the syntax's floor (half the finest step of a FAP sent) the floor is met
    assert worst_error(seq, res.data) <= max(budget, res.error_floor * (1 + 1e-3)) * (1 + 1e-9)
    assert not res.clipped
    assert res.error_floor < 0.07                 # head rotations: 0.058 %


@pytest.mark.parametrize("budget", [0.02, 0.1, 1.0])
@pytest.mark.parametrize("name", SAMPLES)
def test_samples_stay_within_the_budget_and_beat_a_fixed_quant(name, budget):
    seq = read_fap(os.path.join(ROOT, "samples", name))
    res = encode_rd(seq, budget)
    err = worst_error(seq, res.data)
    assert err <= max(budget, res.error_floor * (1 + 1e-3)) * (1 + 1e-9)
    # no fixed fap_quant within the same budget is smaller (the finest is the fallback)
    fixed = [len(r.data) for r in (encode_fba(seq, quant=q) for q in range(1, 32))
             if worst_error(seq, r.data) <= budget]
    if fixed:
        assert len(res.data) <= min(fixed)
    # a looser budget never costs more
    if budget < 1.0:
        assert len(encode_rd(seq, budget * 10).data) <= len(res.data)


def test_intra_planes_at_most_every_period_and_still_faps_not_resent():
    seq = FapSequence.empty(25.0, "still", 100)
    seq.masks[:, 2] = seq.masks[:, 48] = True
    seq.values[:, 2] = np.r_[np.linspace(0, 600, 25), np.full(75, 600)].astype(np.int32)    # opens, stays
    seq.values[:, 48] = (3000 * np.sin(np.arange(100) / 8)).astype(np.int32)                # head keeps turning
    res = encode_rd(seq, 0.1, max_intra_period=25)
    assert res.intra_planes == 4
    dec, _ = decode_fba(res.data)
    assert dec.masks[:25, 2].all() and not dec.masks[25:, 2].any()     # held by the decoder after it stops
    assert dec.masks[:, 48].all()
    assert worst_error(seq, res.data) <= 0.1
    assert encode_rd(seq, 0.1, max_intra_period=100).intra_planes == 1


def test_twins_within_the_budget_of_each_other_are_sent_once():
    seq = FapSequence.empty(25.0, "twins", 50)
    t = np.arange(50)
    seq.masks[:, 52] = seq.masks[:, 53] = True                 # stretch_l/r_cornerlip_o
    seq.values[:, 52] = (100 * np.sin(t / 5)).astype(np.int32)
    seq.values[:, 53] = seq.values[:, 52] + (t % 3) - 1        # one unit apart: well within the budget
    res = encode_rd(seq, 0.1)
    dec, _ = decode_fba(res.data)
    shown = resolve_sequence(dec)
    assert np.array_equal(shown[:, 52], shown[:, 53])          # one value, copied by the decoder
    assert worst_error(seq, res.data) <= 0.1
    plain = encode_fba(seq, quant=1)
    assert len(res.data) < len(plain.data)


def test_faps_the_decoder_interpolates_within_budget_are_not_sent():
    # outer lips within a unit of the inner ones, lip midpoints at 0.85 of the middle
    seq = FapSequence.empty(25.0, "lips", 60)
    t = np.arange(60)
    inner = (200 * np.sin(t / 6)).astype(np.int32)
    # columns: raise_b_midlip (5), its outer twin (52), raise_b_lip_lm (10) and its outer (57)
    for k, v in ((4, inner), (51, inner + 1), (9, (0.85 * inner).astype(np.int32)),
                 (56, (0.85 * inner + 1).astype(np.int32))):
        seq.masks[:, k] = True
        seq.values[:, k] = v
    res = encode_rd(seq, 0.1)
    dec, _ = decode_fba(res.data)
    assert dec.masks[:, 4].all() and not dec.masks[:, [51, 9, 56]].any()
    assert worst_error(seq, res.data) <= 0.1
    every = encode_rd(seq, 0.1, interpolation=False)
    assert decode_fba(every.data)[0].masks[:, [4, 51, 9, 56]].all()
    assert worst_error(seq, every.data) <= 0.1 and len(res.data) < 0.7 * len(every.data)
    # where the outer lip differs by more than the budget allows, it is sent
    seq.values[:, 51] = inner + 60
    dec, _ = decode_fba(encode_rd(seq, 0.1).data)
    assert dec.masks[:, 51].all()


REALWORLD = os.path.join(ROOT, "..", "shared", "realworld")


@pytest.mark.skipif(not os.path.isdir(REALWORLD), reason="needs ../shared/realworld (other systems' .fap files)")
def test_every_real_world_stream_stays_within_the_budget():
    import glob

    files = sorted(glob.glob(os.path.join(REALWORLD, "**", "*.fap"), recursive=True))
    assert len(files) > 100
    checked = 0
    for path in files:
        try:
            seq = read_fap(path)
        except InputError:                # the .fap tests cover what the reader refuses
            continue
        if not len(seq):
            continue
        res = encode_rd(seq, 0.1)
        assert worst_error(seq, res.data) <= max(0.1, res.error_floor * (1 + 1e-3)) * (1 + 1e-9), path
        checked += 1
    assert checked > 100


def test_cli_prints_the_achieved_error_and_refuses_absurd_budgets(tmp_path):
    out = tmp_path / "s.fba"
    r = run_cli("encode", os.path.join(ROOT, "samples", "speech.fap"), str(out), "--max-error", "0.2")
    assert r.returncode == 0, r.stderr
    assert "worst" in r.stderr and "% of the head's height" in r.stderr and "mm" in r.stderr
    seq = read_fap(os.path.join(ROOT, "samples", "speech.fap"))
    assert worst_error(seq, out.read_bytes()) <= 0.2
    for bad in (["--max-error", "0"], ["--max-error", "nan"], ["--max-error", "0.1", "--quant", "3"],
                ["--max-intra-period", "0"]):
        r = run_cli("encode", os.path.join(ROOT, "samples", "speech.fap"), str(tmp_path / "x.fba"), *bad)
        assert r.returncode == 2 and "Traceback" not in r.stderr, bad
        assert not (tmp_path / "x.fba").exists()


def _live_rd(seq, budget=0.1, lookahead=2, interpolation=True):
    from mpeg4face.decoder.stream.live import LiveDecoder, LiveRateEncoder, to_fba

    enc = LiveRateEncoder(seq.fps, budget, lookahead=lookahead, interpolation=interpolation)
    units, recs, lag = [], [], []
    for i in range(len(seq)):
        got = enc.push(seq.frame_numbers[i], seq.masks[i], seq.values[i], seq.visemes[i], seq.expressions[i])
        lag.append(i + 1 - len(units) - len(got))            # frames waiting for their look-ahead
        for au, rec in got:
            units.append(au)
            recs.append(rec)
    for au, rec in enc.flush():
        units.append(au)
        recs.append(rec)
    dec = LiveDecoder()
    for au, rec in zip(units, recs):                           # each AU decodes at once, as the encoder expects
        got = dec.decode(au.payload, au.frame)
        assert np.array_equal(got.values[rec.mask], rec.values[rec.mask])
    return enc, units, to_fba(units), max(lag)


@pytest.mark.parametrize("name", SAMPLES)
def test_live_rate_control_stays_within_the_budget_with_a_short_look_ahead(name):
    seq = read_fap(os.path.join(ROOT, "samples", name))
    for budget in (0.05, 0.1, 0.5):
        enc, units, data, lag = _live_rd(seq, budget)
        assert lag == 2 and enc.latency_s == pytest.approx(2 / seq.fps)
        assert worst_error(seq, data) <= budget * (1 + 1e-9) or budget < 0.06
        assert worst_error(seq, data) <= max(budget, 0.0583 * 1.001)
        assert len(units) == len(seq)


def test_live_rate_control_costs_less_than_fixed_quant_live_coding_within_the_budget():
    # (speech turns its head: fap_quant 1 is the only quant within 0.1 %, so the gain is
    # the dead band's alone)
    from mpeg4face.decoder.stream.live import LiveEncoder, to_fba

    seq = read_fap(os.path.join(ROOT, "samples", "speech.fap"))
    _, units, _, _ = _live_rd(seq, 0.1)
    rd_bits = sum(len(u.payload) for u in units) * 8
    fixed = []
    for q in range(1, 8):
        enc = LiveEncoder(seq.fps, q)
        aus = [enc.encode(seq.frame_numbers[i], seq.masks[i], seq.values[i], seq.visemes[i], seq.expressions[i])[0]
               for i in range(len(seq))]
        if worst_error(seq, to_fba(aus)) <= 0.1:
            fixed.append(sum(len(u.payload) for u in aus) * 8)
    assert fixed and rd_bits < min(fixed)
    # and the file encoder, which sees the whole stream, is not more than a third smaller
    # (speech's outer lips equal its inner ones: both leave them to the interpolation)
    assert rd_bits <= 1.5 * encode_rd(seq, 0.1).bits
    no_interp = _live_rd(seq, 0.1, interpolation=False)[1]
    assert rd_bits < 0.85 * sum(len(u.payload) for u in no_interp) * 8


def test_streams_that_define_visemes_are_coded_frame_by_frame_within_the_floor():
    seq = FapSequence.empty(25.0, "defs", 40)
    seq.masks[:, 0] = True
    seq.visemes[:, 0], seq.visemes[:, 2] = 3, 63
    seq.values[:, 0] = 63
    seq.visemes[5, 3] = 1                      # frame 5 redefines viseme 3 by its low-level FAPs
    seq.masks[5, 4] = True
    seq.values[5, 4] = 300
    res = encode_rd(seq, 0.1)
    assert worst_error(seq, res.data) <= max(0.1, res.error_floor)
