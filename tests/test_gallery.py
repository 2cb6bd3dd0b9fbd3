"""The viseme and expression contact sheet."""
import os

import numpy as np
from conftest import DATA, load_png, run_cli


def test_gallery_matches_its_reference(tmp_path):
    out = tmp_path / "sheet.png"
    proc = run_cli("gallery", "--out", str(out), "--tile", "96")
    assert proc.returncode == 0, proc.stderr
    img = load_png(str(out)).astype(int)
    ref = load_png(os.path.join(DATA, "gallery_generic_96.png")).astype(int)
    assert img.shape == ref.shape == (3 * (96 + 22), 8 * 96, 3)
    d = np.abs(img - ref)
    assert d.mean() < 1.5 and np.percentile(d, 99.5) < 60, d.mean()
    # the tiles differ from each other: every viseme and expression changes the face
    tiles = [img[r * 118:r * 118 + 96, c * 96:(c + 1) * 96] for r in range(3) for c in range(8)]
    none, neutral = tiles[0], tiles[16]
    for k in list(range(1, 15)) + list(range(17, 23)):
        base = none if k < 15 else neutral
        assert np.abs(tiles[k] - base).mean() > 0.4, k
