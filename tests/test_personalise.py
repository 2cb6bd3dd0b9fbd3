"""FDP personalisation: alignment, missing points, DFFD, and the head it makes."""
import math

import numpy as np
import pytest
from mpeg4face.decoder.errors import InputError
from mpeg4face.decoder.face import tables
from mpeg4face.decoder.face.head import MATERIALS
from mpeg4face.decoder.face.rig import FaceRig, fap_vector, generic_rig
from mpeg4face.decoder.fdp.definition import FaceDefinition
from mpeg4face.decoder.personalise.cylindrical import head_cylinder
from mpeg4face.decoder.personalise.dffd import dffd_weights
from mpeg4face.decoder.personalise.feature_points import fit_similarity, interpolate_missing
from mpeg4face.decoder.personalise.pipeline import personalise

LABELS = tables.feature_point_labels()


@pytest.fixture(scope="module")
def generic_fp(head):
    return head.feature_points.positions(head.positions)


@pytest.fixture(scope="module")
def weights(head, generic_fp):
    return dffd_weights(head.positions, generic_fp)


def _face_mask(head):
    fp = head.feature_point_positions()
    p = head.positions
    m = np.zeros(len(p), bool)
    m[head.part("skin")] = True
    return m & (head.material == MATERIALS["skin"]) & (p[:, 2] > fp["10.9"][2] + 0.1) \
        & (p[:, 1] > fp["2.1"][1]) & (p[:, 1] < fp["11.1"][1])


def _truth_in_generic_frame(identity, result):
    s = fit_similarity(identity.feature_points, result.targets)
    return s.apply(identity.positions)


def test_weights_are_cached(head, generic_fp, weights):
    import time

    t0 = time.perf_counter()
    again = dffd_weights(head.positions, generic_fp)
    assert time.perf_counter() - t0 < 1.0
    assert (again.W != weights.W).nnz == 0
    assert weights.W.shape == (head.n_vertices, 84 + 26)
    assert np.abs(weights.W @ weights.control - head.positions).max() < 1e-9      # linear precision


def test_given_points_are_reproduced_exactly(head, weights, identities):
    idn = identities.make_identity(1)
    fdp = identities.make_fdp(idn, 1)
    res = personalise(head, fdp, weights)
    aligned = res.transform.apply(np.asarray([fdp.points[k] for k in LABELS]))
    fp = res.head.feature_points.positions(res.head.positions)
    assert np.abs(fp - aligned).max() < 1e-6
    assert res.interpolated == []
    assert res.seconds["total"] < 1.0


def test_personalised_heads_are_closer_to_the_truth_than_a_similarity_fit(head, weights, identities, generic_fp):
    face = _face_mask(head)
    ratios = []
    for seed in (1, 2, 3):
        idn = identities.make_identity(seed)
        res = personalise(head, identities.make_fdp(idn, seed), weights)
        truth = _truth_in_generic_frame(idn, res)
        base = fit_similarity(generic_fp, res.targets).apply(head.positions)
        e = np.sqrt((np.linalg.norm(res.head.positions - truth, axis=1)[face] ** 2).mean())
        e0 = np.sqrt((np.linalg.norm(base - truth, axis=1)[face] ** 2).mean())
        ratios.append(e / e0)
        print(f"identity {seed}: face vertex RMS personalised {e:.4f}, similarity only {e0:.4f}")
    assert max(ratios) < 0.85, ratios


def test_mesh_stays_well_formed(head, weights, identities):
    res = personalise(head, identities.make_fdp(identities.make_identity(8), 8), weights)
    p0, p1 = head.positions, res.head.positions
    t = head.part_triangles("skin")
    n0 = np.cross(p0[t[:, 1]] - p0[t[:, 0]], p0[t[:, 2]] - p0[t[:, 0]])
    n1 = np.cross(p1[t[:, 1]] - p1[t[:, 0]], p1[t[:, 2]] - p1[t[:, 0]])
    real = np.linalg.norm(n0, axis=1) > 1e-10           # (the neck cut has a few collapsed triangles)
    assert np.all(np.einsum("ij,ij->i", n0, n1)[real] > 0), "a triangle flipped"
    assert np.linalg.norm(n1, axis=1)[real].min() > 1e-3 * np.linalg.norm(n0, axis=1)[real].min()
    assert np.all(np.isfinite(p1))
    # eyes stay in their sockets: the lid margins outside the eyeball, the eye behind them
    for k, side in enumerate("lr"):
        c = res.head.eye_centres[k]
        for key in (f"lid_upper_{side}", f"lid_lower_{side}"):
            ring = p1[head.contours[key]]
            assert np.linalg.norm(ring - c, axis=1).min() > 0.97 * head.eye_radius
            assert c[2] < ring[:, 2].mean()
        sl = res.head.part(f"eye_{side}")
        r = np.linalg.norm(p1[sl] - c, axis=1)
        r0 = np.linalg.norm(p0[sl] - head.eye_centres[k], axis=1)
        assert np.allclose(r, r0)                          # still a sphere of the same size
    # the lips stay closed
    assert res.head.lips_sealed(p1, tolerance=1e-4)


def test_same_face_in_any_frame_gives_the_same_head(head, weights, identities):
    idn = identities.make_identity(5)
    a = personalise(head, identities.make_fdp(idn, 5), weights)
    c, s = math.cos(1.1), math.sin(1.1)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    b = personalise(head, identities.make_fdp(idn, 6, transform=(0.01, R, np.array([3.0, -2.0, 9.0]))), weights)
    assert np.abs(a.head.positions - b.head.positions).max() < 1e-6


def test_missing_points_beat_the_aligned_generic_points(head, identities, generic_fp):
    idn = identities.make_identity(2)
    cyl = head_cylinder(head.positions)
    axis, radius = cyl.axis_xz, cyl.radius
    better, err_i, err_g = 0, [], []
    for k in range(84):
        rest = [i for i in range(84) if i != k]
        sim = fit_similarity(idn.feature_points[rest], generic_fp[rest])
        aligned = sim.apply(idn.feature_points)
        full, missing = interpolate_missing(generic_fp, {i: aligned[i] for i in rest}, axis, radius)
        assert missing == [k]
        e_i = np.linalg.norm(full[k] - aligned[k])
        e_g = np.linalg.norm(generic_fp[k] - aligned[k])
        err_i.append(e_i)
        err_g.append(e_g)
        better += e_i < e_g
    assert np.mean(err_i) < 0.8 * np.mean(err_g), (np.mean(err_i), np.mean(err_g))
    assert better >= 0.6 * 84


def test_partial_fdp_and_points_outside_the_triangulation(head, weights, identities):
    idn = identities.make_identity(3)
    keep = [k for k in LABELS if not k.startswith(("10.", "11.", "6.", "7."))]     # no ears, skull, tongue
    res = personalise(head, identities.make_fdp(idn, 3, keep=keep), weights)
    assert set(res.interpolated) == set(LABELS) - set(keep)
    fp = res.head.feature_points.positions(res.head.positions)
    truth = fit_similarity(idn.feature_points[[LABELS.index(k) for k in keep]],
                           res.targets[[LABELS.index(k) for k in keep]]).apply(idn.feature_points)
    ears = [LABELS.index(k) for k in LABELS if k.startswith("10.")]
    assert np.all(np.isfinite(fp))
    assert np.linalg.norm(fp[ears] - truth[ears], axis=1).max() < 0.15        # sensible (1.5 cm)


@pytest.mark.parametrize("points, words", [
    ({"2.1": (0, 0, 0), "2.2": (1, 0, 0), "9.3": (0, 1, 0)}, "at least 4"),
])
def test_too_few_points(head, weights, points, words):
    with pytest.raises(InputError, match=words):
        personalise(head, FaceDefinition({k: np.array(v, float) for k, v in points.items()}, "few.json"), weights)


def test_rig_carries_over_to_the_personalised_head(head, weights, identities):
    res = personalise(head, identities.make_fdp(identities.make_identity(2, 1.5), 2), weights)
    assert res.head.fapu.MNS0 != pytest.approx(head.fapu.MNS0, rel=1e-3)
    rig = FaceRig(res.head, template=generic_rig())
    fp0 = res.head.feature_point_positions()
    for name, label, value in (("open_jaw", "2.1", 300), ("raise_b_midlip", "2.3", -250), ("raise_l_i_eyebrow", "4.1", 200)):
        f = tables.fap(name)
        fp = res.head.feature_points.as_dict(rig.pose(fap_vector({name: value})).positions)
        moved = (fp[label] - fp0[label]) @ np.asarray(f.direction_vector)
        assert moved == pytest.approx(value * res.head.fapu.unit(f.fapu), rel=0.02), name


def test_similarity_inverse_undoes_it():
    from mpeg4face.decoder.personalise.feature_points import Similarity

    c, s = math.cos(0.7), math.sin(0.7)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    sim = Similarity(3.5, R, np.array([1.0, -2.0, 5.0]))
    p = np.random.default_rng(1).normal(size=(10, 3))
    assert np.allclose(sim.inverse().apply(sim.apply(p)), p)
    assert np.allclose(sim.apply(sim.inverse().apply(p)), p)
