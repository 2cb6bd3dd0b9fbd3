"""The skull's outline is smooth from the front and in profile (the coarse skull
triangles are refined at draw time, render.refine): no corner along it turns sharply."""
import numpy as np
import pytest
from mpeg4face.decoder.face.proxies import BARE

#: the outline is followed in chords of 4 degrees of arc; a corner is a turn between two
#: chords that stands out from the turns beside it (a smooth outline turns evenly, more
#: where it curves more; a facet's corner turns at one point and hardly between): the
#: most a turn may exceed the mean of its neighbours, degrees (refined: 3.7 front, 6.1 in
#: profile at the back of the crown; unrefined 13.4 and 17.8)
MAX_CORNER = 7.0


def outline_radii(img, bg, centre, angles, r_max):
    """Sub-pixel distance from ``centre`` (x, y pixels) to the head's outline along each
    direction: coverage (the image's departure from the backdrop, relative to the skin
    just inside) integrated along the ray."""
    diff = np.abs(img.astype(float) - bg.astype(float)).max(axis=2)
    out = []
    for a in angles:
        d = np.array([np.cos(a), np.sin(a)])
        steps = np.arange(0, r_max, 0.25)
        pts = centre[None] + steps[:, None] * d[None]
        x, y = pts[:, 0], pts[:, 1]
        ok = (x >= 0) & (y >= 0) & (x < img.shape[1] - 1) & (y < img.shape[0] - 1)
        xi, yi = np.floor(x[ok]).astype(int), np.floor(y[ok]).astype(int)
        fx, fy = x[ok] - xi, y[ok] - yi
        v = (diff[yi, xi] * (1 - fx) * (1 - fy) + diff[yi, xi + 1] * fx * (1 - fy) + diff[yi + 1, xi] * (1 - fx) * fy
             + diff[yi + 1, xi + 1] * fx * fy)
        inside = np.flatnonzero(v > 0.5 * v[:40].max())
        edge = inside[-1]                                   # last sample still clearly on the head
        ref = v[max(edge - 12, 0)]                          # the skin 3 px inside
        cov = np.clip(v[edge - 12:edge + 24] / max(ref, 1e-6), 0, 1)
        out.append(steps[max(edge - 12, 0)] + 0.25 * cov.sum())
    return np.array(out)


def turning(radii, angles, centre):
    pts = centre[None] + radii[:, None] * np.c_[np.cos(angles), np.sin(angles)]
    seg = np.diff(pts, axis=0)
    ang = np.arctan2(seg[:, 1], seg[:, 0])
    return np.degrees(np.abs((np.diff(ang) + np.pi) % (2 * np.pi) - np.pi))


@pytest.fixture(scope="module")
def renders(head, gl_context):
    from mpeg4face.render.offscreen import OffscreenRenderer
    from mpeg4face.render.scene import HeadScene

    r = OffscreenRenderer((512, 512), look=BARE, ctx=gl_context)
    out = {}
    for smooth in (True, False):
        r.scene.release()
        r.scene = HeadScene(r.ctx, head, BARE, smooth_skull=smooth)
        for view in ("front", "left"):
            cam = r.camera(view)
            img = r.render(camera=cam, positions=head.positions)
            bg = r.render(camera=cam, positions=head.positions + 1000.0)
            top = cam.project(np.array([head.feature_point_positions()["11.4"]]), (512, 512))[0]
            ear = cam.project(np.array([head.feature_point_positions()["10.1"]]), (512, 512))[0]
            out[smooth, view] = (img, bg, top, ear)
    r.release()
    return out


@pytest.mark.parametrize("view", ["front", "left"])
def test_the_skull_outline_has_no_corners(renders, view):
    result = {}
    for smooth in (True, False):
        img, bg, top, ear = renders[smooth, view]
        # the centre: below the crown, at the ears' height; the arc above the ears
        centre = np.array([top[0], ear[1]])
        angles = np.radians(np.arange(-160, -19, 4.0)) if view == "front" else np.radians(np.arange(-175, -4, 4.0))
        radii = outline_radii(img, bg, centre, angles, 400)
        result[smooth] = turning(radii, angles, centre)
    corner = {k: (t[1:-1] - 0.5 * (t[:-2] + t[2:])).max() for k, t in result.items()}
    print(f"{view}: sharpest corner {corner[True]:.1f} degrees refined, {corner[False]:.1f} unrefined "
          f"(turns up to {result[True].max():.1f} and {result[False].max():.1f})")
    assert corner[True] <= MAX_CORNER
    assert corner[False] > MAX_CORNER                   # the measure sees the facets
