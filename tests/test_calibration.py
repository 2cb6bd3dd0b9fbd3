"""Fitting the head to a calibration mesh (a remeshed ground-truth head in another frame)."""
import json
import os

import numpy as np
import pytest
from mpeg4face.decoder.errors import InputError
from mpeg4face.decoder.face.head import MATERIALS
from mpeg4face.decoder.face.mesh import surface_distance
from mpeg4face.decoder.fdp.definition import format_fdp_json, read_fdp
from mpeg4face.decoder.fdp.obj import write_obj
from mpeg4face.decoder.fdp.surface import Surface
from mpeg4face.decoder.personalise.pipeline import personalise


def _face_mask(head):
    p = head.positions
    fp0 = head.feature_point_positions()
    face = np.zeros(len(p), bool)
    face[head.part("skin")] = True
    return face & (head.material == MATERIALS["skin"]) & (p[:, 2] > fp0["10.9"][2] + 0.1) \
        & (p[:, 1] > fp0["2.1"][1]) & (p[:, 1] < fp0["11.1"][1])


def two_sided(head, positions, surf, region):
    """Face-region distances (as % of the head's height) fitted -> scan and scan -> fitted.
    The scan's face region: its points nearest to the face of ``region`` (a head that
    does not depend on the fit being measured)."""
    from scipy.spatial import cKDTree

    face = _face_mask(head)
    tri = head.part_triangles("skin")
    outer = tri[np.all(head.material[tri] == MATERIALS["skin"], axis=1)]
    H = np.ptp(head.positions[:, 1])
    d1 = surface_distance(positions[face], surf.positions, surf.triangles)
    _, near = cKDTree(region).query(surf.positions)
    d2 = surface_distance(surf.positions[face[near]], positions, outer)
    return np.r_[d1, d2] / H * 100


def _write_fdp(tmp_path, identities, seed, scan=None, name="person.json"):
    idn = identities.make_identity(seed)
    scan = scan if scan is not None else identities.make_scan(idn, seed)
    write_obj(tmp_path / "scan.obj", scan.positions, scan.triangles, {"scan": (0, len(scan.positions))})
    doc = json.loads(format_fdp_json(identities.make_fdp(idn, seed)))
    doc["calibration_mesh"] = "scan.obj"
    (tmp_path / name).write_text(json.dumps(doc))
    return idn, scan, tmp_path / name


@pytest.fixture(scope="module")
def fitted(head, identities, tmp_path_factory):
    out = []
    for seed in (3, 6):
        d = tmp_path_factory.mktemp(f"cal{seed}")
        idn, scan, path = _write_fdp(d, identities, seed)
        res = personalise(head, read_fdp(path))
        only_fp = personalise(head, identities.make_fdp(idn, seed))
        out.append((idn, scan, res, only_fp, seed))
    return out


def test_the_scan_is_another_mesh(head, fitted):
    for idn, scan, res, _, seed in fitted:
        assert len(scan.positions) != head.part("skin").stop and 9000 < len(scan.triangles) <= 10000
        # no scan vertex is a head vertex, in any frame
        moved = res.calibration.surface.positions
        d = np.linalg.norm(moved[:, None, :3] - idn.positions[None, :50], axis=2).min()
        assert d > 1e-6


def test_the_fitted_head_lies_on_the_scan_both_ways(head, fitted):
    for idn, scan, res, only_fp, seed in fitted:
        surf = res.calibration.surface
        d = two_sided(head, res.head.positions, surf, only_fp.head.positions)
        d0 = two_sided(head, only_fp.head.positions, surf, only_fp.head.positions)
        print(f"fitted: mean {d.mean():.3f} % p95 {np.percentile(d, 95):.3f} % max {d.max():.3f} % of the head's "
              f"height; feature points only: mean {d0.mean():.3f} % p95 {np.percentile(d0, 95):.3f} % "
              f"max {d0.max():.3f} %")
        assert d.mean() <= 0.1 and np.percentile(d, 95) <= 0.3
        assert d.mean() < 0.3 * d0.mean() and np.percentile(d, 95) < 0.4 * np.percentile(d0, 95)


def test_a_fit_that_bunches_vertices_fails_the_two_sided_measure(head, fitted):
    """The measure itself: all face vertices piled onto one scan point are 'on the scan'
    one way, and far from most of it the other way."""
    idn, scan, res, only_fp, _ = fitted[0]
    surf = res.calibration.surface
    p = res.head.positions.copy()
    face = _face_mask(head)
    p[face] = surf.positions[surf.triangles[0, 0]]
    d = two_sided(head, p, surf, only_fp.head.positions)
    assert np.percentile(d, 95) > 1.0


def test_feature_points_stay_exact_and_nothing_flips(head, fitted):
    for idn, scan, res, _, seed in fitted:
        fps = res.head.feature_points
        assert np.abs(fps.positions(res.head.positions) - res.targets).max() < 1e-6
        p0, p1 = head.positions, res.head.positions
        t = head.part_triangles("skin")
        n0 = np.cross(p0[t[:, 1]] - p0[t[:, 0]], p0[t[:, 2]] - p0[t[:, 0]])
        n1 = np.cross(p1[t[:, 1]] - p1[t[:, 0]], p1[t[:, 2]] - p1[t[:, 0]])
        real = np.linalg.norm(n0, axis=1) > 1e-10
        assert np.all(np.einsum("ij,ij->i", n0, n1)[real] > 0), "a triangle flipped"
        assert np.all(np.isfinite(p1))
        assert res.head.lips_sealed(p1, tolerance=1e-3)


def test_ears_are_intact(head, fitted, identities):
    """Where the scan has layers (the ear in front of the head), each ear vertex sits on
    the scan and the ear is neither torn nor crumpled: its edges keep roughly their true
    lengths (the projection slides vertices along the ear, so not exactly)."""
    from mpeg4face.decoder.face.mesh import edges_of

    fp = head.feature_point_positions()
    for idn, scan, res, _, seed in fitted:
        for side in ("10.1", "10.2"):
            c = (fp[side] + fp["10.5" if side == "10.1" else "10.6"]) / 2
            ear = np.zeros(head.n_vertices, bool)
            ear[:head.part("skin").stop] = np.linalg.norm(head.positions[:head.part("skin").stop] - c, axis=1) < 0.25
            ear &= head.material == MATERIALS["skin"]
            surf = res.calibration.surface
            d = surface_distance(res.head.positions[ear], surf.positions, surf.triangles)
            assert np.percentile(d, 95) < 0.004 * np.ptp(head.positions[:, 1])
            e = edges_of(head.part_triangles("skin"))
            e = e[ear[e[:, 0]] & ear[e[:, 1]]]
            s_, R_, t_ = identities.random_similarity(seed)
            truth = res.transform.apply(s_ * idn.positions @ R_.T + t_)
            lf = np.linalg.norm(res.head.positions[e[:, 0]] - res.head.positions[e[:, 1]], axis=1)
            lt = np.linalg.norm(truth[e[:, 0]] - truth[e[:, 1]], axis=1)
            ratio = lf / np.maximum(lt, 1e-9)
            print(side, "ear edge length / true:", np.percentile(ratio, [2, 25, 50, 75, 98]).round(2))
            assert np.median(np.abs(ratio - 1)) < 0.25, side
            assert np.percentile(ratio, 2) > 0.3 and np.percentile(ratio, 98) < 2.5, side


def test_the_fit_is_fast_enough_to_be_a_step_of_session_start(fitted):
    for _, _, res, _, _ in fitted:
        assert res.seconds["calibration"] < 5.0            # the benchmark measures it properly


def test_textured_scan_hands_its_texture_over(head, identities, tmp_path):
    """A scan textured with a smooth pattern of its own cylindrical coordinates: the
    fitted head shows, at each vertex, the pattern's colour for where the vertex is."""
    from PIL import Image

    seed = 5
    idn = identities.make_identity(seed)
    scan = identities.make_scan(idn, seed)
    s, R, t = identities.random_similarity(seed)
    local = ((scan.positions - t) @ R) / s                          # back to the head's frame
    cx, cz = np.median(local[:, 0]), np.median(local[:, 2])

    def pattern_uv(p):
        ang = np.arctan2(p[:, 0] - cx, p[:, 2] - cz)
        return np.c_[(ang / (2 * np.pi)) % 1.0, (p[:, 1] - 5.5) / 3.2]

    uv = pattern_uv(local)
    corner = uv[scan.triangles]
    # the scan's own texture seam: at the back, u jumps from ~1 to ~0 inside a triangle;
    # give such triangles consistent corners (a real seam, as an unwrap has)
    wrap = np.ptp(corner[..., 0], axis=1) > 0.5
    cw = corner[wrap]
    cw[..., 0] = np.where(cw[..., 0] < 0.5, 0.999, cw[..., 0])
    corner[wrap] = cw
    n = 256
    yy, xx = np.mgrid[0:n, 0:n]
    u, v = (xx + 0.5) / n, 1 - (yy + 0.5) / n
    img = np.stack([0.5 + 0.4 * np.cos(2 * np.pi * u), 0.5 + 0.4 * np.sin(2 * np.pi * u), 0.2 + 0.6 * v], -1)
    Image.fromarray((img * 255).astype(np.uint8)).save(tmp_path / "scan.png")
    (tmp_path / "scan.mtl").write_text("newmtl s\nmap_Kd scan.png\n")
    lines = ["mtllib scan.mtl"] + [f"v {a:.6f} {b:.6f} {c:.6f}" for a, b, c in scan.positions]
    lines += [f"vt {a:.6f} {b:.6f}" for a, b in corner.reshape(-1, 2)]
    lines += [f"f {i+1}/{3*k+1} {j+1}/{3*k+2} {m+1}/{3*k+3}" for k, (i, j, m) in enumerate(scan.triangles)]
    (tmp_path / "scan.obj").write_text("\n".join(lines) + "\n")
    doc = json.loads(format_fdp_json(identities.make_fdp(idn, seed)))
    doc["calibration_mesh"] = "scan.obj"
    (tmp_path / "p.json").write_text(json.dumps(doc))
    res = personalise(head, read_fdp(tmp_path / "p.json"))
    tex = res.head.texture
    assert tex is not None and any("calibration mesh" in k for k in tex.notes)
    # colour at every placed outer-skin render vertex vs the pattern at its position
    photo = (tex.chart == 0) & (head.material[tex.vertex] == MATERIALS["skin"])
    h, w = tex.atlas.shape[:2]
    px = np.clip((tex.uv[photo] * (w, h)).astype(int), 0, (w - 1, h - 1))
    got = tex.atlas[px[:, 1], px[:, 0]] / 255.0
    p_local = res.transform.inverse().apply(res.head.positions[tex.vertex[photo]])
    pu = pattern_uv(((p_local - t) @ R) / s)
    want = np.stack([0.5 + 0.4 * np.cos(2 * np.pi * pu[:, 0]), 0.5 + 0.4 * np.sin(2 * np.pi * pu[:, 0]),
                     0.2 + 0.6 * np.clip(pu[:, 1], 0, 1)], -1)
    err = np.abs(got - want).max(1)
    assert np.median(err) < 0.03 and np.percentile(err, 95) < 0.1, (np.median(err), np.percentile(err, 95))
    # the seam at the back is split: no head triangle spans the scan's texture
    c = tex.uv[tex.triangles] * (w, h)
    span = np.ptp(c, axis=1).max(1)
    assert span[np.all(tex.chart[tex.triangles] == 0, axis=1)].max() < 0.2 * w


def test_calibration_mesh_inside_the_fdp_node(head, identities, tmp_path):
    seed = 7
    idn = identities.make_identity(seed)
    scan = identities.make_scan(idn, seed, triangles=4000)
    from mpeg4face.decoder.fdp.definition import format_fdp_vrml
    text = format_fdp_vrml(identities.make_fdp(idn, seed))
    pts = ", ".join(f"{a:.6f} {b:.6f} {c:.6f}" for a, b, c in scan.positions)
    idx = " ".join(f"{i} {j} {k} -1" for i, j, k in scan.triangles)
    graph = (f"  faceSceneGraph [ Shape {{ geometry IndexedFaceSet {{\n    coord Coordinate {{ point [ {pts} ] }}\n"
             f"    coordIndex [ {idx} ] }} }} ]\n")
    text = text.replace("  useOrthoTexture FALSE\n", graph + "  useOrthoTexture FALSE\n")
    (tmp_path / "p.wrl").write_text(text)
    fdp = read_fdp(tmp_path / "p.wrl")
    assert fdp.has_calibration_mesh()
    res = personalise(head, fdp)
    d = two_sided(head, res.head.positions, res.calibration.surface, res.head.positions)
    assert d.mean() <= 0.15


@pytest.mark.parametrize("mesh, words", [
    (None, "not found"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nv 0 0 -1\nf 1 2 3\nf 2 1 4\nf 1 2 5\n", "non-manifold"),
    ("v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n", "not finite"),
    ("# nothing\n", "no vertices"),
])
def test_bad_calibration_meshes(head, identities, tmp_path, mesh, words):
    idn = identities.make_identity(1)
    doc = json.loads(format_fdp_json(identities.make_fdp(idn, 1)))
    doc["calibration_mesh"] = "scan.obj"
    (tmp_path / "p.json").write_text(json.dumps(doc))
    if mesh is not None:
        (tmp_path / "scan.obj").write_text(mesh)
    with pytest.raises(InputError, match=words) as e:
        personalise(head, read_fdp(tmp_path / "p.json"))
    assert "scan.obj" in str(e.value)


@pytest.mark.parametrize("scale", [2.0, 0.5, 1000.0])
def test_a_calibration_mesh_in_other_units_is_refused(head, identities, tmp_path, scale):
    """A scan in other units than the FDP's points (here scaled about its centre) would
    pull the head apart: it is an error that says so, not a distorted head."""
    idn = identities.make_identity(3)
    scan = identities.make_scan(idn, 3, triangles=4000)
    c = scan.positions.mean(axis=0)
    write_obj(tmp_path / "scan.obj", (scan.positions - c) * scale + c, scan.triangles, {"scan": (0, len(scan.positions))})
    doc = json.loads(format_fdp_json(identities.make_fdp(idn, 3)))
    doc["calibration_mesh"] = "scan.obj"
    (tmp_path / "p.json").write_text(json.dumps(doc))
    with pytest.raises(InputError, match="does not pass through the feature points") as e:
        personalise(head, read_fdp(tmp_path / "p.json"))
    assert "scan.obj" in str(e.value)
