"""Make the photo-textured FDP samples from ``samples/astronaut.png``.

The photo is NASA's portrait of Eileen Collins (public domain; the copy in scikit-image's
sample data).  Its feature points were placed by hand, in pixels of the 512x512 image
(``PIXELS`` below, read off an enlarged crop).  "Left" is the face's own left, the
image's right.  The ears are under her hair and are left out, as are the points inside
the mouth, the tongue and the back of the head: the decoder interpolates them.

The FDP's 3-D feature points are made from the same pixels (except the hairline, which
her fringe hides: those points have texture coordinates only): the generic head's points
are fitted to them by a 2-D similarity, and each given point takes the photo's x and y
with the generic head's depth (scaled alike).  The photo shows an open smile; the
3-D inner lip points are closed (each upper/lower pair meets halfway), so the neutral
face has sealed lips while its texture still maps the lips where the photo shows them.

Writes ``samples/astronaut.json`` (the JSON form) and ``samples/astronaut.wrl`` (an FDP
node with ``textureCoord`` and an ``ImageTexture`` in ``faceSceneGraph``).
"""
from __future__ import annotations

import json
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SIZE = (512, 512)

PIXELS = {
    # eyes: pupils, lids (inner centres), corners
    "3.5": (245.75, 103.0), "3.6": (203.0, 101.5),
    "3.1": (245.75, 99.5), "3.3": (245.75, 105.75), "3.2": (203.0, 98.0), "3.4": (203.0, 104.5),
    "3.7": (256.25, 102.5), "3.11": (236.25, 103.25), "3.8": (212.5, 102.5), "3.12": (193.0, 101.5),
    # eyebrows
    "4.1": (236.25, 92.0), "4.2": (213.75, 91.25), "4.3": (249.0, 90.5), "4.4": (201.0, 89.5),
    "4.5": (260.0, 93.75), "4.6": (191.25, 91.25),
    # nose
    "9.1": (235.0, 127.0), "9.2": (215.5, 126.25), "9.3": (225.0, 128.75), "9.4": (217.0, 130.0),
    "9.5": (233.0, 130.5), "9.12": (225.0, 112.0), "9.15": (225.0, 131.5),
    # outer lips
    "8.1": (224.5, 136.25), "8.2": (224.5, 155.0), "8.3": (245.0, 141.25), "8.4": (202.5, 140.0),
    "8.5": (236.25, 137.0), "8.6": (212.5, 136.75), "8.7": (236.0, 153.5), "8.8": (212.5, 153.0),
    "8.9": (221.25, 135.75), "8.10": (228.0, 135.75),
    # inner lips (the photo's smile is open)
    "2.2": (224.5, 142.5), "2.3": (224.5, 150.0), "2.4": (243.0, 140.75), "2.5": (204.5, 140.0),
    "2.6": (236.0, 142.6), "2.7": (212.5, 142.3), "2.8": (236.0, 149.0), "2.9": (212.5, 149.0),
    # chin and jaw
    "2.1": (225.0, 178.0), "2.10": (225.0, 162.0), "2.11": (236.0, 170.0), "2.12": (213.0, 170.0),
    "2.13": (262.0, 150.0), "2.14": (188.0, 150.0),
    # cheeks
    "5.1": (253.0, 141.0), "5.2": (195.0, 140.0), "5.3": (249.0, 120.0), "5.4": (200.0, 119.0),
    # hairline
    "11.1": (225.0, 78.0), "11.2": (183.0, 88.0), "11.3": (267.0, 89.0),
}
#: texture coordinates only: her fringe hides the hairline, so no 3-D point is made there
TEXTURE_ONLY = ("11.1", "11.2", "11.3")
#: inner-lip pairs closed in the 3-D points (upper, lower)
CLOSE = (("2.2", "2.3"), ("2.6", "2.8"), ("2.7", "2.9"))


def feature_points_3d(generic: dict, pixels: dict | None = None, texture_only=TEXTURE_ONLY, close=CLOSE) -> dict:
    """3-D points from photo ``pixels`` (label -> (x, y), y down; default :data:`PIXELS`)."""
    pixels = PIXELS if pixels is None else pixels
    labels = list(pixels)
    q = np.array([(x, -y) for x, y in pixels.values()])          # image y down -> up
    g = np.array([generic[k][:2] for k in labels])
    # 2-D similarity g -> q (least squares)
    mg, mq = g.mean(0), q.mean(0)
    a, b = g - mg, q - mq
    U, S, Vt = np.linalg.svd(b.T @ a)
    R = U @ np.diag([1, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    s = S.sum() / (a ** 2).sum()
    out = {}
    for k, (x, y) in zip(labels, q):
        if k not in texture_only:
            out[k] = [float(x), float(y), float(s * generic[k][2])]
    for up, lo in close:
        mid = (out[up][1] + out[lo][1]) / 2
        out[up][1] = out[lo][1] = mid
        out[lo][2] = out[up][2]
    return out


def main() -> int:
    sys.path.insert(0, ROOT)
    from mpeg4face.decoder.face import tables
    from mpeg4face.decoder.face.head import load_generic_head

    generic = load_generic_head().feature_point_positions()
    pts = feature_points_3d(generic)
    tex = {k: [round(x / SIZE[0], 5), round(1 - y / SIZE[1], 5)] for k, (x, y) in PIXELS.items()}
    doc = {"about": "Eileen Collins (NASA portrait, public domain): feature points placed by hand "
                    "(tools/make_texture_sample.py)",
           "feature_points": {k: [round(c, 3) for c in v] for k, v in pts.items()},
           "texture": {"image": "astronaut.png", "coords": tex}}
    with open(os.path.join(ROOT, "samples", "astronaut.json"), "w") as fh:
        json.dump(doc, fh, indent=1)
        fh.write("\n")
    rows, trows = [], []
    for label in tables.feature_point_labels():
        p = pts.get(label)
        rows.append("      " + (" ".join(f"{c:.3f}" for c in p) if p else "-10000 -10000 -10000") + f",  # {label}")
        t = tex.get(label)
        trows.append("      " + (f"{t[0]:.5f} {t[1]:.5f}" if t else "-10000 -10000") + f",  # {label}")
    wrl = ("#VRML V2.0 utf8\n# Eileen Collins (NASA portrait, public domain); tools/make_texture_sample.py\n"
           "FDP {\n  featurePointsCoord Coordinate {\n    point [\n" + "\n".join(rows) + "\n    ]\n  }\n"
           "  textureCoord TextureCoordinate {\n    point [\n" + "\n".join(trows) + "\n    ]\n  }\n"
           "  faceSceneGraph [\n    Shape {\n      appearance Appearance {\n"
           "        texture ImageTexture { url \"astronaut.png\" }\n      }\n    }\n  ]\n"
           "  useOrthoTexture FALSE\n}\n")
    with open(os.path.join(ROOT, "samples", "astronaut.wrl"), "w") as fh:
        fh.write(wrl)
    print("wrote samples/astronaut.json, samples/astronaut.wrl")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
