"""FAP interpolation for partial streams."""
import numpy as np
import pytest
from conftest import run_cli
from mpeg4face.decoder.face import tables
from mpeg4face.decoder.face.rig import generic_rig
from mpeg4face.decoder.stream.fap_file import FapSequence, write_fap
from mpeg4face.decoder.stream.fap_interpolation import (
    FapInterpolator,
    interpolation_rules,
)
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


# ----------------------------------------------------------------- a Face Interpolation Table

def _fit_with(rule_for, fit=None):
    """``fit`` (the defaults) with the rule for FAP ``rule_for[0]`` replaced by
    ``rule_for[1]`` (an InterpolationRule)."""
    import dataclasses

    from mpeg4face.decoder.fdp import fat

    fit = fit or fat.default_fit()
    rules = tuple(rule_for[1] if r.target == rule_for[0] else r for r in fit.rules)
    return dataclasses.replace(fit, rules=rules)


def _rule(parents, target, terms, den=(), impulse=None):
    """``terms``: ``(coef, exponents)`` of N; ``den`` likewise for D."""
    from mpeg4face.decoder.fdp.fat import InterpolationRule

    p = len(parents)
    ne = np.array([e for _, e in terms], np.int64).reshape(-1, p)
    de = np.array([e for _, e in den], np.int64).reshape(-1, p)
    return InterpolationRule(tuple(parents), target, ne, np.array(impulse or [0] * len(terms), np.int64),
                             np.array([c for c, _ in terms], float), de, np.array([c for c, _ in den], float))


def test_the_default_rules_as_a_fit_give_identical_frames():
    from pathlib import Path

    from mpeg4face.decoder.fdp import fat
    from mpeg4face.decoder.stream.fap_file import read_fap

    fit = fat.default_fit()
    assert len(fit.rules) == len(interpolation_rules())
    rng = np.random.default_rng(5)
    values = rng.integers(-300, 300, (200, 68)).astype(float)
    have = rng.random((200, 68)) < rng.random((200, 1))
    a, fa = FapInterpolator().fill(values, have)
    b, fb = FapInterpolator(fit=fit).fill(values, have)
    assert np.array_equal(a, b) and np.array_equal(fa, fb)
    # the general evaluator (every rule over an explicit D = 1) agrees too
    general = dataclasses_replace_rules(fit, lambda r: _rule(r.parents, r.target, [(r.numerator_coefs[0], [1])],
                                                                den=[(1.0, [0])]))
    c, fc = FapInterpolator(fit=general).fill(values, have)
    assert np.allclose(a, c, rtol=0, atol=1e-9) and np.array_equal(fa, fc)
    for path in sorted((Path(__file__).parents[1] / "samples").glob("*.fap")):
        seq = read_fap(path)
        assert np.array_equal(resolve_sequence(seq), resolve_sequence(seq, fit=fit)), path
    # after a text round trip as well
    from mpeg4face.decoder.fdp.vrml import parse_nodes, tokenize

    node = parse_nodes(tokenize(fat.format_fit(fit), "fit.wrl"), "fit.wrl")[0]
    again = fat.read_fit(node, "fit.wrl")
    d, _ = FapInterpolator(fit=again).fill(values, have)
    assert np.array_equal(a, d)


def dataclasses_replace_rules(fit, fn):
    import dataclasses

    return dataclasses.replace(fit, rules=tuple(fn(r) for r in fit.rules))


def test_a_fit_with_another_rule_changes_exactly_the_fap_it_names():
    r_pupil, l_pupil = tables.fap("dilate_r_pupil").number, tables.fap("dilate_l_pupil").number
    fit = _fit_with((l_pupil, _rule((r_pupil,), l_pupil, [(2.0, [1]), (0.01, [2])])))
    frames = [{"dilate_r_pupil": 40 + 5 * i, "stretch_r_cornerlip": 30 * i, "open_jaw": 100 + 20 * i,
               "raise_l_i_eyebrow": 50} for i in range(10)]
    seq = _stream(frames)
    a = resolve_sequence(seq)
    b = resolve_sequence(seq, fit=fit)
    changed = np.flatnonzero(np.any(a != b, axis=0))
    assert changed.tolist() == [l_pupil - 1]
    x = np.array([f["dilate_r_pupil"] for f in frames], float)
    assert np.allclose(b[:, l_pupil - 1], 2 * x + 0.01 * x ** 2, rtol=1e-6)


def test_a_fit_replaces_the_built_in_rules_and_evaluates_rational_polynomials_with_impulses():
    from mpeg4face.decoder.fdp.fat import InterpolationTable

    jaw, mid, corner = (tables.fap(n).number for n in ("open_jaw", "raise_b_midlip", "stretch_l_cornerlip"))
    squeeze = tables.fap("squeeze_l_eyebrow").number
    # node 0 = {open_jaw, stretch_l_cornerlip}; node 1 = {raise_b_midlip}; node 2 = {squeeze_l_eyebrow}
    # raise_b_midlip = (-jaw + 3 [only where the corner is 0]) / (1 + corner^2 / 100)
    r1 = _rule((jaw, corner), mid, [(-1.0, [1, 0]), (3.0, [0, 0])], den=[(1.0, [0, 0]), (0.01, [0, 2])],
               impulse=[0, 2])
    # then a chain: squeeze_l_eyebrow = 0.5 * raise_b_midlip
    r2 = _rule((mid,), squeeze, [(0.5, [1])])
    fit = InterpolationTable(((jaw, corner), (mid,), (squeeze,)), ((0, 1), (1, 2)), (r1, r2))
    seq = _stream([{"open_jaw": 200, "stretch_l_cornerlip": 0}, {"open_jaw": 200, "stretch_l_cornerlip": 10},
                   {"open_jaw": 200}])
    r = resolve_sequence(seq, fit=fit)
    assert r[0, mid - 1] == pytest.approx(-197) and r[0, squeeze - 1] == pytest.approx(-98.5)
    assert r[1, mid - 1] == pytest.approx(-200 / 2)
    # the built-in rules are off: no right corner, no lower-lip midpoints
    assert r[0, tables.fap("stretch_r_cornerlip").number - 1] == 0
    assert r[0, tables.fap("raise_b_lip_lm").number - 1] == 0
    # a parent node that is not wholly available derives nothing
    only_jaw = resolve_sequence(_stream([{"open_jaw": 200}]), fit=fit)[0]
    assert only_jaw[mid - 1] == 0
    # a zero denominator or an overflow gives 0, never NaN
    bad = InterpolationTable(((jaw,), (mid,)), ((0, 1),),
                             (_rule((jaw,), mid, [(1.0, [15])], den=[(1.0, [1])]),))
    out = resolve_sequence(_stream([{"open_jaw": 0}, {"open_jaw": 1e9}]), fit=bad)
    assert np.isfinite(out).all() and out[0, mid - 1] == 0


def test_an_fdp_with_a_fit_interpolates_by_it(tmp_path):
    from mpeg4face.decoder.fdp import fat

    r_brow, l_brow = tables.fap("raise_r_i_eyebrow").number, tables.fap("raise_l_i_eyebrow").number
    fit = _fit_with((l_brow, _rule((r_brow,), l_brow, [(-1.0, [1])])))
    fdp = tmp_path / "fit.wrl"
    rig = generic_rig()
    fps = rig.head.feature_point_positions()
    points = ", ".join(" ".join(f"{c:.6f}" for c in fps[k]) for k in tables.feature_point_labels())
    fdp.write_text("#VRML V2.0 utf8\nFace {\n fdp FDP { featurePointsCoord Coordinate { point [ " + points
                   + " ] } }\n fit " + fat.format_fit(fit) + "\n}\n")
    stream = tmp_path / "brow.fap"
    write_fap(stream, _stream([{"raise_r_i_eyebrow": 300}]))
    a, b = tmp_path / "a.obj", tmp_path / "b.obj"
    assert run_cli("export", "--fap", str(stream), "--out", str(a)).returncode == 0
    r = run_cli("export", "--fap", str(stream), "--out", str(b), "--fdp", str(fdp))
    assert r.returncode == 0, r.stderr
    assert "Face Interpolation Table" in r.stderr
    va = np.array([l.split()[1:4] for l in a.read_text().splitlines() if l.startswith("v ")], float)
    vb = np.array([l.split()[1:4] for l in b.read_text().splitlines() if l.startswith("v ")], float)
    fp_a = rig.head.feature_points.as_dict(va[:rig.head.n_vertices])
    fp_b = rig.head.feature_points.as_dict(vb[:rig.head.n_vertices])
    # the left inner brow (4.1) went up by default, and down by this FIT; the right one alike
    assert fp_a["4.1"][1] > rig.head.feature_points.as_dict(rig.head.positions)["4.1"][1] > fp_b["4.1"][1]
    assert np.allclose(fp_a["4.2"], fp_b["4.2"], atol=0.02 * rig.fapu.unit("ES") * 1024)
