"""Make the eye and mouth pictures that textured heads concatenate onto their texture.

A photo shows neither the eyeballs' hidden parts nor the inside of the mouth, so a
textured head takes them from two pictures made here (procedurally: the project's
own, MIT):

* ``eye.png``: one eyeball seen along its gaze axis, in polar form: the centre is the
  gaze axis and the distance from it is the angle from the axis (``theta_max`` at the
  picture's inscribed circle).  Sclera, limbal ring, iris fibres and the pupil.  The iris
  is a neutral blue-grey that the decoder recolours to the colour found in the photo.
* ``mouth.png``: four strips - teeth, gums, tongue, mouth cavity - each mapped onto its
  part by ``decoder.texture_fit`` (teeth and gums around the dental arch, the tongue
  from above, the cavity from the front).

``texture_parts.json`` records the layout.  Run from the repository root:
``python tools/make_texture_parts.py``.
"""
from __future__ import annotations

import json
import math
import os
import sys

import numpy as np
from PIL import Image

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "decoder", "personalise", "data", "texture")

EYE_SIZE = 256
THETA_MAX = math.radians(70.0)
MOUTH_W, MOUTH_H = 512, 256
#: strips of the mouth picture: name -> (y0, y1) rows
MOUTH_STRIPS = {"teeth": (0, 96), "gum": (96, 144), "tongue": (144, 224), "cavity": (224, 256)}


def _srgb(linear):
    c = np.clip(linear, 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1 / 2.4) - 0.055)


def _noise(shape, scale, seed):
    """Smooth value noise in [0, 1] (bilinear upsampling of random values)."""
    rng = np.random.default_rng(seed)
    h, w = shape
    gh, gw = max(2, int(h / scale) + 2), max(2, int(w / scale) + 2)
    g = rng.random((gh, gw))
    y = np.linspace(0, gh - 1.001, h)
    x = np.linspace(0, gw - 1.001, w)
    y0, x0 = y.astype(int), x.astype(int)
    fy, fx = (y - y0)[:, None], (x - x0)[None, :]
    fy, fx = fy * fy * (3 - 2 * fy), fx * fx * (3 - 2 * fx)
    a = g[y0][:, x0]
    b = g[y0][:, x0 + 1]
    c = g[y0 + 1][:, x0]
    d = g[y0 + 1][:, x0 + 1]
    return a * (1 - fy) * (1 - fx) + b * (1 - fy) * fx + c * fy * (1 - fx) + d * fy * fx


def eye_picture(iris_angle: float, pupil_angle: float) -> np.ndarray:
    n = EYE_SIZE
    yy, xx = np.mgrid[0:n, 0:n]
    x = (xx + 0.5) / n * 2 - 1
    y = 1 - (yy + 0.5) / n * 2
    r = np.hypot(x, y)
    theta = r * THETA_MAX
    phi = np.arctan2(y, x)
    ri, rp = iris_angle, pupil_angle
    # sclera: warm white, greyer and pinker towards the corners, a few soft veins
    sclera = np.stack([0.66, 0.62, 0.58], -1)[None, None, :] * np.ones((n, n, 1))
    edge = np.clip((theta - ri) / (THETA_MAX - ri), 0, 1)[..., None]
    sclera = sclera * (1 - 0.25 * edge) + np.array([0.06, 0.0, 0.0]) * edge
    veins = (np.sin(phi * 9 + 4 * _noise((n, n), 40, 1)) > 0.985) * edge[..., 0] ** 2 * 0.15
    sclera[..., 1:] *= (1 - veins)[..., None]
    # iris: radial fibres, darker limbal ring, lighter collarette near the pupil
    t = np.clip((theta - rp) / max(ri - rp, 1e-6), 0, 1)          # 0 pupil edge .. 1 limbus
    fib = 0.8 + 0.2 * np.sin(phi * 47 + 5 * _noise((n, n), 24, 2)) * (0.6 + 0.4 * np.sin(phi * 13))
    base = np.array([0.16, 0.22, 0.30])
    iris = base[None, None, :] * fib[..., None] * (0.55 + 0.45 * (1 - t) ** 0.5)[..., None]
    collar = np.exp(-((t - 0.28) / 0.08) ** 2)[..., None]
    iris = iris + collar * np.array([0.07, 0.07, 0.06]) * 0.8
    limbus = np.clip((t - 0.82) / 0.18, 0, 1)[..., None]
    iris = iris * (1 - 0.6 * limbus)
    aa = 1.5 / n * THETA_MAX
    w_iris = np.clip((ri - theta) / aa + 0.5, 0, 1)[..., None]
    w_pupil = np.clip((rp - theta) / aa + 0.5, 0, 1)[..., None]
    col = sclera * (1 - w_iris) + iris * w_iris
    col = col * (1 - w_pupil) + np.array([0.012, 0.012, 0.014]) * w_pupil
    return (np.round(_srgb(col) * 255)).astype(np.uint8)


def mouth_picture() -> np.ndarray:
    h, w = MOUTH_H, MOUTH_W
    img = np.zeros((h, w, 3))
    x = (np.arange(w) + 0.5) / w
    # teeth: u runs around the arch (0 = right end, 0.5 = front, 1 = left end); v from the
    # biting edge (top of the strip) to the gum line (bottom)
    y0, y1 = MOUTH_STRIPS["teeth"]
    v = ((np.arange(y1 - y0) + 0.5) / (y1 - y0))[:, None]
    # tooth widths shrink from the incisors to the molars: 16 teeth along the arch
    s = np.abs(x - 0.5) * 2
    k = x * 16                                                         # 16 teeth along the arch
    edge = np.abs(np.sin(np.pi * k))[None, :]
    gap = np.clip((0.12 - edge) / 0.12, 0, 1) * (0.35 + 0.65 * v)
    ivory = np.array([0.72, 0.68, 0.58])
    tooth = ivory * (0.85 + 0.15 * (1 - v))[..., None] * (1 - 0.35 * gap)[..., None]
    tooth = tooth * (1 - 0.45 * s ** 2)[None, :, None]                   # darker towards the molars
    tooth[..., 2] *= 1 - 0.1 * v
    img[y0:y1] = tooth
    # gums
    y0, y1 = MOUTH_STRIPS["gum"]
    gum = np.array([0.52, 0.16, 0.15]) * (0.9 + 0.1 * _noise((y1 - y0, w), 12, 3))[..., None]
    img[y0:y1] = gum
    # tongue: u across, v from tip (top) to back (bottom); a central groove, papillae noise
    y0, y1 = MOUTH_STRIPS["tongue"]
    vv = ((np.arange(y1 - y0) + 0.5) / (y1 - y0))[:, None]
    groove = np.exp(-((x - 0.5) / 0.03) ** 2)[None, :] * 0.25
    pap = _noise((y1 - y0, w), 3, 4) * 0.15
    tongue = np.array([0.55, 0.20, 0.20]) * (1 - groove - pap + 0.07)[..., None] * (1 - 0.4 * vv)[..., None]
    img[y0:y1] = tongue
    # cavity: dark red, darker towards the middle (the throat)
    y0, y1 = MOUTH_STRIPS["cavity"]
    c = np.abs(x - 0.5) * 2
    img[y0:y1] = (np.array([0.20, 0.05, 0.05]) * (0.55 + 0.45 * c)[:, None])[None, :, :]
    return (np.round(_srgb(img) * 255)).astype(np.uint8)


def main() -> int:
    sys.path.insert(0, ROOT)
    from mpeg4face.decoder.face.head import load_generic_head

    head = load_generic_head()
    iris = math.asin(head.iris_radius / head.eye_radius)
    pupil = math.asin(head.pupil_radius / head.eye_radius)
    os.makedirs(OUT, exist_ok=True)
    Image.fromarray(eye_picture(iris, pupil)).save(os.path.join(OUT, "eye.png"), optimize=True)
    Image.fromarray(mouth_picture()).save(os.path.join(OUT, "mouth.png"), optimize=True)
    layout = {
        "about": "layout of eye.png and mouth.png (tools/make_texture_parts.py)",
        "eye": {"theta_max": THETA_MAX, "iris_angle": iris, "pupil_angle": pupil,
                "iris_base_linear_rgb": [0.16, 0.22, 0.30]},
        "mouth": {k: [a / MOUTH_H, b / MOUTH_H] for k, (a, b) in MOUTH_STRIPS.items()},
    }
    with open(os.path.join(OUT, "texture_parts.json"), "w") as fh:
        json.dump(layout, fh, indent=1)
        fh.write("\n")
    print(f"wrote {OUT}/eye.png, mouth.png, texture_parts.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
