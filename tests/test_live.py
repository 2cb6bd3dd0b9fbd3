"""Live FBA coding: one frame in, one access unit out; one access unit in, its frame out;
bit-exact with the file codec both ways."""
import os

import numpy as np
import pytest
from mpeg4face.decoder.stream import bitstream as bs
from mpeg4face.decoder.stream import live
from mpeg4face.decoder.stream.fap_file import FapSequence, read_fap

SAMPLES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "samples")


def _speech():
    return read_fap(os.path.join(SAMPLES, "speech.fap"))


def _code(seq, **kw):
    enc = live.LiveEncoder(seq.fps, **kw)
    units, recs = [], []
    for i in range(len(seq)):
        au, rec = enc.encode(seq.frame_numbers[i], seq.masks[i], seq.values[i], seq.visemes[i], seq.expressions[i])
        units.append(au)
        recs.append(rec)
    return enc, units, recs


@pytest.mark.parametrize("name", ["speech.fap", "smile.fap", "blink.fap", "look_around.fap"])
def test_a_live_coded_stream_is_a_file_stream(name):
    seq = read_fap(os.path.join(SAMPLES, name))
    enc, units, recs = _code(seq)
    dseq, report = bs.decode_fba(live.to_fba(units))
    assert report.damaged == [] and len(dseq) == len(seq)
    assert np.array_equal(dseq.values, np.array([r.values for r in recs]))
    assert np.array_equal(dseq.masks, np.array([r.mask for r in recs]))
    assert np.array_equal(dseq.frame_numbers, seq.frame_numbers)
    # each access unit decodes on its own, at once, to the same frame
    dec = live.LiveDecoder()
    for au, rec in zip(units, recs):
        f = dec.decode(au.payload)
        assert f is not None and f.frame == au.frame and f.random_access == au.random_access
        assert np.array_equal(f.values, rec.values) and np.array_equal(f.visemes, rec.visemes)
    # the reconstruction is the quantised source: within half a step, nothing clipped
    qp, _, _ = bs.default_quantisation()
    err = np.abs(dseq.values.astype(np.int64) - seq.values)[:, 2:][seq.masks[:, 2:]]
    steps = np.broadcast_to(qp[2:], seq.masks[:, 2:].shape)[seq.masks[:, 2:]]
    assert np.all(err <= steps // 2 + 1) and enc.clipped == {}


def test_a_file_stream_decodes_access_unit_by_access_unit():
    seq = _speech()
    data = bs.encode_fba(seq, quant=2, intra_every=10).data
    fps, units = live.split_fba(data, "speech.fba")
    whole, _ = bs.decode_fba(data)
    assert fps == whole.fps and len(units) == len(whole)
    assert [u.random_access for u in units][:11] == [True] + [False] * 9 + [True]
    dec = live.LiveDecoder()
    frames = [dec.decode(u.payload) for u in units]
    assert np.array_equal(np.array([f.values for f in frames]), whole.values)
    assert [f.frame for f in frames] == list(whole.frame_numbers)
    # and back: the units are a file stream again (plane start codes before every plane)
    again, _ = bs.decode_fba(live.to_fba(units))
    assert np.array_equal(again.values, whole.values)


def test_intra_planes_come_on_start_period_mask_change_request_and_twins():
    n = 60
    seq = FapSequence.empty(25.0, "t", n)
    seq.masks[:, 2:12] = True                         # open_jaw .. (group 2)
    seq.masks[40:, 30:32] = True                      # a mask change at frame 40 (eyeballs)
    seq.values[:, 2] = np.arange(n) * 7
    enc, units, _ = _code(seq, intra_every=25)
    rap = [u.frame for u in units if u.random_access]
    assert rap == [0, 25, 40] and enc.reasons["start"] == 1 and enc.reasons["period"] == 1 \
        and enc.reasons["mask"] == 1
    # a request makes the next plane intra
    enc2 = live.LiveEncoder(25.0)
    a, _ = enc2.encode(0, seq.masks[0], seq.values[0])
    b, _ = enc2.encode(1, seq.masks[1], seq.values[1])
    enc2.request_intra()
    c, _ = enc2.encode(2, seq.masks[2], seq.values[2])
    assert (a.random_access, b.random_access, c.random_access) == (True, False, True)
    # left/right twins merged while equal; the plane where they part is intra
    tw = FapSequence.empty(25.0, "t", 10)
    tw.masks[:, 18:20] = True                         # close_t_l_eyelid / close_t_r_eyelid (FAPs 19, 20)
    tw.values[:, 18] = tw.values[:, 19] = 100
    tw.values[6:, 19] = 400
    enc3, units3, recs3 = _code(tw)
    assert [u.random_access for u in units3] == [True] + [False] * 5 + [True] + [False] * 3
    assert enc3.reasons["twins"] == 1
    assert recs3[3].values[19] == recs3[3].values[18] and recs3[7].values[19] != recs3[7].values[18]


def test_a_step_beyond_the_inter_range_starts_an_intra_plane_instead_of_clipping():
    seq = FapSequence.empty(25.0, "t", 30)
    seq.masks[:, 2] = True
    seq.values[:15, 2] = 0
    seq.values[15:, 2] = 1200                          # a jump far beyond the first period's steps
    enc, units, recs = _code(seq)
    assert units[15].random_access and enc.reasons["range"] == 1
    assert enc.clipped == {} and abs(recs[15].values[2] - 1200) <= 2


def test_damage_and_loss_wait_for_the_next_random_access_point():
    seq = _speech()
    enc, units, recs = _code(seq, intra_every=10)
    dec = live.LiveDecoder()
    assert dec.decode(units[0].payload) is not None
    broken = bytearray(units[1].payload)
    broken[len(broken) // 2] ^= 0x5A
    got = dec.decode(bytes(broken), units[1].frame)
    # a damaged plane is refused (or decodes to other values, never to an exception)
    assert got is None or not np.array_equal(got.values, recs[1].values)
    dec = live.LiveDecoder()
    dec.decode(units[0].payload, 0)
    assert dec.decode(units[1].payload[:1], 1) is None           # truncated: refused
    assert dec.damaged == 1 and not dec.synchronised
    assert dec.decode(units[2].payload, 2) is None               # inter, nothing to predict from
    assert dec.waiting == 1
    f = dec.decode(units[10].payload, 10)                        # the next intra plane
    assert f is not None and np.array_equal(f.values, recs[10].values)
    # an inter plane whose predecessor was lost is refused, not misdecoded
    dec2 = live.LiveDecoder()
    dec2.decode(units[0].payload, 0)
    assert dec2.decode(units[2].payload, 2) is None and dec2.damaged == 1
    assert dec.decode(b"", 11) is None and dec.decode(b"\x80" * 5000, 12) is None


def test_a_receiver_joining_at_a_random_access_point_decodes_as_one_that_was_there():
    seq = _speech()
    enc, units, recs = _code(seq, intra_every=20)
    late = live.LiveDecoder()
    start = next(i for i, u in enumerate(units) if u.random_access and i > 30)
    out = [late.decode(u.payload, u.frame) for u in units[start:]]
    assert np.array_equal(np.array([f.values for f in out]), np.array([r.values for r in recs[start:]]))
    assert [f.frame for f in out] == [u.frame for u in units[start:]]


def test_the_live_encoder_refuses_frames_out_of_order():
    enc = live.LiveEncoder(25.0)
    m = np.zeros(68, bool)
    m[2] = True
    enc.encode(5, m, np.zeros(68))
    with pytest.raises(ValueError):
        enc.encode(5, m, np.zeros(68))
    with pytest.raises(ValueError):
        enc.encode(5 + live.MAX_LIVE_SKIP + 2, m, np.zeros(68))


def test_live_coding_costs_little_more_than_the_file_encoder_that_sees_ahead():
    seq = _speech()
    _, units, _ = _code(seq)
    live_bits = sum(len(u.payload) for u in units) * 8
    file_bits = bs.encode_fba(seq).bits
    assert live_bits < 1.35 * file_bits
