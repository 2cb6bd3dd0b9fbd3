"""Visemes and expressions (FAPs 1 and 2): tables, blending, combination with low-level
FAPs, viseme_def / expression_def / init_face, and the shapes they give the head."""
import numpy as np
import pytest
from mpeg4face.decoder.face import tables
from mpeg4face.decoder.face.rig import fap_vector, generic_rig
from mpeg4face.decoder.stream.fap_file import FapSequence, format_fap, parse_fap
from mpeg4face.decoder.stream.high_level import (
    VISEME_FAPS,
    HighLevelDecoder,
    expression_table,
    expression_values,
    resolve_sequence,
    viseme_table,
    viseme_values,
)


@pytest.fixture(scope="module")
def rig():
    return generic_rig()


def _fp(rig, values):
    return rig.head.feature_points.as_dict(rig.pose(values).positions)


def _mm(rig, d):
    return d * 100.0           # model units are decimetres


def test_tables_have_every_viseme_and_expression():
    V, E = viseme_table(), expression_table()
    assert V.shape == (15, 68) and E.shape == (7, 68)
    assert not V[0].any() and not E[0].any()                  # none / neutral
    assert all(V[k].any() for k in range(1, 15)) and all(E[k].any() for k in range(1, 7))
    assert not V[:, :2].any() and not E[:, :2].any()           # only low-level FAPs
    assert tables.fap("open_jaw").number in VISEME_FAPS


def test_viseme_blend_arithmetic():
    V = viseme_table()
    aa, ou = tables.viseme("aa").number, tables.viseme("ou").number
    assert np.allclose(viseme_values(aa, ou, 63), V[aa])
    assert np.allclose(viseme_values(aa, ou, 0), V[ou])
    for b in (1, 21, 40, 62):
        assert np.allclose(viseme_values(aa, ou, b), V[aa] * b / 63 + V[ou] * (1 - b / 63))
    assert np.allclose(viseme_values(aa, 0, 21), V[aa] / 3)     # select2 = none fades in


def test_expression_intensities_scale_linearly_and_add():
    E = expression_table()
    joy, surprise = tables.expression("joy").number, tables.expression("surprise").number
    assert np.allclose(expression_values(joy, 63), E[joy])
    assert np.allclose(expression_values(joy, 21), E[joy] / 3)
    assert np.allclose(expression_values(joy, 42, surprise, 21), E[joy] * 42 / 63 + E[surprise] / 3)
    assert not expression_values(joy, 0).any()


def test_pp_closes_the_lips_and_aa_opens_the_jaw(rig):
    neutral = _fp(rig, np.zeros(68))
    pp = _fp(rig, viseme_values(tables.viseme("PP").number))
    aa = _fp(rig, viseme_values(tables.viseme("aa").number))
    gap = lambda f: _mm(rig, f["2.2"][1] - f["2.3"][1])  # noqa: E731
    assert abs(gap(pp) - gap(neutral)) < 0.2                  # inner lips meet
    assert gap(aa) > 10.0                                     # the mouth is open
    assert _mm(rig, neutral["2.1"][1] - aa["2.1"][1]) > 10.0  # the chin drops
    assert _mm(rig, neutral["2.1"][1] - pp["2.1"][1]) < 3.0


@pytest.mark.parametrize("name, check", [
    ("FF", "lower lip back"), ("ou", "rounded"), ("ih", "spread"), ("TH", "tongue out"), ("oh", "rounded open"),
])
def test_visemes_make_their_mouth_shapes(rig, name, check):
    n = _fp(rig, np.zeros(68))
    f = _fp(rig, viseme_values(tables.viseme(name).number))
    width = lambda p: _mm(rig, p["8.3"][0] - p["8.4"][0])  # noqa: E731   8.3 is the left corner (+x)
    opening = _mm(rig, f["2.2"][1] - f["2.3"][1])
    width_change = width(f) - width(n)
    if check == "lower lip back":
        assert _mm(rig, f["2.3"][2] - n["2.3"][2]) < -3.0     # tucked under the upper teeth
        assert opening < 7.0
    elif check == "rounded":
        assert width_change < -12.0 and _mm(rig, f["8.2"][2] - n["8.2"][2]) > 3.0
    elif check == "spread":
        assert width_change > 6.0
    elif check == "tongue out":
        assert f["6.1"][2] > n["9.10"][2]                     # the tip passes the upper incisors
    elif check == "rounded open":
        assert width_change < -6.0 and opening > 8.0


def test_expressions_move_their_feature_points(rig):
    n = _fp(rig, np.zeros(68))
    e = {x.name: _fp(rig, expression_values(x.number, 63)) for x in tables.expressions()[1:]}
    up = lambda f, k: _mm(rig, f[k][1] - n[k][1])  # noqa: E731
    assert up(e["joy"], "8.3") > 4 and up(e["joy"], "8.4") > 4            # corners up
    assert up(e["sadness"], "4.1") > 4 and up(e["sadness"], "8.3") < -2   # inner brows up, corners down
    assert up(e["anger"], "4.1") < -4                                      # brows down
    assert e["anger"]["4.1"][0] < n["4.1"][0] and e["anger"]["4.2"][0] > n["4.2"][0]   # and together
    assert up(e["fear"], "4.1") > 4 and up(e["fear"], "3.1") > 1           # brows up, eyes wide
    assert up(e["disgust"], "8.10") > 2                                    # upper lip raised
    assert up(e["surprise"], "4.3") > 5 and up(e["surprise"], "2.1") < -8  # brows up, jaw open
    assert up(e["disgust"], "8.10") > up(e["disgust"], "8.9") + 1          # asymmetric (more on the left)


def _seq(frames):
    """frames: list of dicts with optional 'vis' (4), 'exp' (6) and 'low' {fap: value}."""
    n = len(frames)
    seq = FapSequence.empty(25.0, "t", n)
    for i, fr in enumerate(frames):
        if "vis" in fr:
            seq.masks[i, 0] = True
            seq.visemes[i] = fr["vis"]
            seq.values[i, 0] = fr["vis"][2]
        if "exp" in fr:
            seq.masks[i, 1] = True
            seq.expressions[i] = fr["exp"]
            seq.values[i, 1] = fr["exp"][1]
        for k, v in fr.get("low", {}).items():
            f = tables.fap(k).number
            seq.masks[i, f - 1] = True
            seq.values[i, f - 1] = v
    return seq


def test_sequence_resolution_holds_fap1_and_fap2():
    aa = tables.viseme("aa").number
    seq = _seq([{"vis": (aa, 0, 63, 0), "exp": (1, 63, 0, 0, 0, 0)}, {}, {"vis": (0, 0, 63, 0)}])
    r = resolve_sequence(seq, interpolate=False)
    joy = expression_table()[1]
    assert np.allclose(r[0], viseme_table()[aa] + joy, atol=1e-3)
    assert np.allclose(r[1], r[0])                            # held
    assert np.allclose(r[2], joy, atol=1e-3)                  # viseme gone, expression held


def test_low_level_faps_take_precedence_over_the_viseme_and_expressions_add():
    aa = tables.viseme("aa").number
    seq = _seq([{"vis": (aa, 0, 63, 0), "exp": (1, 63, 0, 0, 0, 0), "low": {"open_jaw": 100}}])
    r = resolve_sequence(seq, interpolate=False)[0]
    V, joy = viseme_table()[aa], expression_table()[1]
    k = tables.fap("open_jaw").number - 1
    assert r[k] == pytest.approx(100 + joy[k])                # explicit jaw, plus the expression
    other = tables.fap("raise_b_midlip").number - 1
    assert r[other] == pytest.approx(V[other] + joy[other])   # the rest of the mouth from the viseme


def test_viseme_def_and_expression_def_store_new_definitions():
    pp = tables.viseme("PP").number
    seq = _seq([
        {"vis": (pp, 0, 63, 1), "low": {"open_jaw": 200, "raise_b_midlip": -150}},   # redefine PP
        {"low": {"open_jaw": 0, "raise_b_midlip": 0}},
        {"vis": (pp, 0, 63, 0)},
        {"exp": (2, 21, 0, 0, 0, 1), "low": {"raise_l_i_eyebrow": 50}},             # sadness at 21/63
        {"low": {"raise_l_i_eyebrow": 0}, "exp": (2, 63, 0, 0, 0, 0)},
    ])
    r = resolve_sequence(seq, interpolate=False)
    jaw, lip = tables.fap("open_jaw").number - 1, tables.fap("raise_b_midlip").number - 1
    assert r[2][jaw] == pytest.approx(200) and r[2][lip] == pytest.approx(-150)
    assert r[2][tables.fap("lower_t_midlip").number - 1] == 0          # not sent in the def frame -> 0
    brow = tables.fap("raise_l_i_eyebrow").number - 1
    assert r[4][brow] == pytest.approx(150)                            # 50 at 21/63 -> 150 at 63/63
    assert r[4][tables.fap("raise_r_i_eyebrow").number - 1] == 0
    # the definition frames show the definition once: not as low-level values on top
    assert r[0][jaw] == pytest.approx(200) and r[0][lip] == pytest.approx(-150)
    assert r[3][brow] == pytest.approx(50)
    # and the defining FAPs are not held afterwards (the expression is, with its fields)
    seq = _seq([{"exp": (2, 21, 0, 0, 0, 1), "low": {"raise_l_i_eyebrow": 50}}, {}, {"exp": (0, 0, 0, 0, 0, 0)}])
    r = resolve_sequence(seq, interpolate=False)
    assert [round(float(x), 3) for x in r[:, brow]] == [50, 50, 0]
    seq = _seq([{"vis": (pp, 0, 63, 1), "low": {"open_jaw": 200}}, {"vis": (0, 0, 63, 0)}])
    assert resolve_sequence(seq, interpolate=False)[1][jaw] == 0       # silence, not a held jaw


def test_init_face_makes_the_expression_part_of_the_neutral_face():
    seq = _seq([{"exp": (1, 63, 0, 0, 1, 0)}, {}, {"exp": (6, 63, 0, 0, 0, 0)}, {"exp": (0, 0, 0, 0, 1, 0)}])
    r = resolve_sequence(seq, interpolate=False)
    joy, surprise = expression_table()[1], expression_table()[6]
    assert np.allclose(r[0], joy) and np.allclose(r[1], joy)          # not added twice while held
    assert np.allclose(r[2], joy + surprise)                           # a new expression on the new neutral
    assert np.allclose(r[3], 0)                                        # reset


def test_out_of_range_selections_mean_none():
    assert not viseme_values(99, -3, 63).any()
    assert not expression_values(42, 63).any()


def test_streaming_decoder_matches_the_sequence_resolution():
    aa, ou = tables.viseme("aa").number, tables.viseme("ou").number
    frames = [{"vis": (aa, ou, b, 0), "low": {"stretch_l_cornerlip": b}} for b in range(0, 64, 9)]
    seq = _seq(frames)
    dec = HighLevelDecoder()
    streamed = np.array([dec.frame(seq.values[i], seq.masks[i], seq.visemes[i], seq.expressions[i])
                         for i in range(len(seq))])
    assert np.allclose(streamed, resolve_sequence(seq), atol=1e-4)


def test_a_fap_file_with_visemes_round_trips_and_plays():
    aa = tables.viseme("aa").number
    seq = _seq([{"vis": (aa, 0, 63, 0), "exp": (1, 40, 6, 10, 0, 0)}, {"vis": (aa, 1, 30, 0)}])
    back = parse_fap(format_fap(seq))
    assert np.array_equal(back.visemes, seq.visemes) and np.array_equal(back.expressions, seq.expressions)
    assert np.allclose(resolve_sequence(back), resolve_sequence(seq))
    assert np.abs(resolve_sequence(back)[0]).max() > 100


def test_resolution_is_fast_enough_for_long_streams():
    """Not a timing test: the per-frame path must stay vectorised enough for 10 minutes."""
    aa = tables.viseme("aa").number
    seq = _seq([{"vis": (aa, 0, i % 64, 0)} for i in range(15000)])
    r = resolve_sequence(seq)
    assert r.shape == (15000, 68) and np.isfinite(r).all()


def test_fap_vector_of_a_viseme_is_finite_on_the_rig(rig):
    for k in range(15):
        assert np.isfinite(rig.pose(viseme_values(k)).positions).all()
    assert np.isfinite(rig.pose(fap_vector({})).positions).all()


def test_a_decoder_retargeted_to_another_face_keeps_the_stream_and_restores_the_built_in_tables():
    from mpeg4face.decoder.stream.high_level import HighLevelDecoder, viseme_table

    dec = HighLevelDecoder(True, tabled=((1, 3),))
    assert not dec.visemes[3].any()                       # the substitute face's own table plays viseme 3
    mask = np.zeros(68, bool)
    mask[2] = True
    v = np.zeros(68)
    v[2] = 300
    dec.frame(v, mask)
    dec.retarget(())
    assert np.array_equal(dec.visemes[3], viseme_table()[3])
    assert dec.frame(np.zeros(68), np.zeros(68, bool))[2] == 300      # open_jaw still held
