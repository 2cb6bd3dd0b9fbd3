"""Finding the iris colour in a face photo (Escher, Pandzic & Magnenat-Thalmann, 3.4).

The photo's feature-point texture coordinates locate both eyes: the pupil (3.5, 3.6),
the inner lid centres (3.1/3.3, 3.2/3.4) and the corners (3.7/3.11, 3.8/3.12).  The more
open eye (lid opening over eye width) shows more of its iris, so it is sampled: pixels
in a ring around the pupil (from 0.45 to 0.9 of the iris radius, which is about 0.19 of
the eye's width) and between the lids.  In HLS, the darkest (pupil, lashes) and the
brightest (highlights, sclera) are dropped; the colour is the saturation-weighted
circular mean hue with the median lightness and saturation.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .colour import hls_to_rgb, rgb_to_hls, srgb_to_linear

__all__ = ["IrisEstimate", "estimate_iris_colour", "EYES"]

#: side -> (pupil, upper lid, lower lid, corner, corner)
EYES = {"left": ("3.5", "3.1", "3.3", "3.7", "3.11"), "right": ("3.6", "3.2", "3.4", "3.8", "3.12")}
#: iris radius / eye width (about 5.9 mm over 30 mm)
IRIS_PER_EYE_WIDTH = 0.19


@dataclass
class IrisEstimate:
    color_srgb: np.ndarray        # (3,) sRGB in [0, 1]
    color_linear: np.ndarray      # (3,) linear RGB
    hls: np.ndarray               # (3,) hue (turns), lightness, saturation of the sRGB colour
    eye: str                      # "left" or "right": the eye that was sampled
    openness: dict                # side -> lid opening / eye width (None when unknown)
    samples: int                  # pixels the colour comes from


def _px(uv, shape):
    h, w = shape[:2]
    return np.array([uv[0] * w, (1.0 - uv[1]) * h])


def estimate_iris_colour(image: np.ndarray, tex_coords: dict) -> IrisEstimate | None:
    """``image``: ``(H, W, 3)`` uint8 sRGB; ``tex_coords``: label -> (u, v), v up.  None
    when neither pupil has texture coordinates or no usable pixel is found."""
    img = np.asarray(image)
    openness: dict = {}
    geometry = {}
    for side, (pupil, up, lo, c1, c2) in EYES.items():
        if pupil not in tex_coords:
            continue
        centre = _px(tex_coords[pupil], img.shape)
        width = None
        if c1 in tex_coords and c2 in tex_coords:
            width = float(np.linalg.norm(_px(tex_coords[c1], img.shape) - _px(tex_coords[c2], img.shape)))
        lids = None
        if up in tex_coords and lo in tex_coords:
            lids = (_px(tex_coords[up], img.shape)[1], _px(tex_coords[lo], img.shape)[1])
        opening = abs(lids[1] - lids[0]) if lids else None
        openness[side] = opening / width if opening is not None and width else None
        if width:
            radius = IRIS_PER_EYE_WIDTH * width
        elif opening:
            radius = 0.55 * opening
        else:
            radius = 0.01 * max(img.shape[:2])
        geometry[side] = (centre, max(radius, 1.0), lids)
    if not geometry:
        return None
    order = sorted(geometry, key=lambda s: -(openness.get(s) or 0.0))
    for side in order:
        est = _sample(img, *geometry[side])
        if est is not None:
            hls, n = est
            srgb = hls_to_rgb(hls)
            return IrisEstimate(srgb, srgb_to_linear(srgb), hls, side, openness, n)
    return None


def _sample(img, centre, radius, lids):
    h, w = img.shape[:2]
    r_out = 0.9 * radius
    x0, x1 = int(np.floor(centre[0] - r_out)), int(np.ceil(centre[0] + r_out)) + 1
    y0, y1 = int(np.floor(centre[1] - r_out)), int(np.ceil(centre[1] + r_out)) + 1
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if x1 <= x0 or y1 <= y0:
        return None
    yy, xx = np.mgrid[y0:y1, x0:x1]
    d = np.hypot(xx + 0.5 - centre[0], yy + 0.5 - centre[1])
    keep = (d >= 0.45 * radius) & (d <= r_out)
    if lids is not None:
        top, bottom = min(lids), max(lids)
        pad = 0.1 * (bottom - top)
        keep &= (yy + 0.5 >= top + pad) & (yy + 0.5 <= bottom - pad)
    px = img[y0:y1, x0:x1][keep].astype(np.float64) / 255.0
    if len(px) < 3:
        return None
    hls = rgb_to_hls(px)
    lo, hi = np.quantile(hls[:, 1], [0.15, 0.9])
    ok = (hls[:, 1] >= max(lo, 0.04)) & (hls[:, 1] <= min(hi, 0.92))
    if ok.sum() < 3:
        ok = np.ones(len(hls), bool)
    hls = hls[ok]
    wgt = hls[:, 2] + 1e-6
    ang = hls[:, 0] * 2 * np.pi
    hue = (np.arctan2((np.sin(ang) * wgt).sum(), (np.cos(ang) * wgt).sum()) / (2 * np.pi)) % 1.0
    return np.array([hue, np.median(hls[:, 1]), np.median(hls[:, 2])]), int(ok.sum())
