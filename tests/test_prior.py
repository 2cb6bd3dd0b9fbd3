"""The statistical shape prior under the DFFD (issue 19): the ICT Face Model's identity
modes, fitted to the feature points before the DFFD takes the rest.  Measured on the
project's test identities (MakeHuman macro targets: faces the prior was not built
from), over the visible face."""
import numpy as np
import pytest
from conftest import run_cli
from mpeg4face.decoder.face import tables
from mpeg4face.decoder.face.head import MATERIALS
from mpeg4face.decoder.face.mesh import surface_distance
from mpeg4face.decoder.personalise import prior as prior_module
from mpeg4face.decoder.personalise.dffd import dffd_weights
from mpeg4face.decoder.personalise.feature_points import fit_similarity
from mpeg4face.decoder.personalise.pipeline import personalise

LABELS = tables.feature_point_labels()


@pytest.fixture(scope="module")
def weights(head):
    return dffd_weights(head.positions, head.feature_points.positions(head.positions))


def visible_face(head):
    """The face a camera sees: outer skin (no mouth bag, eye-socket backs, nostrils or
    inner ears: those are other materials) in front of the ears, chin to hairline."""
    fp = head.feature_point_positions()
    p = head.positions
    m = np.zeros(len(p), bool)
    m[head.part("skin")] = True
    m &= (head.material == MATERIALS["skin"]) & (p[:, 2] > fp["10.9"][2] + 0.1) & (p[:, 1] > fp["2.1"][1]) \
        & (p[:, 1] < fp["11.1"][1])
    idx = np.flatnonzero(m)
    tri = head.part_triangles("skin")
    return idx, tri[np.all(m[tri], axis=1)]


def surface_rms(head, a, b):
    """Both ways: a's visible-face vertices to b's surface, and b's to a's (model units)."""
    idx, tri = visible_face(head)
    d = np.r_[surface_distance(a[idx], b, tri), surface_distance(b[idx], a, tri)]
    return float(np.sqrt((d ** 2).mean()))


def errors(head, weights, idn, fdp):
    """(similarity only, DFFD, prior + DFFD) surface RMS against the truth."""
    out = []
    for use_prior in (False, True):
        res = personalise(head, fdp, weights, prior=use_prior)
        labels = list(fdp.points)
        ix = [LABELS.index(k) for k in labels]
        truth = fit_similarity(idn.feature_points[ix], res.targets[ix]).apply(idn.positions)
        if not use_prior:
            generic = head.feature_points.positions(head.positions)
            out.append(surface_rms(head, fit_similarity(generic[ix], res.targets[ix]).apply(head.positions), truth))
        out.append(surface_rms(head, res.head.positions, truth))
    return out


def test_the_prior_beats_the_dffd_on_every_identity(head, weights, identities):
    ratios = []
    for seed in (1, 2, 3, 4, 5, 11, 12, 13):
        idn = identities.make_identity(seed, strength=1.0 if seed < 10 else 1.4)
        base, dffd, prior = errors(head, weights, idn, identities.make_fdp(idn, seed))
        print(f"identity {seed}: visible face RMS similarity {base * 100:.2f} mm, DFFD {dffd * 100:.2f} mm "
              f"({dffd / base:.2f}x), prior + DFFD {prior * 100:.2f} mm ({prior / base:.2f}x)")
        assert prior < dffd, seed
        ratios.append(prior / base)
    assert np.median(ratios) < 0.68, ratios


def test_the_given_points_stay_exact_and_the_mesh_well_formed(head, weights, identities):
    idn = identities.make_identity(8)
    fdp = identities.make_fdp(idn, 8)
    res = personalise(head, fdp, weights)
    assert res.prior is not None and len(res.prior.weights) == prior_module.MODES
    aligned = res.transform.apply(np.asarray([fdp.points[k] for k in LABELS]))
    p1 = res.head.positions
    assert np.abs(res.head.feature_points.positions(p1) - aligned).max() < 1e-6
    p0 = head.positions
    t = head.part_triangles("skin")
    n0 = np.cross(p0[t[:, 1]] - p0[t[:, 0]], p0[t[:, 2]] - p0[t[:, 0]])
    n1 = np.cross(p1[t[:, 1]] - p1[t[:, 0]], p1[t[:, 2]] - p1[t[:, 0]])
    real = np.linalg.norm(n0, axis=1) > 1e-10
    assert np.all(np.einsum("ij,ij->i", n0, n1)[real] > 0), "a triangle folded"
    for k, side in enumerate("lr"):
        c = res.head.eye_centres[k]
        for key in (f"lid_upper_{side}", f"lid_lower_{side}"):
            ring = p1[head.contours[key]]
            assert np.linalg.norm(ring - c, axis=1).min() > 0.97 * head.eye_radius
            assert c[2] < ring[:, 2].mean()
    assert res.head.lips_sealed(p1, tolerance=1e-4)


@pytest.mark.parametrize("count", [10, 20, 40])
def test_sparse_points_degrade_gracefully(head, weights, identities, count):
    rng = np.random.default_rng(count)
    # always the chin, the nose tip and the eye corners (an encoder sends at least those), then others
    must = ["2.1", "9.3", "3.7", "3.8", "3.11", "3.12"]
    rest = [k for k in LABELS if k not in must and not k.startswith("7.")]
    ratios_prior, ratios_dffd = [], []
    for seed in (1, 2, 3):
        idn = identities.make_identity(seed)
        keep = must + list(rng.choice(rest, count - len(must), replace=False))
        fdp = identities.make_fdp(idn, seed, keep=keep)
        base, dffd, prior = errors(head, weights, idn, fdp)
        ratios_prior.append(prior / base)
        ratios_dffd.append(dffd / base)
        res = personalise(head, fdp, weights)
        assert np.all(np.isfinite(res.head.positions)) and res.head.lips_sealed(res.head.positions, tolerance=1e-4)
    print(f"{count} points: prior + DFFD {np.median(ratios_prior):.2f}x, DFFD {np.median(ratios_dffd):.2f}x "
          "the similarity-only error")
    # never worse than the similarity alone, nor than the DFFD alone
    assert np.median(ratios_prior) < 1.0 and np.median(ratios_prior) <= np.median(ratios_dffd) + 0.02


def test_the_prior_fits_the_shape_it_is_shown(head):
    """Feature points of a face made from the modes themselves, in another frame, give
    that face back (the similarity takes a little of the modes' scale: the shape, not
    each coefficient, is what comes back)."""
    prior = prior_module.identity_prior(head)
    generic = head.feature_points.positions(head.positions)
    w = np.zeros(prior_module.MODES)
    w[1:5] = (1.5, -1.0, 0.8, 0.5)
    truth = head.positions + prior.shape(w)
    face = generic + np.tensordot(w, prior.basis[:len(w)], axes=1)
    fit = prior.fit(face * 3.0 + 1.0, range(84), generic)
    got = head.positions + prior.shape(fit.weights)
    err = np.abs(fit_similarity(got, truth).apply(got) - truth).max()
    assert err < 0.01 * prior.height, err / prior.height
    assert np.corrcoef(fit.weights[1:5], w[1:5])[0, 1] > 0.95
    assert abs(fit.transform.scale - 1 / 3.0) < 0.02


def test_no_prior_on_the_command_line(tmp_path):
    import json
    import os
    import sys

    from mpeg4face.decoder.fdp.definition import format_fdp_json

    sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tools"))
    import identities

    idn = identities.make_identity(4)
    fdp = tmp_path / "id4.json"
    fdp.write_text(format_fdp_json(identities.make_fdp(idn, 4, keep=[k for k in LABELS if not k.startswith("10.")])))
    outs = []
    for extra in ((), ("--no-prior",)):
        obj = tmp_path / f"head{len(extra)}.obj"
        r = run_cli("export", "--fdp", str(fdp), "--out", str(obj), *extra, timeout=300)
        assert r.returncode == 0, r.stderr
        assert ("taken from the fitted shape prior" in r.stderr) == (not extra), r.stderr
        outs.append(np.array([[float(x) for x in line.split()[1:4]] for line in obj.read_text().splitlines()
                              if line.startswith("v ")]))
    assert outs[0].shape == outs[1].shape and np.abs(outs[0] - outs[1]).max() > 1e-3
    r = run_cli("model", "--fdp", str(fdp), "--json")
    assert r.returncode == 0, r.stderr
    assert {"vertices", "feature_points"} <= set(json.loads(r.stdout))
