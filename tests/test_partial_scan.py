"""A calibration mesh of the face only (a depth camera's front view, cut in front of the
ears and below the hairline): the face follows the scan, the shape prior completes the
rest of the head, and nothing steps at the scan's border."""
import json

import numpy as np
import pytest
from mpeg4face.decoder.face import tables
from mpeg4face.decoder.face.head import MATERIALS
from mpeg4face.decoder.face.mesh import (
    closest_surface_points,
    edges_of,
    surface_distance,
)
from mpeg4face.decoder.fdp.definition import format_fdp_json, read_fdp
from mpeg4face.decoder.fdp.obj import write_obj
from mpeg4face.decoder.personalise.calibration import PARTIAL_COVERAGE
from mpeg4face.decoder.personalise.pipeline import personalise

SEEDS = (3, 6)
#: the steepest the fitted surface may tilt against the true one across the scan's
#: border (change of the signed distance per unit of edge length); a step of 0.3 % of the
#: head's height there measures 0.57-0.64, the fit 0.30-0.36
MAX_BORDER_SLOPE = 0.45


def _outer(head):
    outer = np.zeros(head.n_vertices, bool)
    skin = head.part("skin")
    outer[skin] = head.material[skin] == MATERIALS["skin"]
    tri = head.part_triangles("skin")
    return outer, tri[np.all(outer[tri], axis=1)]


def _inside_the_cut(head, idn):
    """The skin vertices the face scan covers (the cut of ``make_face_scan``, on the truth)."""
    labels = tables.feature_point_labels()
    fp, p = idn.feature_points, idn.positions
    front = max(fp[labels.index("10.9")][2], fp[labels.index("10.10")][2]) + 0.05
    top = fp[labels.index("11.1")][1] - 0.05
    outer, _ = _outer(head)
    return outer & (p[:, 2] > front) & (p[:, 1] < top) & (p[:, 1] > fp[labels.index("2.1")][1] - 0.25)


@pytest.fixture(scope="module")
def face_scans(head, identities, tmp_path_factory):
    out = []
    for seed in SEEDS:
        d = tmp_path_factory.mktemp(f"face{seed}")
        idn = identities.make_identity(seed)
        scan = identities.make_face_scan(idn, seed)
        write_obj(d / "scan.obj", scan.positions, scan.triangles, {"scan": (0, len(scan.positions))})
        doc = json.loads(format_fdp_json(identities.make_fdp(idn, seed)))
        doc["calibration_mesh"] = "scan.obj"
        (d / "person.json").write_text(json.dumps(doc))
        fdp = read_fdp(d / "person.json")
        res = personalise(head, fdp)
        s, R, t = identities.random_similarity(seed)
        truth = res.transform.apply(s * idn.positions @ R.T + t)
        out.append((seed, idn, res, truth, _inside_the_cut(head, idn)))
    return out


def test_the_scan_is_partial_and_the_prior_completes_it(head, face_scans, identities):
    outer, _ = _outer(head)
    for seed, idn, res, truth, inside in face_scans:
        fit = res.calibration.fit
        print(f"seed {seed}: {100 * fit.placed[outer].mean():.0f} % of the skin on the scan")
        assert fit.placed[outer].mean() < PARTIAL_COVERAGE
        assert fit.prior_weights is not None
        w = fit.prior_weights
        # the completed head is a face the prior finds plausible: every coefficient within
        # 3 standard deviations, the whole vector within the chi-square 99.9 % range
        print(f"  prior coefficients: max |w| {np.abs(w).max():.2f} sd, |w| {np.linalg.norm(w):.2f} ({len(w)} modes)")
        assert np.abs(w).max() <= 3.0 and np.linalg.norm(w) <= np.sqrt(len(w) + 4.4 * np.sqrt(2 * len(w)))
    # a whole-head scan is not partial: the prior stays out of it
    idn = identities.make_identity(3)
    from mpeg4face.decoder.fdp.surface import Surface
    from mpeg4face.decoder.personalise.calibration import fit_to_surface
    from mpeg4face.decoder.personalise.prior import identity_prior

    seed, _, res, _, _ = face_scans[0]
    whole = identities.make_scan(idn, seed)
    moved = Surface(res.transform.apply(whole.positions), whole.triangles)
    fit = fit_to_surface(res.head, moved, res.targets, None, identity_prior(head), head.positions)
    assert fit.prior_weights is None and fit.placed[outer].mean() > PARTIAL_COVERAGE


def test_the_face_matches_the_scan(head, face_scans):
    """Both ways over the face the scan covers: fitted vertices to the scan, scan points
    (those nearest the true face inside the cut) to the fitted skin: mean <= 0.1 % of the
    head's height."""
    from scipy.spatial import cKDTree

    outer, outer_tri = _outer(head)
    p0 = head.positions
    fp0 = head.feature_point_positions()
    face = outer & (p0[:, 2] > fp0["10.9"][2] + 0.1) & (p0[:, 1] > fp0["2.1"][1]) & (p0[:, 1] < fp0["11.1"][1])
    H = np.ptp(p0[:, 1])
    for seed, idn, res, truth, inside in face_scans:
        m = face & inside
        surf = res.calibration.surface
        d1 = surface_distance(res.head.positions[m], surf.positions, surf.triangles)
        _, near = cKDTree(truth).query(surf.positions)
        d2 = surface_distance(surf.positions[m[near]], res.head.positions, outer_tri)
        d = np.r_[d1, d2] / H * 100
        print(f"seed {seed}: face to scan both ways mean {d.mean():.3f} % p95 {np.percentile(d, 95):.3f} % of H")
        assert d.mean() <= 0.1 and np.percentile(d, 95) <= 0.3


def _border_slope(head, positions, truth, inside, idn):
    """Across the scan's cut (in front of the ears and at the hairline; the cut under the
    chin is the neck's, issue 20): for each skin edge with one end inside the cut, the
    change of the fitted surface's signed distance from the true surface per unit length."""
    _, outer_tri = _outer(head)
    cp, dist, ct = closest_surface_points(positions, truth, outer_tri)
    t = outer_tri[ct]
    nrm = np.cross(truth[t[:, 1]] - truth[t[:, 0]], truth[t[:, 2]] - truth[t[:, 0]])
    signed = np.sign(np.einsum("ij,ij->i", positions - cp, nrm)) * dist
    e = edges_of(outer_tri)
    labels = tables.feature_point_labels()
    chin = idn.feature_points[labels.index("2.1")][1]
    e = e[(inside[e[:, 0]] != inside[e[:, 1]]) & (np.minimum(idn.positions[e[:, 0], 1], idn.positions[e[:, 1], 1]) > chin)]
    length = np.linalg.norm(truth[e[:, 0]] - truth[e[:, 1]], axis=1)
    return np.abs(signed[e[:, 0]] - signed[e[:, 1]]) / length


def _vertex_normals(p, tri):
    fn = np.cross(p[tri[:, 1]] - p[tri[:, 0]], p[tri[:, 2]] - p[tri[:, 0]])
    vn = np.zeros_like(p)
    for k in range(3):
        np.add.at(vn, tri[:, k], fn)
    return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-30)


def test_no_step_at_the_scan_border(head, face_scans):
    outer, outer_tri = _outer(head)
    H = np.ptp(head.positions[:, 1])
    for seed, idn, res, truth, inside in face_scans:
        q = res.head.positions
        slope = _border_slope(head, q, truth, inside, idn)
        # the measure sees a step: the skin beyond the cut lifted by 0.3 % of H
        stepped = q.copy()
        beyond = outer & ~inside
        stepped[beyond] += 0.003 * H * _vertex_normals(q, outer_tri)[beyond]
        step = _border_slope(head, stepped, truth, inside, idn)
        print(f"seed {seed}: slope across the border p99 {np.percentile(slope, 99):.3f} max {slope.max():.3f}; "
              f"with a 0.3 % step max {step.max():.3f}")
        assert slope.max() <= MAX_BORDER_SLOPE < step.max()


def test_feature_points_exact_nothing_folds_lips_closed(head, face_scans):
    for seed, idn, res, truth, inside in face_scans:
        q = res.head.positions
        assert np.all(np.isfinite(q))
        assert np.abs(res.head.feature_points.positions(q) - res.targets).max() < 1e-6
        t = head.part_triangles("skin")
        p0 = head.positions
        n0 = np.cross(p0[t[:, 1]] - p0[t[:, 0]], p0[t[:, 2]] - p0[t[:, 0]])
        n1 = np.cross(q[t[:, 1]] - q[t[:, 0]], q[t[:, 2]] - q[t[:, 0]])
        real = np.linalg.norm(n0, axis=1) > 1e-10
        assert np.all(np.einsum("ij,ij->i", n0, n1)[real] > 0), "a triangle flipped"
        assert res.head.lips_sealed(q, tolerance=1e-3)
