"""All 84 MPEG-4 feature points on the generic head, where the standard says they are."""
import numpy as np
import pytest
from mpeg4face.decoder.face import mesh as M
from mpeg4face.decoder.face import tables


def y(fp, k):
    return fp[k][1]


def test_all_84_present_and_finite(fp):
    assert list(fp) == list(tables.feature_point_labels())
    assert all(np.all(np.isfinite(v)) for v in fp.values())


def test_pairs_mirror_and_midline_points_lie_on_the_plane(fp):
    for label, p in fp.items():
        m = tables.mirror_label(label)
        assert np.allclose(fp[m], p * (-1, 1, 1), atol=2e-4), (label, m)
        side = tables.feature_point(label).side
        if side == "mid":
            assert abs(p[0]) < 1e-4, label
        else:
            assert (p[0] > 0) == (side == "left"), label


def test_points_lie_on_their_parts(head):
    fps = head.feature_points
    for i, label in enumerate(fps.labels):
        part = fps.parts[i]
        used = fps.vertices[i][fps.weights[i] != 0]
        if part is None:
            assert len(used) == 0
            continue
        a, b = head.part_ranges[part]
        assert np.all((used >= a) & (used < b)), label
    part = dict(zip(fps.labels, fps.parts))
    assert part["3.5"] == "eye_l" and part["3.6"] == "eye_r"
    assert {part[k] for k in ("9.8", "9.10")} == {"teeth_upper"}
    assert {part[k] for k in ("9.9", "9.11")} == {"teeth_lower"}
    assert {part[k] for k in ("6.1", "6.2", "6.3", "6.4")} == {"tongue"}
    assert part["7.1"] is None


def test_surface_points_are_on_the_surface(head, fp):
    """Points are vertices, points on a mesh edge, or points inside a mesh triangle."""
    tri = {tuple(sorted(t)) for t in head.triangles.tolist()}
    edges = {tuple(e) for e in M.edges_of(head.triangles).tolist()}
    fps = head.feature_points
    for i, label in enumerate(fps.labels):
        used = tuple(sorted(fps.vertices[i][fps.weights[i] != 0].tolist()))
        if len(used) == 3:
            assert used in tri, label
        elif len(used) == 2 and label not in ("9.8", "9.9", "9.10", "9.11"):
            assert used in edges, label
        assert np.all(fps.weights[i] >= -1e-9), label
    # teeth points sit between the two central incisors, on the midline
    for k in ("9.8", "9.9", "9.10", "9.11"):
        assert abs(fp[k][0]) < 1e-6
        i = fps.index(k)
        a, b = fps.vertices[i][:2]
        assert np.allclose(head.positions[a], head.positions[b] * (-1, 1, 1), atol=2e-4)


def _inside_closed(points, positions, triangles):
    """Ray-parity test against a closed surface."""
    out = []
    for p in points:
        hits = 0
        origin = np.asarray(p, float)
        for _ in range(40):
            t, k, _ = M.ray_hits(positions, triangles, origin[None], (0.0, 1.0, 0.0))
            if k[0] < 0:
                break
            hits += 1
            origin = origin + (t[0] + 1e-7) * np.array([0.0, 1.0, 0.0])
        out.append(hits % 2 == 1)
    return out


def test_top_of_spine_is_inside_the_neck_below_the_ears(head, fp):
    skin = head.part_triangles("skin")
    assert _inside_closed([fp["7.1"]], head.positions, skin) == [True]
    assert y(fp, "7.1") < y(fp, "10.5") and y(fp, "7.1") > y(fp, "2.1")
    assert fp["11.6"][2] < fp["7.1"][2] < fp["9.3"][2]


def test_vertical_order_of_the_mouth(fp):
    assert y(fp, "9.15") > y(fp, "8.1") > y(fp, "2.2") >= y(fp, "2.3") > y(fp, "8.2") > y(fp, "2.10") > y(fp, "2.1")
    # Cupid's bow: the two high points rise above the middle of the upper lip
    assert y(fp, "8.9") > y(fp, "8.1") and y(fp, "8.10") > y(fp, "8.1")
    assert y(fp, "8.5") > y(fp, "8.3") and y(fp, "8.7") < y(fp, "8.3")


def test_inner_lip_points_lie_inside_the_outer_contour(fp):
    assert 0 < fp["2.4"][0] < fp["8.3"][0]
    assert fp["8.4"][0] < fp["2.5"][0] < 0
    assert y(fp, "2.6") < y(fp, "8.5") and y(fp, "2.8") > y(fp, "8.7")


def test_midpoint_rules_of_the_standard(fp):
    for mid, a, b in (("2.6", "2.2", "2.4"), ("2.8", "2.3", "2.4"), ("8.5", "8.1", "8.3"), ("8.7", "8.2", "8.3"),
                      ("3.1", "3.7", "3.11"), ("3.3", "3.7", "3.11")):
        assert fp[mid][0] == pytest.approx((fp[a][0] + fp[b][0]) / 2, abs=1e-4), mid


def test_eyes(fp):
    for up, pupil, down, outer_up, outer_down in (("3.1", "3.5", "3.3", "3.13", "3.9"), ("3.2", "3.6", "3.4", "3.14", "3.10")):
        assert y(fp, outer_up) > y(fp, up) > y(fp, pupil) > y(fp, down) > y(fp, outer_down)
    # left eye: 3.7 is its left (outer) corner, 3.11 its right (inner) corner
    assert fp["3.7"][0] > fp["3.5"][0] > fp["3.11"][0] > 0
    assert fp["3.12"][0] < fp["3.6"][0] < fp["3.8"][0] < 0
    assert abs(y(fp, "3.5") - y(fp, "3.6")) < 1e-6


def test_eyebrows_above_the_eyes_and_hairline_above_the_brows(fp):
    brows = ["4.1", "4.2", "4.3", "4.4", "4.5", "4.6"]
    assert min(y(fp, b) for b in brows) > max(y(fp, e) for e in ("3.13", "3.14", "3.1", "3.2"))
    assert y(fp, "4.3") > y(fp, "4.1") and y(fp, "4.3") > y(fp, "4.5")
    assert fp["4.5"][0] > fp["4.3"][0] > fp["4.1"][0] > 0
    assert min(y(fp, h) for h in ("11.1", "11.2", "11.3")) > max(y(fp, b) for b in brows)
    assert y(fp, "11.4") == max(v[1] for k, v in fp.items() if k != "11.5")
    assert y(fp, "11.5") > y(fp, "11.4")
    assert fp["11.3"][0] > fp["4.3"][0] and fp["11.2"][0] < fp["4.4"][0]
    assert abs(y(fp, "11.6") - y(fp, "3.5")) < 1e-4
    assert fp["11.6"][2] == min(v[2] for v in fp.values())


def test_nose(fp):
    assert fp["9.3"][2] == max(v[2] for v in fp.values())      # the nose tip sticks out most
    assert y(fp, "9.15") < y(fp, "9.3") < y(fp, "9.12") < y(fp, "9.7")
    assert y(fp, "9.12") == pytest.approx((y(fp, "9.6") + y(fp, "9.3")) / 2, abs=1e-4)
    assert fp["9.1"][0] > fp["9.5"][0] > 0 and fp["9.13"][0] > 0
    assert y(fp, "9.5") < y(fp, "9.1")


def test_cheeks_chin_jaw_and_ears(fp):
    assert y(fp, "5.3") > y(fp, "9.15") and y(fp, "5.3") < y(fp, "9.12")
    assert fp["3.5"][0] < fp["5.3"][0] < fp["3.7"][0]
    assert y(fp, "5.1") == pytest.approx(y(fp, "8.3"), abs=0.02)
    assert fp["8.7"][0] < fp["2.11"][0] < fp["8.3"][0]
    assert y(fp, "2.11") < y(fp, "2.10")
    assert fp["2.13"][0] > fp["5.1"][0] * 0.8 and fp["2.13"][2] < fp["5.1"][2]
    assert y(fp, "10.1") > y(fp, "10.9") > y(fp, "10.3") > y(fp, "10.7") > y(fp, "10.5")
    assert fp["10.3"][2] < fp["10.9"][2] and fp["10.3"][2] < fp["10.7"][2]
    assert y(fp, "10.3") == pytest.approx((y(fp, "10.1") + y(fp, "10.5")) / 2, abs=0.03)


def test_tongue(fp):
    assert fp["6.1"][2] > fp["6.2"][2]
    assert fp["6.3"][2] == pytest.approx(fp["6.2"][2], abs=1e-4)
    assert fp["6.3"][0] > 0.1
