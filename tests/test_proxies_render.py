"""Hair drawn for real (EGL): it covers the scalp without holes, as the head turns."""
import numpy as np
import pytest
from mpeg4face.decoder.face.proxies import BARE, Look


@pytest.fixture(scope="module")
def renderers():
    from mpeg4face.render.offscreen import OffscreenRenderer

    bald = OffscreenRenderer((256, 256), look=BARE)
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
