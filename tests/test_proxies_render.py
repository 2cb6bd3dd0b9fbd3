"""Hair drawn for real (EGL): it covers the scalp without holes, as the head turns."""
import numpy as np
import pytest
from mpeg4face.decoder.face.proxies import BARE, Look


@pytest.fixture(scope="module")
def renderers(gl_context):
    from mpeg4face.render.offscreen import OffscreenRenderer

    bald = OffscreenRenderer((256, 256), look=BARE, ctx=gl_context)
    return {samples: (OffscreenRenderer((256, 256), samples=samples, look=Look(hair="short02"), ctx=bald.ctx), bald)
            for samples in (4, 0)}


@pytest.mark.parametrize("samples", [4, 0])          # alpha to coverage; two passes
@pytest.mark.parametrize("view", ["front", "three-quarter", "left"])
def test_hair_covers_the_scalp_without_holes(renderers, head, view, samples):
    hair, bald = renderers[samples]
    cam = bald.camera(view)
    a = hair.render(camera=cam, positions=head.positions).astype(float)
    b = bald.render(camera=cam, positions=head.positions).astype(float)
    # the scalp: skin pixels of the bald head above the hairline (feature point 11.1)
    # level on screen, leaving a margin at the silhouette
    H, W = b.shape[:2]
    top = cam.project(np.array([head.feature_point_positions()["11.1"]]), (W, H))[0, 1]
    backdrop = bald.render(camera=cam, positions=head.positions + 1000.0).astype(float)
    covered = np.abs(b - backdrop).max(axis=2) > 12
    from scipy.ndimage import binary_erosion

    scalp = binary_erosion(covered, iterations=4)
    scalp[int(top) - 6:] = False
    assert scalp.sum() > 150
    # hair (dark) wherever the bald head shows its scalp, and no pixel of the backdrop
    lum = a.mean(axis=2)
    through = np.abs(a - backdrop).max(axis=2) <= 12
    print(f"{view}: scalp pixels {scalp.sum()}, mean luminance bald {b.mean(axis=2)[scalp].mean():.0f} "
          f"with hair {lum[scalp].mean():.0f}, backdrop showing {through[scalp].sum()}")
    assert through[scalp].sum() == 0
    assert lum[scalp].mean() < 0.6 * b.mean(axis=2)[scalp].mean()
    assert np.percentile(lum[scalp], 95) < 0.9 * np.median(b.mean(axis=2)[scalp])


HAIR_FRAMES = [("hair_neutral_three-quarter_256.png", None, 0, "three-quarter"),
               ("hair_head_turn_f12_256.png", "head_turn", 12, "front"),
               ("hair_blink_f17_256.png", "blink", 17, "front")]


@pytest.mark.parametrize("name, sample, frame, view", HAIR_FRAMES)
def test_hair_frames_match_their_references(renderers, name, sample, frame, view):
    """The default look, neutral, in a head turn and in a blink, against reference
    renders (tools/update_test_references.py), with tolerances."""
    import os
    import sys

    from conftest import load_png

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    sys.path.insert(0, os.path.join(root, "tools"))
    from update_test_references import hair_renderer, render_fap_frame

    bald = renderers[4][1]
    r = hair_renderer(ctx=bald.ctx)
    try:
        img = render_fap_frame(r, sample, frame, view) if sample else r.render(view=view)
        plain = render_fap_frame(bald, sample, frame, view) if sample else bald.render(view=view)
    finally:
        r.release()
    ref = load_png(os.path.join(root, "tests", "data", name))
    d = np.abs(img.astype(int) - ref.astype(int))
    print(f"{name}: mean difference {d.mean():.2f}, 99th percentile {np.percentile(d, 99):.0f}")
    assert d.mean() < 2.0 and np.percentile(d, 99) < 40
    # and the hair shows: much of the image differs from the bald head's
    assert (np.abs(img.astype(int) - plain.astype(int)).max(axis=2) > 40).mean() > 0.05
