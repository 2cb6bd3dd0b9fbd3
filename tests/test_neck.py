"""A clean neck: whatever the feature points or a calibration mesh do to the neck, the
cut stays planar and smooth, and its cap faces away from every view preset."""
import json

import numpy as np
import pytest
from mpeg4face.decoder.fdp.definition import format_fdp_json, read_fdp
from mpeg4face.decoder.fdp.obj import write_obj
from mpeg4face.decoder.personalise.neck import neck_loop
from mpeg4face.decoder.personalise.pipeline import personalise

CASES = [(3, "scan"), (6, "scan"), (3, "face scan"), (6, "points")]


def _fdp(tmp_path, identities, seed, kind):
    idn = identities.make_identity(seed)
    if kind == "points":
        return identities.make_fdp(idn, seed)
    scan = identities.make_scan(idn, seed) if kind == "scan" else identities.make_face_scan(idn, seed)
    write_obj(tmp_path / "scan.obj", scan.positions, scan.triangles, {"scan": (0, len(scan.positions))})
    doc = json.loads(format_fdp_json(identities.make_fdp(idn, seed)))
    doc["calibration_mesh"] = "scan.obj"
    (tmp_path / "p.json").write_text(json.dumps(doc))
    return read_fdp(tmp_path / "p.json")


@pytest.fixture(scope="module")
def heads(head, identities, tmp_path_factory):
    from mpeg4face.decoder.personalise import neck

    out = {}
    for seed, kind in CASES:
        fdp = _fdp(tmp_path_factory.mktemp(f"neck{seed}"), identities, seed, kind)
        out[seed, kind] = personalise(head, fdp).head
    # the same scans without the clean-up, for the measure
    keep = neck.clean_neck_cut
    neck.clean_neck_cut = lambda generic, positions: np.array(positions, float)
    try:
        for seed, kind in CASES[:2]:
            fdp = _fdp(tmp_path_factory.mktemp(f"raw{seed}"), identities, seed, kind)
            out[seed, "raw"] = personalise(head, fdp).head
    finally:
        neck.clean_neck_cut = keep
    return out


@pytest.mark.parametrize("seed, kind", CASES)
def test_the_cut_is_planar_and_horizontal(head, heads, seed, kind):
    loop, cap_rim, centre = neck_loop(head)
    cut = heads[seed, kind].positions[np.r_[loop, cap_rim, centre]]
    c = cut.mean(axis=0)
    normal = np.linalg.svd(cut - c)[2][2]
    off = np.abs((cut - c) @ normal).max()
    print(f"{kind} {seed}: off the plane {off:.1e}, normal {normal.round(4)}")
    assert off <= 1e-6 and abs(abs(normal[1]) - 1) < 1e-9
    assert np.abs(cut[:len(loop)] - cut[len(loop):2 * len(loop)]).max() <= 1e-9     # the cap closes the rim


def _rim_height_profile(h, view, ctx):
    """The rim's screen height along the neck in a profile render: the lowest head pixel
    of each column (sub-pixel, from the coverage), over the neck's middle 80 %."""
    from mpeg4face.decoder.face.proxies import BARE
    from mpeg4face.render.offscreen import OffscreenRenderer

    r = OffscreenRenderer((512, 512), head=h, look=BARE, ctx=ctx)
    cam = r.camera(view)
    img = r.render(camera=cam, positions=h.positions).astype(float)
    bg = r.render(camera=cam, positions=h.positions + 1000.0).astype(float)
    r.release()
    diff = np.abs(img - bg).max(axis=2)
    loop = neck_loop(h)[0]
    px = cam.project(h.positions[loop], (512, 512))
    x0, x1 = px[:, 0].min(), px[:, 0].max()
    cols = np.arange(int(x0 + 0.1 * (x1 - x0)), int(x1 - 0.1 * (x1 - x0)))
    ys = []
    for x in cols:
        col = diff[:, x]
        inside = np.flatnonzero(col > 0.5 * col.max())
        low = inside[-1]
        ref = col[low - 3]
        ys.append(low - 3 + np.clip(col[low - 3:low + 6] / max(ref, 1e-6), 0, 1).sum())
    return cols, np.array(ys)


#: the most the cut's edge may bend between neighbouring 4-pixel steps in the profile
#: render (second difference, pixels): a smooth edge bends gently, a saw-tooth at once
MAX_BEND = 1.0


def test_the_cut_looks_smooth_in_profile(heads, gl_context):
    """In profile the planar cut is a smooth curve (the lower half of the ellipse the
    horizontal rim makes from a camera a little above it); without the clean-up the
    scan's ragged border shows as a saw-tooth."""
    bend = {}
    for seed, kind in [(3, "scan"), (6, "scan"), (3, "face scan"), (3, "raw"), (6, "raw")]:
        _, ys = _rim_height_profile(heads[seed, kind], "left", gl_context)
        y4 = ys[::4]
        bend[seed, kind] = np.abs(y4[2:] - 2 * y4[1:-1] + y4[:-2]).max()
        print(f"{kind} {seed}: the cut's edge bends by up to {bend[seed, kind]:.2f} px per step")
    for key, v in bend.items():
        if key[1] != "raw":
            assert v <= MAX_BEND, key
    assert max(bend[3, "raw"], bend[6, "raw"]) > 2 * MAX_BEND


@pytest.mark.parametrize("seed, kind", CASES)
def test_no_view_preset_sees_the_cap(head, heads, seed, kind):
    from mpeg4face.render.camera import frame_head

    h = heads[seed, kind]
    _, cap_rim, centre = neck_loop(head)
    cap = np.isin(h.triangles, np.r_[cap_rim, centre]).all(axis=1)
    t = h.triangles[cap]
    p = h.positions
    n = np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]])
    for view in ("front", "left", "right", "three-quarter"):
        eye = frame_head(p, view).position
        facing = np.einsum("ij,ij->i", n, eye[None] - p[t].mean(axis=1))
        assert np.all(facing < 0), view
