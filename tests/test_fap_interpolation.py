"""FAP interpolation for partial streams."""
import numpy as np
import pytest
from conftest import run_cli
from mpeg4face.decoder.face import tables
from mpeg4face.decoder.face.rig import generic_rig
from mpeg4face.decoder.stream.fap_file import FapSequence, write_fap
from mpeg4face.decoder.stream.fap_interpolation import FapInterpolator, interpolation_rules
from mpeg4face.decoder.stream.high_level import resolve_sequence


def _n(name):
    return tables.fap(name).number - 1


def _stream(frames):
    seq = FapSequence.empty(25.0, "partial", len(frames))
    for i, fr in enumerate(frames):
        for k, v in fr.items():
            seq.masks[i, _n(k)] = True
            seq.values[i, _n(k)] = v
    return seq


LEFT_ONLY = {"stretch_l_cornerlip": 120, "raise_l_cornerlip": 200, "raise_l_i_eyebrow": 150,
             "close_t_l_eyelid": 400, "lift_l_cheek": 100}


def test_every_rule_names_real_faps_and_left_right_rules_pair_up():
    rules = interpolation_rules()
    sym = {(t, s) for t, s, f, kind in rules if kind == "symmetry"}
    assert all((s, t) in sym for t, s in sym)
    for t, s, f, kind in rules:
        assert 3 <= t <= 68 and 3 <= s <= 68 and t != s


def test_left_only_stream_animates_the_right_side_symmetrically():
    rig = generic_rig()
    r = resolve_sequence(_stream([LEFT_ONLY]))[0]
    for k, v in LEFT_ONLY.items():
        assert r[_n(k.replace("_l_", "_r_"))] == v
    fp = rig.head.feature_points.as_dict(rig.pose(r).positions)
    for left in ("8.3", "2.4", "4.1", "3.1", "5.1"):
        right = tables.mirror_label(left)
        a, b = np.asarray(fp[left]), np.asarray(fp[right])
        assert np.allclose(a * (-1, 1, 1), b, atol=2e-3), (left, a, b)
    # and without interpolation the right side stays neutral
    plain = resolve_sequence(_stream([LEFT_ONLY]), interpolate=False)[0]
    assert plain[_n("stretch_r_cornerlip")] == 0


def test_explicit_right_side_values_win():
    r = resolve_sequence(_stream([{**LEFT_ONLY, "stretch_r_cornerlip": -40}]))[0]
    assert r[_n("stretch_r_cornerlip")] == -40
    # set once, held: still explicit later, even at 0
    r = resolve_sequence(_stream([{"stretch_l_cornerlip": 120, "stretch_r_cornerlip": 0}, {"stretch_l_cornerlip": 90}]))
    assert r[1, _n("stretch_r_cornerlip")] == 0


def test_inner_and_outer_lips_and_the_jaw_follow_each_other():
    r = resolve_sequence(_stream([{"raise_b_midlip_o": -300, "lower_t_midlip_o": -100}]))[0]
    assert r[_n("raise_b_midlip")] == -300 and r[_n("lower_t_midlip")] == -100
    assert r[_n("raise_b_lip_lm")] == pytest.approx(-255) and r[_n("raise_b_lip_rm_o")] == pytest.approx(-255)
    assert r[_n("open_jaw")] == 300
    r = resolve_sequence(_stream([{"open_jaw": 400}]))[0]
    assert r[_n("raise_b_midlip")] == -400 and r[_n("raise_b_midlip_o")] == -400


def test_chains_reach_the_far_side_of_the_other_contour():
    v = np.zeros(68)
    v[_n("stretch_l_cornerlip")] = 77
    have = v != 0
    out, filled = FapInterpolator().fill(v, have)
    assert out[_n("stretch_r_cornerlip_o")] == 77 and filled[_n("stretch_r_cornerlip_o")]
    assert not filled[_n("stretch_l_cornerlip")]


def test_frames_in_bulk_equal_frames_one_by_one():
    rng = np.random.default_rng(3)
    values = rng.integers(-200, 200, (40, 68)).astype(float)
    have = rng.random((40, 68)) < 0.3
    fi = FapInterpolator()
    bulk, fb = fi.fill(values, have)
    for i in range(40):
        one, fo = fi.fill(values[i], have[i])
        assert np.array_equal(one, bulk[i]) and np.array_equal(fo, fb[i])


def test_cli_option_turns_interpolation_off(tmp_path):
    path = tmp_path / "left.fap"
    write_fap(path, _stream([LEFT_ONLY]))
    a, b = tmp_path / "a.obj", tmp_path / "b.obj"
    assert run_cli("export", "--fap", str(path), "--out", str(a)).returncode == 0
    assert run_cli("export", "--fap", str(path), "--out", str(b), "--no-interpolation").returncode == 0
    va = [l for l in a.read_text().splitlines() if l.startswith("v ")]
    vb = [l for l in b.read_text().splitlines() if l.startswith("v ")]
    assert len(va) == len(vb) and va != vb
