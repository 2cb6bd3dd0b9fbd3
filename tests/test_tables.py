import math

import pytest
from mpeg4face.decoder.face import tables


def test_68_faps_in_order_with_unique_names():
    faps = tables.faps()
    assert [f.number for f in faps] == list(range(1, 69))
    assert len({f.name for f in faps}) == 68
    assert faps[0].name == "viseme" and faps[1].name == "expression"
    assert faps[0].is_high_level and not faps[2].is_high_level


def test_fapu_and_directions_follow_the_standard():
    units = {f.fapu for f in tables.faps()[2:]}
    assert units == {"IRISD", "ES", "ENS", "MNS", "MW", "AU"}
    assert {f.number for f in tables.faps() if f.unidirectional} == {3, 14, 41, 42, 47}
    assert tables.fap("open_jaw").fapu == "MNS" and tables.fap("open_jaw").direction_vector == (0.0, -1.0, 0.0)
    # left = the face's own left = +x
    assert tables.fap("stretch_l_cornerlip").direction_vector == (1.0, 0.0, 0.0)
    assert tables.fap("stretch_r_cornerlip").direction_vector == (-1.0, 0.0, 0.0)
    assert tables.fap("thrust_jaw").direction_vector == (0.0, 0.0, 1.0)
    for f in tables.faps():
        if f.is_rotation:
            assert f.direction_vector is None
        elif f.number > 2 and f.direction in tables.DIRECTION_VECTORS:
            assert math.isclose(sum(c * c for c in f.direction_vector), 1.0)
    rotations = {f.number for f in tables.faps() if f.is_rotation}
    assert rotations == {23, 24, 25, 26, 47, 48, 49, 50}


def test_quantiser_steps_and_ranges():
    steps = [f.quant_step for f in tables.faps()]
    assert steps[2] == 4          # open_jaw
    assert steps[22:26] == [128] * 4   # eyeballs
    assert steps[46] == 512       # tongue_roll
    assert steps[47:50] == [170] * 3   # head
    jaw = tables.fap(3)
    assert jaw.intra_range_q == (-1080, 1080) and jaw.intra_range == (-4320, 4320)
    assert all(f.intra_range_q[0] < 0 < f.intra_range_q[1] for f in tables.faps()[2:])


def test_every_fap_names_known_feature_points():
    labels = set(tables.feature_point_labels())
    for f in tables.faps()[2:]:
        assert f.feature_points, f.name
        assert set(f.feature_points) <= labels, f.name


def test_alternative_spellings():
    assert tables.fap("stretch_l_corner").number == 6
    assert tables.fap("stretch_r_corner").number == 7
    assert tables.fap("lower_b_lip_lm").number == 10
    assert tables.fap("thrust_r_eyebal").number == 28
    assert tables.fap("lower_t_midlip _o").number == 51
    assert tables.fap("raise_l_cornerlib_o").number == 59
    assert tables.fap("OPEN_JAW").number == 3
    # GPAC's BIFS FAP node drops the _o suffix of the outer-lip stretch FAPs
    assert tables.fap("stretch_l_cornerlip").number == 6
    assert tables.fap("stretch_l_cornerlip", bifs=True).number == 53
    assert tables.fap("stretch_r_cornerlip", bifs=True).number == 54
    with pytest.raises(KeyError):
        tables.fap("open_mouth")
    with pytest.raises(KeyError):
        tables.fap(69)


def test_84_feature_points_in_standard_groups():
    pts = tables.feature_points()
    assert len(pts) == 84
    counts = {}
    for p in pts:
        counts[p.group] = counts.get(p.group, 0) + 1
    assert counts == {2: 14, 3: 14, 4: 6, 5: 4, 6: 4, 7: 1, 8: 10, 9: 15, 10: 10, 11: 6}
    assert tables.feature_point_labels()[0] == "2.1" and tables.feature_point_labels()[-1] == "11.6"
    assert tables.feature_point("2.1").description == "Bottom of the chin"
    assert 3 in tables.feature_point("2.1").moved_by


def test_mirror_pairs_are_an_involution_across_sides():
    for p in tables.feature_points():
        m = tables.mirror_label(p.label)
        assert tables.mirror_label(m) == p.label
        assert tables.feature_point(m).group == p.group
        if p.side == "mid":
            assert m == p.label
        else:
            assert {p.side, tables.feature_point(m).side} == {"left", "right"}
    # the eye corners: 3.7 (outer corner of the left eye) mirrors 3.12
    assert tables.mirror_label("3.7") == "3.12" and tables.mirror_label("3.11") == "3.8"
    assert "left" in tables.feature_point("3.11").description and tables.feature_point("3.11").side == "left"


def test_visemes_and_expressions():
    v = tables.visemes()
    assert [x.number for x in v] == list(range(15))
    assert tables.viseme("viseme_PP") == tables.viseme("pp") == tables.viseme(1)
    assert tables.viseme(10).name == "aa"
    e = tables.expressions()
    assert [x.name for x in e] == ["neutral", "joy", "sadness", "anger", "fear", "disgust", "surprise"]
    assert tables.expression("Joy").number == 1
    f = tables.fap12_fields()
    assert [x.field for x in f if x.fap == 1] == ["viseme_select1", "viseme_select2", "viseme_blend", "viseme_def"]
    assert [x.field for x in f if x.fap == 2][:2] == ["expression_select1", "expression_intensity1"]
