"""A photo with few feature points textures more than the points' hull: wherever the
photo shows skin joined to the face (forehead, temples, cheeks towards the ears), not
hair, headwear or background; the completion meets it without a step."""
import os

import numpy as np
import pytest
from mpeg4face.decoder.face.head import load_generic_head
from mpeg4face.decoder.fdp.definition import read_fdp
from mpeg4face.decoder.personalise.pipeline import personalise
from mpeg4face.decoder.personalise.colour import srgb_to_lab as lab

SAMPLE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "samples", "grace_hopper.json")


def _texel(head, selection):
    """Median atlas colour (sRGB in [0, 1]) of the render vertices of head vertices ``selection``."""
    tex = head.texture
    rv = np.flatnonzero(np.isin(tex.vertex, np.flatnonzero(selection)))
    ah, aw = tex.atlas.shape[:2]
    uv = tex.uv[rv]
    cols = tex.atlas[np.clip((uv[:, 1] * ah).astype(int), 0, ah - 1), np.clip((uv[:, 0] * aw).astype(int), 0, aw - 1)]
    return np.median(cols / 255.0, axis=0)


def _regions(fdp, head):
    img = fdp.texture.astype(float) / 255
    H, W = img.shape[:2]
    px = {k: np.array([u * W, (1 - v) * H]) for k, (u, v) in fdp.texture_coords.items()}
    brow_y = np.mean([px[k][1] for k in ("4.1", "4.2", "4.3", "4.4")])
    third = abs(px["2.1"][1] - px["9.15"][1])
    cx = (px["3.5"][0] + px["3.6"][0]) / 2
    photo = {
        "forehead": img[int(brow_y - 0.3 * third):int(brow_y - 0.12 * third), int(cx - 0.25 * third):int(cx + 0.25 * third)],
        "cheek": img[int(px["9.15"][1] - 10):int(px["9.15"][1] + 10), int(px["2.13"][0] - 25):int(px["2.13"][0] - 5)],
    }
    fp = head.feature_point_positions()
    p = head.positions
    skin = np.zeros(len(p), bool)
    skin[head.part("skin")] = True
    top = max(fp["4.3"][1], fp["4.4"][1])
    model = {
        "forehead": skin & (p[:, 1] > top + 0.1) & (p[:, 1] < top + 0.25) & (np.abs(p[:, 0]) < 0.25)
        & (p[:, 2] > fp["4.1"][2] - 0.1),
        "cheek": skin & (np.abs(p[:, 0]) > 0.55) & (np.abs(p[:, 0]) < 0.7) & (p[:, 1] > fp["9.15"][1])
        & (p[:, 1] < fp["3.5"][1]) & (p[:, 2] > 0.8),
    }
    return photo, model


@pytest.fixture(scope="module")
def heads():
    import mpeg4face.decoder.personalise.skin_extent as ext

    fdp = read_fdp(SAMPLE)
    generic = load_generic_head()
    out = {"extended": personalise(generic, fdp).head}
    keep = ext.skin_extension
    ext.skin_extension = lambda img, inside, *a, **k: (np.zeros(inside.shape), np.ones(inside.shape, bool))
    try:
        out["hull only"] = personalise(generic, fdp).head
    finally:
        ext.skin_extension = keep
    return fdp, out


def test_the_photo_is_used_beyond_the_points(heads):
    fdp, out = heads
    assert len(fdp.points) < 30
    de = {}
    for name, head in out.items():
        photo, model = _regions(fdp, head)
        for region in ("forehead", "cheek"):
            assert model[region].sum() >= 8
            got = lab(_texel(head, model[region]))
            want = lab(np.median(photo[region].reshape(-1, 3), axis=0))
            de[name, region] = float(np.linalg.norm(got - want))
    print({k: round(v, 1) for k, v in de.items()})
    assert de["extended", "forehead"] <= 10 and de["extended", "cheek"] <= 10
    assert de["hull only", "forehead"] > de["extended", "forehead"] + 5    # the forehead above the brows gained


def test_no_step_where_the_photo_ends(heads, gl_context):
    """Along lines crossing the photo's border on the forehead and the temples of the
    front render, no jump between neighbouring pixels exceeds the photo's own local
    contrast (the 99th percentile of neighbouring differences on its face)."""
    from mpeg4face.decoder.face.proxies import BARE
    from mpeg4face.render.offscreen import OffscreenRenderer

    fdp, out = heads
    head = out["extended"]
    img = fdp.texture.astype(float)
    H, W = img.shape[:2]
    px = {k: np.array([u * W, (1 - v) * H]) for k, (u, v) in fdp.texture_coords.items()}
    x0, x1 = int(px["3.6"][0]), int(px["3.5"][0])
    y0, y1 = int(px["3.5"][1]), int(px["8.1"][1])
    face = img[y0:y1, x0:x1]
    contrast = np.percentile(np.abs(np.diff(face, axis=0)).max(axis=2), 99)
    r = OffscreenRenderer((512, 512), head=head, look=BARE, ctx=gl_context)
    cam = r.camera("front")
    shot = r.render(camera=cam).astype(float)
    r.release()
    fp = head.feature_point_positions()
    jumps = []
    for label in ("4.3", "4.4", "4.5", "4.6"):
        x, y, _ = cam.project(np.array([fp[label]]), (512, 512))[0]
        line = shot[int(y) - 90:int(y) - 5, int(x)]           # upwards from the brow over the forehead
        jumps.append(np.abs(np.diff(line, axis=0)).max())
    print(f"largest jump {max(jumps):.0f} (photo's local contrast {contrast:.0f})")
    assert max(jumps) <= contrast


def test_the_glasses_frame_is_no_skin(heads):
    """Grace Hopper wears skin-toned glasses.  Their rims above the eyes pass the colour
    test, and used as skin they drew a line over the temples: they are found (ridges near
    the eyes) over most of the width above each eye, and the photo's trust stays off them
    beyond the points' hull."""
    import mpeg4face.decoder.personalise.skin_extent as ext

    fdp, _ = heads
    seen = {}
    keep_frame, keep_extension = ext.glasses_frame, ext.skin_extension

    def frame(img, gx, gy, *a, **k):
        seen["frame"] = keep_frame(img, gx, gy, *a, **k)
        seen["gx"], seen["gy"] = gx, gy
        return seen["frame"]

    def extension(*a, **k):
        seen["trust"], skinlike = keep_extension(*a, **k)
        return seen["trust"], skinlike

    ext.glasses_frame, ext.skin_extension = frame, extension
    try:
        personalise(load_generic_head(), fdp)
    finally:
        ext.glasses_frame, ext.skin_extension = keep_frame, keep_extension
    img = fdp.texture
    H, W = img.shape[:2]
    px = {k: np.array([u * W, (1 - v) * H]) for k, (u, v) in fdp.texture_coords.items()}
    gx, gy, found, trust = seen["gx"], seen["gy"], seen["frame"], seen["trust"]
    for outer, inner, pupil in (("4.5", "4.1", "3.5"), ("4.6", "4.2", "3.6")):
        lo, hi = sorted((px[outer][0], px[inner][0]))
        band = (gx > lo) & (gx < hi) & (gy > px[pupil][1] - 40) & (gy < px[pupil][1] - 10)
        cols = np.unique(np.nonzero(band)[1])
        covered = np.mean([found[:, c][band[:, c]].any() for c in cols])
        print(f"rim above {pupil}: found over {100 * covered:.0f} % of the brow's width")
        assert covered > 0.6
    print(f"{found.sum()} frame pixels; trust on them: median {np.median(trust[found]):.2f}, "
          f"95th percentile {np.percentile(trust[found], 95):.2f}")
    assert found.sum() > 500
    assert np.percentile(trust[found], 95) < 0.5
