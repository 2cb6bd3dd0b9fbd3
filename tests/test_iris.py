import numpy as np
import pytest
from mpeg4face.decoder.personalise.colour import rgb_to_hls
from mpeg4face.decoder.personalise.iris import estimate_iris_colour

W, H = 400, 300
SKIN = np.array([205, 160, 135])


def _face(iris_rgb, left_open=1.0, right_open=1.0, seed=0):
    """A synthetic photo: skin, two almond eyes (sclera, iris, pupil, a highlight),
    each lid opening a fraction of the iris diameter; and their texture coordinates."""
    rng = np.random.default_rng(seed)
    img = np.empty((H, W, 3))
    img[:] = SKIN
    yy, xx = np.mgrid[0:H, 0:W]
    tex = {}
    r_iris = 16.0
    for side, cx, opening in (("left", 270.0, left_open), ("right", 130.0, right_open)):
        cy = 130.0
        half_w = r_iris / 0.19 / 2                                  # eye width ~ iris / 0.19
        half_h = r_iris * opening
        eye = ((xx - cx) / half_w) ** 2 + ((yy - cy) / max(half_h, 0.5)) ** 2 <= 1
        img[eye] = (235, 230, 225)
        d = np.hypot(xx - cx, yy - cy)
        iris = eye & (d <= r_iris)
        noise = rng.normal(0, 10, (H, W, 1))
        img[iris] = np.clip(np.asarray(iris_rgb) + noise[iris], 0, 255)
        img[eye & (d <= r_iris * 0.35)] = (12, 10, 10)
        img[eye & (np.hypot(xx - cx - 5, yy - cy + 5) <= 2.5)] = (255, 255, 255)
        pupil, up, lo, c1, c2 = (("3.5", "3.1", "3.3", "3.7", "3.11") if side == "left"
                                 else ("3.6", "3.2", "3.4", "3.8", "3.12"))
        uv = lambda x, y: (x / W, 1 - y / H)                         # noqa: E731
        tex[pupil] = uv(cx, cy)
        tex[up], tex[lo] = uv(cx, cy - half_h), uv(cx, cy + half_h)
        tex[c1], tex[c2] = uv(cx + half_w, cy), uv(cx - half_w, cy)
    return img.astype(np.uint8), tex


@pytest.mark.parametrize("rgb", [(60, 100, 170), (70, 120, 60), (110, 70, 40), (120, 120, 125), (150, 110, 60)])
def test_known_iris_colours_are_found(rgb):
    img, tex = _face(rgb)
    est = estimate_iris_colour(img, tex)
    want = rgb_to_hls(np.asarray(rgb) / 255.0)
    got = est.hls
    if want[2] > 0.1:                                               # a hue to speak of
        dh = abs((got[0] - want[0] + 0.5) % 1.0 - 0.5)
        assert dh < 0.03, (got, want)
    assert abs(got[1] - want[1]) < 0.06, (got, want)
    assert abs(got[2] - want[2]) < 0.12, (got, want)
    assert np.abs(est.color_srgb * 255 - rgb).max() < 25


def test_the_more_open_eye_is_sampled():
    img, tex = _face((60, 100, 170), left_open=0.35, right_open=1.0)
    est = estimate_iris_colour(img, tex)
    assert est.eye == "right"
    assert est.openness["right"] > est.openness["left"]
    img, tex = _face((60, 100, 170), left_open=1.0, right_open=0.3)
    assert estimate_iris_colour(img, tex).eye == "left"


def test_a_nearly_closed_eye_still_gives_the_colour_of_the_open_one():
    # the right eye is closed to a slit: sampling it would give skin and lashes
    img, tex = _face((70, 120, 60), left_open=1.0, right_open=0.1)
    est = estimate_iris_colour(img, tex)
    assert est.eye == "left"
    assert abs((est.hls[0] - rgb_to_hls(np.array([70, 120, 60]) / 255.0)[0] + 0.5) % 1 - 0.5) < 0.03


def test_without_pupils_there_is_no_estimate():
    img, tex = _face((60, 100, 170))
    for k in ("3.5", "3.6"):
        tex.pop(k)
    assert estimate_iris_colour(img, tex) is None
