"""Hair and brow colours taken from a face photo (for the hair and brow meshes)."""
import numpy as np
import pytest
from mpeg4face.decoder.personalise.colour import linear_to_srgb, rgb_to_hls
from mpeg4face.decoder.personalise.colour import srgb_to_lab as _lab
from mpeg4face.decoder.personalise.hair_colour import estimate_hair_colours

SKIN = np.array([0.85, 0.66, 0.55])
HAIR = np.array([0.45, 0.27, 0.12])
BROW = np.array([0.25, 0.16, 0.09])


def _photo(hair=HAIR, with_hairline=False):
    """A 400x500 portrait: skin face, hair above y = 110, brows at y 190-200."""
    h, w = 500, 400
    img = np.ones((h, w, 3)) * SKIN
    img[:110] = hair
    img[188:200, 120:180] = BROW
    img[188:200, 220:280] = BROW
    rng = np.random.default_rng(0)
    img = np.clip(img + rng.normal(0, 0.02, img.shape), 0, 1)
    px = {"3.5": (250, 240), "3.6": (150, 240), "4.1": (220, 190), "4.3": (250, 188), "4.5": (280, 192),
          "4.2": (180, 190), "4.4": (150, 188), "4.6": (120, 192), "9.15": (200, 330), "2.1": (200, 460)}
    if with_hairline:
        px["11.1"] = (200, 125)
    uv = {k: (x / w, 1 - y / h) for k, (x, y) in px.items()}
    return (img * 255).round().astype(np.uint8), uv


@pytest.mark.parametrize("with_hairline", [False, True])
def test_hair_and_brows_are_found(with_hairline):
    img, uv = _photo(with_hairline=with_hairline)
    est = estimate_hair_colours(img, uv)
    assert est.hair is not None and est.brows is not None
    for got, want in ((est.hair, HAIR), (est.brows, BROW)):
        de = np.linalg.norm(_lab(linear_to_srgb(got)) - _lab(want))
        print(f"ΔE {de:.1f}")
        assert de < 6


def test_no_hair_colour_from_a_bald_photo():
    img, uv = _photo(hair=SKIN)
    est = estimate_hair_colours(img, uv)
    assert est.hair is None and any("forehead" in n for n in est.notes)


def test_missing_points_give_no_colour():
    img, uv = _photo()
    est = estimate_hair_colours(img, {k: v for k, v in uv.items() if not k.startswith(("3.", "4."))})
    assert est.hair is None and est.brows is None


def test_the_astronaut_sample_has_light_brown_hair():
    import os

    from mpeg4face.decoder.fdp.definition import read_fdp

    fdp = read_fdp(os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "samples",
                                "astronaut.json"))
    est = estimate_hair_colours(fdp.texture, fdp.texture_coords)
    h, l, s = rgb_to_hls(linear_to_srgb(est.hair))
    print(f"hair HLS {h:.3f} {l:.2f} {s:.2f}")
    assert 0.04 < h < 0.15 and 0.35 < l < 0.7 and s > 0.15          # a warm, mid-light brown


def test_no_hair_colour_from_headwear():
    """A hat with a badge above the hairline (black, half of it in gold braid) is not
    hair: no colour, and the note says why.  Plain hair still gives one."""
    img, uv = _photo()
    hat = img.copy()
    hat[:110] = (20, 20, 25)
    hat[:110:4] = (200, 160, 60)                           # gold braid, two rows in four
    hat[1:110:4] = (210, 170, 70)
    est = estimate_hair_colours(hat, uv)
    assert est.hair is None and any("not of one colour" in n for n in est.notes)
    assert est.brows is not None
    assert estimate_hair_colours(img, uv).hair is not None


def test_the_hopper_sample_gives_no_hair_colour_under_her_hat():
    import os

    from mpeg4face.decoder.fdp.definition import read_fdp

    fdp = read_fdp(os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "samples",
                                "grace_hopper.json"))
    est = estimate_hair_colours(fdp.texture, fdp.texture_coords)
    assert est.hair is None and any("headwear" in n for n in est.notes)
