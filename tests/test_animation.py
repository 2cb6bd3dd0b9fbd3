"""FAP compliance and anatomy on the generic head."""
import math

import numpy as np
import pytest
from mpeg4face.decoder.face import tables
from mpeg4face.decoder.face.mesh import ray_hits
from mpeg4face.decoder.face.rig import LIP_SPREAD, FaceRig, fap_vector, generic_rig

JAW_CARRIED = {"2.1", "2.10", "2.11", "2.12", "2.13", "2.14", "6.1", "6.2", "6.3", "6.4", "9.9", "9.11"}
TONGUE = {"6.1", "6.2", "6.3", "6.4"}
CUPIDS_BOW = {"8.9", "8.10"}
UPPER_OUTER_LIP = {51, 55, 56}
LID_COUPLING = {19: {"3.1", "3.13"}, 20: {"3.2", "3.14"}, 21: {"3.3", "3.9"}, 22: {"3.4", "3.10"}}


@pytest.fixture(scope="module")
def rig():
    return generic_rig()


def _moderate(f):
    if f.number in (48, 49, 50):
        return 20000               # 0.2 rad
    if f.is_rotation:
        return 20000
    if f.number in (19, 20, 21, 22):
        return 400                 # 0.39 IRISD0
    return 200


def _rot(axis, angle):
    c, s = math.cos(angle), math.sin(angle)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@pytest.mark.parametrize("number", range(3, 69))
def test_every_low_level_fap_moves_its_feature_point_as_the_standard_says(rig, number):
    f = tables.fap(number)
    head = rig.head
    fp0 = head.feature_point_positions()
    value = _moderate(f)
    pose = rig.pose(fap_vector({number: value}))
    fp = head.feature_points.as_dict(pose.positions)
    label = f.feature_points[0]
    moved = {k for k in fp if np.linalg.norm(fp[k] - fp0[k]) > 1e-5}
    if f.is_rotation:
        angle = value * 1e-5
        if number in (23, 24, 25, 26):
            side = 0 if number in (23, 25) else 1
            centre = head.eye_centres[side]
            R = _rot("y" if number in (23, 24) else "x", angle)
            allowed = {label}
        elif number == 47:
            centre = np.array([0.0, fp0["6.3"][1], fp0["6.3"][2]])
            R = _rot("z", angle)
            assert np.allclose(fp["6.4"], _rot("z", -angle) @ (fp0["6.4"] - centre) + centre, atol=2e-4)
            allowed = TONGUE
        else:
            centre = fp0["7.1"]
            R = _rot({48: "x", 49: "y", 50: "z"}[number], angle)
            for k in fp:    # the whole head turns about 7.1
                assert np.allclose(fp[k], R @ (fp0[k] - centre) + centre, atol=2e-5), k
            return
        expect = R @ (fp0[label] - centre) + centre
        assert np.allclose(fp[label], expect, atol=2e-4 * np.linalg.norm(fp0[label] - centre) + 1e-6)
    elif number in (29, 30):
        scale = pose.pupil_scale[0 if number == 29 else 1]
        assert scale == pytest.approx(1 + 3 * value / 1024, rel=1e-6)
        assert not moved
        return
    else:
        a = value * rig.fapu.unit(f.fapu)
        d = fp[label] - fp0[label]
        direction = np.asarray(f.direction_vector)
        along = d @ direction
        assert along == pytest.approx(a, rel=0.03), (label, d, a)
        off = np.linalg.norm(d - along * direction)
        if number in LID_COUPLING:
            # the lid slides over the eyeball: a forward component, never into the eye
            assert off < 0.6 * a
            allowed = LID_COUPLING[number]
        else:
            assert off < 0.03 * a
            allowed = {label}
            if number in (3, 14, 15):
                allowed = JAW_CARRIED
            elif f.group == 6:
                allowed = TONGUE
            elif number in UPPER_OUTER_LIP:
                allowed = {label} | CUPIDS_BOW
            elif number in LIP_SPREAD:
                # the middle of the lip protrudes as a body / a corner carries its side's
                # lip midpoints: those points move by their weight
                allowed = set(LIP_SPREAD[number]) | CUPIDS_BOW
                for k, w in LIP_SPREAD[number].items():
                    assert np.allclose(fp[k] - fp0[k], w * a * direction, atol=0.03 * abs(a)), k
    # everything else stays still (Cupid's bow may follow by under 3 % of the motion)
    scale = abs(value * (rig.fapu.unit(f.fapu) if not f.is_rotation else 1e-5 * 0.2))
    for k in moved - allowed:
        assert k in CUPIDS_BOW and np.linalg.norm(fp[k] - fp0[k]) < 0.03 * scale, (number, k)


def test_open_jaw_keeps_the_upper_lip_and_carries_the_lower_teeth(rig):
    head = rig.head
    p0 = head.positions
    fp0 = head.feature_point_positions()
    pose = rig.pose(fap_vector({"open_jaw": 400}))
    fp = head.feature_points.as_dict(pose.positions)
    for k in ("2.2", "8.1", "9.15", "9.10", "9.8"):
        assert np.allclose(fp[k], fp0[k], atol=1e-6), k
    a = 400 * rig.fapu.MNS
    assert fp["2.1"][1] == pytest.approx(fp0["2.1"][1] - a, rel=1e-4)
    assert fp["9.11"][1] < fp0["9.11"][1] - 0.5 * a
    # the lower teeth move rigidly
    lt = head.part("teeth_lower")
    idx = np.random.default_rng(0).choice(np.arange(lt.start, lt.stop), 60, replace=False)
    d0 = np.linalg.norm(p0[idx, None] - p0[None, idx], axis=2)
    d1 = np.linalg.norm(pose.positions[idx, None] - pose.positions[None, idx], axis=2)
    assert np.allclose(d0, d1, atol=1e-5)
    # the upper teeth do not move at all
    ut = head.part("teeth_upper")
    assert np.allclose(pose.positions[ut], p0[ut], atol=1e-6)
    # the mouth did not open by itself: the lips still touch
    assert head.lips_sealed(pose.positions, tolerance=1e-4)


def test_closing_eyelids_meet(rig):
    head = rig.head
    irisd0 = rig.fapu.IRISD0
    for values in ({19: 1024, 20: 1024}, {19: 512, 21: 512, 20: 512, 22: 512}, {19: 700, 21: 324}):
        fp = head.feature_points.as_dict(rig.pose(fap_vector(values)).positions)
        assert abs(fp["3.1"][1] - fp["3.3"][1]) < 0.05 * irisd0, values
    # pushing further only makes them overlap a little, never cross
    fp = head.feature_points.as_dict(rig.pose(fap_vector({19: 1080, 21: 600})).positions)
    assert fp["3.1"][1] > fp["3.3"][1] - 0.06 * irisd0


def test_eyelids_never_enter_the_eyeball(rig):
    head = rig.head
    c = head.eye_centres[0]
    eye = head.part_triangles("eye_l")
    r0 = np.linalg.norm(head.positions[rig._lid_v] - c, axis=1)
    lids = rig._lid_v[(r0 >= head.eye_radius) & (rig._lid_centre[:, 0] > 0)]
    for values in ({19: 300, 21: 200}, {19: 1024}, {19: 512, 21: 512}, {19: -300}):
        pos = rig.pose(fap_vector(values)).positions.astype(float)
        q = pos[lids] - c
        r = np.linalg.norm(q, axis=1)
        assert r.min() >= head.eye_radius
        # along the ray from the eye centre, the lid lies outside the eye's surface
        front = lids[q[:, 2] > 0.05]
        for v in front[:: max(1, len(front) // 40)]:
            d = pos[v] - c
            t, k, _ = ray_hits(pos, eye, [c], d)
            if k[0] >= 0:
                assert t[0] <= np.linalg.norm(d) + 1e-6, (values, v)


def test_head_rotation_carries_eyes_teeth_and_tongue(rig):
    head = rig.head
    p0 = head.positions
    pose = rig.pose(fap_vector({"head_yaw": 30000}))
    R = _rot("y", 0.3)
    c = head.feature_point_positions()["7.1"]
    for part in ("eye_l", "eye_r", "teeth_upper", "teeth_lower", "tongue"):
        sl = head.part(part)
        assert np.allclose(pose.positions[sl], (p0[sl] - c) @ R.T + c, atol=2e-5), part
    # the neck blends to the fixed cut
    low = np.flatnonzero(p0[head.part("skin"), 1] < 5.92)
    assert np.allclose(pose.positions[low], p0[low], atol=1e-5)


def test_eyeballs_turn_about_their_centres(rig):
    head = rig.head
    p0 = head.positions
    pose = rig.pose(fap_vector({23: 30000, 26: -20000}))
    for k, part, R in ((0, "eye_l", _rot("y", 0.3)), (1, "eye_r", _rot("x", -0.2))):
        sl = head.part(part)
        c = head.eye_centres[k]
        assert np.allclose(pose.positions[sl], (p0[sl] - c) @ R.T + c, atol=2e-5)


def test_unidirectional_faps_ignore_negative_values(rig):
    neutral = rig.pose(np.zeros(68)).positions
    assert np.allclose(neutral, rig.head.positions, atol=1e-6)
    for f in (3, 14, 41, 42, 47):
        assert np.allclose(rig.pose(fap_vector({f: -500})).positions, neutral, atol=1e-7), f


def test_absurd_values_are_clamped_and_the_mesh_stays_sane(rig):
    big = rig.pose(fap_vector({"open_jaw": 10**9})).positions
    top = rig.pose(fap_vector({"open_jaw": tables.fap(3).intra_range[1]})).positions
    assert np.array_equal(big, top)
    rng = np.random.default_rng(7)
    for _ in range(5):
        v = rng.uniform(-1e7, 1e7, 68)
        p = rig.pose(v).positions
        assert np.all(np.isfinite(p))
        assert np.abs(p - rig.head.positions).max() < 3.0     # within the head's own size
    p = rig.pose(np.full(68, np.nan)).positions
    assert np.allclose(p, rig.head.positions, atol=1e-6)


def test_lips_move_independently(rig):
    head = rig.head
    fp0 = head.feature_point_positions()
    upper = ["2.2", "2.6", "2.7", "8.1", "8.5", "8.6"]
    lower = ["2.3", "2.8", "2.9", "8.2", "8.7", "8.8"]
    pose = rig.pose(fap_vector({5: -400, 10: -400, 11: -400, 52: -400, 57: -400, 58: -400}))
    fp = head.feature_points.as_dict(pose.positions)
    for k in upper:
        assert np.allclose(fp[k], fp0[k], atol=1e-6), k
    for k in lower:
        assert fp[k][1] < fp0[k][1] - 0.9 * 400 * rig.fapu.MNS, k
    assert not head.lips_sealed(pose.positions)
    # the upper lip surface barely follows (the lips meet only at the corners)
    ul = head.contours["lip_inner_upper"]
    moved = np.linalg.norm(pose.positions[ul] - head.positions[ul], axis=1)
    assert moved.max() < 0.1 * 400 * rig.fapu.MNS


def test_rig_rebuilds_identically(rig):
    again = FaceRig(rig.head)
    v = np.random.default_rng(1).uniform(-300, 300, 68)
    assert np.allclose(again.pose(v).positions, rig.pose(v).positions, atol=1e-6)
