"""Hair, eyebrows and eyelashes (MakeHuman proxies) follow the head: personalisation,
FAP poses, head rotation."""
import numpy as np
import pytest
from mpeg4face.decoder.face.head import MATERIALS
from mpeg4face.decoder.face.mesh import closest_surface_points, signed_surface_distance
from mpeg4face.decoder.face.proxies import (
    HAIR,
    Look,
    load_proxy,
    proxy_names,
    scalp_triangles,
)
from mpeg4face.decoder.face.rig import FaceRig, fap_vector, generic_rig
from mpeg4face.decoder.personalise.pipeline import personalise


def _offsets_seen(proxy, positions):
    """Each proxy vertex's offset from its base triangle, in that triangle's frame and
    the head's scale, measured from the posed proxy (the inverse of the binding; its
    own Gram-Schmidt frame)."""
    q = proxy.positions(positions)
    a, b, c = (positions[proxy.refs[:, k]] for k in range(3))
    base = proxy.weights[:, :1] * a + proxy.weights[:, 1:2] * b + proxy.weights[:, 2:] * c
    u = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
    w = c - a - np.einsum("ij,ij->i", c - a, u)[:, None] * u
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    n = np.cross(u, w)
    d = q - base
    local = np.c_[np.einsum("ij,ij->i", d, u), np.einsum("ij,ij->i", d, w), np.einsum("ij,ij->i", d, n)]
    pairs = proxy.scale_pairs
    scale = np.mean(np.linalg.norm(positions[pairs[:, 0]] - positions[pairs[:, 1]], axis=1) / proxy.scale_lengths)
    return local / scale, q


@pytest.fixture(scope="module")
def heads(head, identities):
    idn = identities.make_identity(4)
    res = personalise(head, identities.make_fdp(idn, 4))
    rig = FaceRig(res.head, template=generic_rig())
    pose = rig.pose(fap_vector({"open_jaw": 400, "raise_l_i_eyebrow": 200, "close_t_l_eyelid": 500,
                                "head_yaw": 30000, "head_pitch": -20000})).positions.astype(float)
    return {"generic": head.positions, "personalised": res.head.positions, "posed": pose, "model": res.head}


@pytest.mark.parametrize("name", proxy_names())
def test_every_proxy_vertex_keeps_its_offset(head, heads, name):
    proxy = load_proxy(name)
    H = np.ptp(head.positions[:, 1])
    for what, pos in heads.items():
        if what == "model":
            continue
        local, q = _offsets_seen(proxy, np.asarray(pos, float))
        err = np.abs(local - proxy.offsets).max() / H
        assert np.all(np.isfinite(q))
        assert err <= 1e-6, (what, err)


def test_the_generic_fit_matches_makehuman(head):
    """On the generic head, a hair vertex tied to head vertices lands where the .mhclo
    puts it (weights and offset scaled per axis), within 1e-6 of the head's height."""
    import os
    import sys

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    sys.path.insert(0, os.path.join(root, "tools"))
    import json

    import build_proxies

    with open(os.path.join(root, "assets", "makehuman", "mh_head_index_map.json"), encoding="utf-8") as f:
        s2b = json.load(f)["skin_vertex_to_basemesh_vertex"]
    lut = {int(v): int(k) for k, v in s2b.items()}
    refs, w, off, scales = build_proxies.read_mhclo(os.path.join(root, "assets", "makehuman", "proxies", "hair",
                                                                 "short02", "short02.mhclo"))
    g = head.positions
    # short02 is tied to skin vertices only; hm08 numbering is the head's for the skin
    axis = np.array([abs(g[lut[scales[k][0]], k] - g[lut[scales[k][1]], k]) / scales[k][2] for k in range(3)])
    refs = np.vectorize(lut.get)(refs)
    want = np.einsum("pk,pkc->pc", w, g[refs]) + off * axis
    got = load_proxy("short02").positions(g)
    # except the few vertices lifted out of the skin (build_proxies.SCALP_GAP)
    err = np.linalg.norm(got - want, axis=1)
    lifted = err > 1e-6 * np.ptp(g[:, 1])
    print(f"{lifted.sum()} of {len(err)} vertices lifted, at most {err.max():.4f} model units")
    assert lifted.mean() < 0.2 and err.max() <= 0.04


@pytest.mark.parametrize("name", ["eyebrow001", "eyebrow006"])
@pytest.mark.parametrize("fap, point", [(31, "4.1"), (32, "4.2"), (33, "4.3"), (34, "4.4"), (35, "4.5"),
                                        (36, "4.6")])
def test_brows_ride_the_brow_faps(head, name, fap, point):
    """The brow hairs at a brow feature point rise by the FAP's value x ENS (5 %), up and
    down; the brow is laid onto its three feature points at build time."""
    rig = generic_rig()
    brows = load_proxy(name)
    fp0 = head.feature_point_positions()[point]
    q0 = brows.positions(head.positions)
    near = np.argsort(np.linalg.norm(q0 - fp0, axis=1))[:3]
    assert np.linalg.norm(q0[near] - fp0, axis=1).max() < 0.015 * np.ptp(head.positions[:, 1])
    for value in (300, -200):
        want = value * head.fapu.ENS0 / 1024
        q1 = brows.positions(rig.pose(fap_vector({fap: value})).positions.astype(float))
        rise = (q1 - q0)[near, 1].mean()
        print(f"{name} FAP {fap} = {value}: brow hairs rise {rise:.5f}, FAP x ENS {want:.5f}")
        assert abs(rise - want) <= 0.05 * abs(want)


def test_lashes_stay_on_the_lid_margin_through_a_blink(head):
    rig = generic_rig()
    lashes = load_proxy("eyelashes01")
    H = np.ptp(head.positions[:, 1])
    for side, fap in (("l", 19), ("r", 20)):
        contour = head.contours[f"lid_upper_{side}"]
        q0 = lashes.positions(head.positions)
        d0 = np.linalg.norm(q0[:, None] - head.positions[contour][None], axis=2).min(axis=1)
        roots = np.flatnonzero(d0 < 0.004 * H)              # lash roots on this upper lid
        assert len(roots) >= 5
        for value in (300, 700, 1000):                      # half way to a closed lid
            pose = rig.pose(fap_vector({fap: value})).positions.astype(float)
            q = lashes.positions(pose)
            d = np.linalg.norm(q[roots][:, None] - pose[contour][None], axis=2).min(axis=1)
            moved = np.linalg.norm(q[roots] - q0[roots], axis=1).mean()
            print(f"{side} lid, FAP {fap} = {value}: roots moved {100 * moved / H:.2f} % H, "
                  f"off the margin at most {100 * d.max() / H:.3f} % H")
            assert moved > 0.005 * H
            assert d.max() <= 0.006 * H


@pytest.mark.parametrize("name", HAIR)
def test_hair_never_goes_inside_the_scalp(head, heads, name):
    """No hair vertex is under the skin (a signed distance from the outer skin, the side
    its interpolated vertex normals point to: a fold's own triangle may face away) of the generic head or of a personalised one (the proxy is
    fitted to it: ``Look.proxies(head)``), and none deeper than 0.1 % of the head's
    height in a pose (the skin under the fringe moves with the brows)."""
    t = scalp_triangles(head.positions, head.part_triangles("skin"), head.material, MATERIALS["skin"])
    H = np.ptp(head.positions[:, 1])
    fitted = Look(hair=name).proxies(heads["model"])[0]
    assert fitted.name == name
    unfitted = load_proxy(name)
    for what, pos in heads.items():
        if what == "model":
            continue
        hair = unfitted if what == "generic" else fitted
        pos = np.asarray(pos, float)
        q = hair.positions(pos)
        signed = signed_surface_distance(q, pos, t)[0]
        signed[q[:, 1] < pos[:, 1].min()] = np.inf                  # under the neck cut: not in the head
        print(f"{name} on the {what} head: deepest {100 * signed.min() / H:.3f} % H")
        assert signed.min() >= (-0.001 * H if what == "posed" else 0.0)


@pytest.mark.parametrize("what", ["generic", "personalised"])
def test_a_fringe_hangs_in_front_of_the_lashes(head, heads, what):
    """bob01's fringe covers an eye; the lashes stand out of the lid further than the cut
    hangs there.  Fitted to a head (``Look.proxies``), every hair vertex over a lash (within
    ``LASH_REACH`` across the view) and near it in depth lies ``LASH_GAP`` in front of it."""
    from mpeg4face.decoder.face.proxies import LASH_GAP, LASH_REACH
    from scipy.spatial import cKDTree

    model = head if what == "generic" else heads["model"]
    hair, _, lashes = Look(hair="bob01").proxies(model)
    pos = model.positions
    q, lash = hair.positions(pos), lashes.positions(pos)
    over = cKDTree(lash[:, :2]).query_ball_point(q[:, :2], LASH_REACH)
    checked = 0
    for i, js in enumerate(over):
        if js:
            front = lash[js, 2].max()
            if q[i, 2] > front - 0.3:                    # the fringe, not hair behind the head
                checked += 1
                assert q[i, 2] >= front + LASH_GAP - 1e-9
    print(f"{what}: {checked} fringe vertices over the lashes")
    assert checked > 30
    # unfitted, the cut's own binding leaves some behind them (what the fit is for)
    raw = load_proxy("bob01").positions(head.positions)
    behind = [i for i, js in enumerate(cKDTree(lash[:, :2]).query_ball_point(raw[:, :2], LASH_REACH))
              if js and lash[js, 2].max() - 0.3 < raw[i, 2] < lash[js, 2].max() + LASH_GAP]
    assert what != "generic" or len(behind) > 0


@pytest.mark.parametrize("name", HAIR)
def test_hair_away_from_the_skin_does_not_swing_with_the_face(head, name):
    """Hair held away from the skin hangs from the skull: bound to skin a FAP moves, its
    offset would swing it (bob01's fringe moved 11 % of the head's height with a blink,
    16 % with a smile).  Every hair vertex further than 5 mm from the skin moves less than
    0.1 % of the head's height under blinks, brow raises, a smile and an open jaw."""
    from mpeg4face.decoder.face.proxies import NEAR_SKIN

    rig = generic_rig()
    hair = Look(hair=name).proxies(head)[0]
    rest = hair.positions(head.positions)
    t = scalp_triangles(head.positions, head.part_triangles("skin"), head.material, MATERIALS["skin"])
    _, d, _ = closest_surface_points(rest, head.positions, t)
    away = d > NEAR_SKIN
    assert away.sum() > 50
    H = np.ptp(head.positions[:, 1])
    for faps in ({"close_t_l_eyelid": 1000, "close_t_r_eyelid": 1000},
                 {"raise_l_i_eyebrow": 300, "raise_r_o_eyebrow": 300},
                 {"stretch_r_cornerlip": 600, "raise_r_cornerlip": 400, "stretch_l_cornerlip": 600},
                 {"open_jaw": 1000}):
        q = hair.positions(rig.pose(fap_vector(faps)).positions.astype(float))
        moved = np.linalg.norm(q - rest, axis=1)[away].max() / H
        print(f"{name}, {sorted(faps)}: hair away from the skin moved at most {100 * moved:.3f} % H")
        assert moved < 0.001
