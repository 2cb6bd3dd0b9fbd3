"""The generic head: parts, closed skin, and the MPEG-4 neutral state."""
import json
from importlib import resources

import numpy as np
from mpeg4face.decoder.face import mesh as M
from mpeg4face.decoder.face.head import MATERIALS, PART_NAMES
from scipy.spatial import cKDTree


def test_parts_are_contiguous_and_triangles_stay_in_their_part(head):
    ranges = [head.part_ranges[p] for p in PART_NAMES]
    assert ranges[0][0] == 0 and ranges[-1][1] == head.n_vertices
    for (a, b), (c, d) in zip(ranges, ranges[1:]):
        assert b == c and a < b
    t = head.triangles
    assert t.min() >= 0 and t.max() < head.n_vertices
    for p in PART_NAMES:
        a, b = head.part_ranges[p]
        inside = (t >= a) & (t < b)
        assert np.all(inside.all(1) | ~inside.any(1)), f"a triangle straddles {p}"
    assert np.all(np.isfinite(head.positions))


def test_skin_is_closed_and_outward(head):
    skin = head.part_triangles("skin")
    # the neck cap has its own rim vertices (for a crisp edge): weld by position first
    _, weld = np.unique(np.round(head.positions, 5), axis=0, return_inverse=True)
    welded = weld.ravel()[skin]
    welded = welded[(welded[:, 0] != welded[:, 1]) & (welded[:, 1] != welded[:, 2]) & (welded[:, 0] != welded[:, 2])]
    assert len(M.boundary_edges(welded)) == 0, "the neck opening must be capped"
    assert len(M.boundary_edges(skin)) > 0      # and the cap really is separate
    p = head.positions
    c = p[head.part("skin")].mean(0)
    a, b, d = p[skin[:, 0]] - c, p[skin[:, 1]] - c, p[skin[:, 2]] - c
    assert np.einsum("ij,ij->i", a, np.cross(b, d)).sum() > 0


def test_mesh_is_left_right_symmetric(head):
    m = M.mirror_map(head.positions, 2e-4)
    assert (m >= 0).mean() > 0.999
    idx = np.flatnonzero(m >= 0)
    assert np.allclose(head.positions[m[idx]], head.positions[idx] * (-1, 1, 1), atol=2e-4)


def test_lips_touch(head, fp):
    # the neutral mouth is closed with the lips touching along the whole contact line
    p = head.positions
    upper, lower = p[head.lip_pairs[:, 0]], p[head.lip_pairs[:, 1]]
    assert np.max(np.abs(upper[:, 1] - lower[:, 1])) < 2e-3
    assert abs(fp["2.2"][1] - fp["2.3"][1]) < 1e-3
    assert head.lips_sealed(p)
    opened = p.copy()
    opened[head.lip_pairs[:, 1]] -= (0.0, 0.01, 0.0)
    assert not head.lips_sealed(opened)


def test_teeth_touch_and_the_lower_teeth_sit_below(head, fp):
    p = head.positions
    up, lo = p[head.part("teeth_upper")], p[head.part("teeth_lower")]
    gap = cKDTree(up).query(lo)[0].min()
    assert gap < 1e-3
    assert fp["9.8"][1] > fp["9.10"][1] and fp["9.11"][1] > fp["9.9"][1]
    assert lo[:, 1].min() < up[:, 1].min()


def test_eyes_look_along_z_and_lids_are_tangent_to_the_iris(head, fp):
    for side, pupil, up, down in (("l", "3.5", "3.1", "3.3"), ("r", "3.6", "3.2", "3.4")):
        c = head.eye_centres[0 if side == "l" else 1]
        gaze = fp[pupil] - c
        gaze /= np.linalg.norm(gaze)
        assert gaze[2] > np.cos(np.radians(1.0)), "gaze must be +z"
        # eyeball is a sphere of eye_radius about its centre (the cornea bulges in front)
        ball = head.positions[head.part(f"eye_{side}")]
        r = np.linalg.norm(ball - c, axis=1)
        assert np.median(r) == np.clip(np.median(r), head.eye_radius * 0.97, head.eye_radius * 1.05)
        # the iris (radius iris_radius on the eyeball, centred on the gaze) touches both lids
        assert abs(fp[up][1] - (c[1] + head.iris_radius)) < 1e-3
        assert abs((c[1] - head.iris_radius) - fp[down][1]) < 1e-3
    assert np.isclose(head.pupil_radius * 3, head.iris_radius)
    assert np.isclose(2 * head.iris_radius, head.fapu.IRISD0, rtol=1e-3)


def test_tongue_lies_flat_behind_the_lower_incisors(head, fp):
    t = head.positions[head.part("tongue")]
    lower = head.positions[head.part("teeth_lower")]
    # touching the lower teeth, tip close to the boundary between upper and lower teeth
    assert cKDTree(lower).query(t)[0].min() < 5e-3
    boundary = (fp["9.10"][1] + fp["9.11"][1]) / 2
    assert abs(fp["6.1"][1] - boundary) < 0.04
    assert fp["6.1"][2] < min(fp["9.10"][2], fp["9.11"][2])
    # flat: the upper midline surface stays within 1.5 cm in height over its length
    mid = t[np.abs(t[:, 0]) < 1e-4]
    top = mid[mid[:, 1] >= fp["6.1"][1]]
    assert np.ptp(top[:, 1]) < 0.15 < np.ptp(top[:, 2])


def test_materials_and_shading_data(head):
    m = head.material
    assert set(np.unique(m)) <= set(MATERIALS.values())
    assert np.all(m[head.part("eye_l")] >= MATERIALS["eye"])
    assert (m[head.part("skin")] == MATERIALS["mouth"]).sum() > 100
    assert 0 < head.ao.min() and head.ao.max() <= 1.0
    # the mouth parts are baked as seen when the lips part: the front teeth are open,
    # the tongue is dim but not black
    assert np.percentile(head.ao[head.part("teeth_upper")], 90) > 0.7
    assert head.ao[head.part("tongue")].max() > 0.2
    # the mouth interior is darker (occluded) than the forehead
    fore = head.feature_point_positions()["11.1"]
    near = np.argmin(np.linalg.norm(head.positions - fore, axis=1))
    assert head.ao[m == MATERIALS["mouth"]].mean() < head.ao[near] - 0.3
    assert np.all(np.isfinite(head.albedo)) and head.albedo.min() >= 0 and head.albedo.max() <= 1


def test_feature_point_file_matches_evaluation(head):
    doc = json.loads(resources.files("mpeg4face.decoder.face").joinpath("data/head/feature_points.json").read_text())
    fp = head.feature_point_positions()
    for label, entry in doc["points"].items():
        assert np.allclose(entry["position"], fp[label], atol=2e-6), label
        assert abs(sum(entry["weights"]) - 1.0) < 1e-5 or entry["part"] is None
