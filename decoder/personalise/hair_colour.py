"""Hair and eyebrow colours from a face photo, for the hair and brow meshes.

The photo's feature-point texture coordinates place the face.  The hair is sampled
above the hairline: a patch centred over the eyes, one and a quarter face-thirds above
the brows, or 0.3 face-thirds above the hairline's top (11.1) when the photo marks it
higher than that (a face third is the nose base to chin distance, 9.15 or the nostrils to 2.1, or,
without those, 1.3 times the pupils' distance from the brows), as wide as the eyes are
apart.  When that patch looks like the forehead (colour within ΔE 12 of the skin just
above the brows) the person is taken to be bald or the photo to show no hair there, and
no colour is given; nor when the patch is not of one colour (its pixels a mean ΔE
of more than 25 from its colour: headwear, a badge).  The brows are sampled in a box under each brow's top (4.3, 4.4) from
its inner to its outer corner; the darkest 35 % of those pixels are the hairs.  Each
colour is taken in HLS as for the iris: the saturation-weighted circular mean hue with
the median lightness and saturation of the pixels kept.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .colour import hls_to_rgb, rgb_to_hls, srgb_to_lab, srgb_to_linear

__all__ = ["HairColours", "estimate_hair_colours"]

#: a hair patch closer than this (CIELAB ΔE) to the forehead skin is skin, not hair
SKIN_DELTA_E = 12.0
#: a patch whose pixels lie further than this (mean CIELAB ΔE) from its colour is
#: not hair (a hat with its badge, a patterned background): no colour is taken from it
MAX_SPREAD = 25.0


@dataclass
class HairColours:
    hair: np.ndarray | None        # (3,) linear RGB, or None when the photo shows no hair
    brows: np.ndarray | None       # (3,) linear RGB, or None without brow points
    notes: tuple[str, ...] = ()


def _px(uv, shape):
    h, w = shape[:2]
    return np.array([uv[0] * w, (1.0 - uv[1]) * h])


def _box(img, x0, x1, y0, y1):
    h, w = img.shape[:2]
    xa, xb = int(max(0, np.floor(min(x0, x1)))), int(min(w, np.ceil(max(x0, x1)) + 1))
    ya, yb = int(max(0, np.floor(min(y0, y1)))), int(min(h, np.ceil(max(y0, y1)) + 1))
    if xb - xa < 2 or yb - ya < 2:
        return np.zeros((0, 3))
    return img[ya:yb, xa:xb, :3].reshape(-1, 3).astype(np.float64) / 255.0


def _hls_colour(px: np.ndarray) -> np.ndarray:
    """sRGB pixels (P, 3) -> one sRGB colour, in HLS as for the iris."""
    hls = rgb_to_hls(px)
    w = hls[:, 2] + 1e-6
    ang = 2 * np.pi * hls[:, 0]
    hue = (np.arctan2((w * np.sin(ang)).sum(), (w * np.cos(ang)).sum()) / (2 * np.pi)) % 1.0
    return np.clip(hls_to_rgb(np.array([hue, np.median(hls[:, 1]), np.median(hls[:, 2])])), 0.0, 1.0)


def estimate_hair_colours(image: np.ndarray, tex_coords: dict) -> HairColours:
    """``image``: ``(H, W, 3)`` uint8 sRGB; ``tex_coords``: label -> (u, v), v up."""
    img = np.asarray(image)
    px = {k: _px(v, img.shape) for k, v in tex_coords.items()}
    notes = []
    brows = None
    keep = []
    for inner, top, outer in (("4.1", "4.3", "4.5"), ("4.2", "4.4", "4.6")):
        if not all(k in px for k in (inner, top, outer)):
            continue
        xs = [px[inner][0], px[outer][0]]
        height = max(abs(px[inner][1] - px[top][1]), abs(px[outer][1] - px[top][1]), 2.0) + \
            0.12 * abs(xs[1] - xs[0])
        keep.append(_box(img, xs[0], xs[1], px[top][1], px[top][1] + height))
    if keep:
        allpx = np.concatenate(keep)
        if len(allpx) >= 8:
            lum = allpx @ np.array([0.2126, 0.7152, 0.0722])
            dark = allpx[lum <= np.quantile(lum, 0.35)]
            brows = srgb_to_linear(_hls_colour(dark))
            notes.append(f"eyebrow colour from {len(dark)} photo pixels")
    hair = None
    tops = [px[k] for k in ("4.1", "4.2", "4.3", "4.4") if k in px]
    pupils = [px[k] for k in ("3.5", "3.6") if k in px]
    if tops and len(pupils) == 2:
        brow_y = float(np.mean([t[1] for t in tops]))
        centre_x = float(np.mean([p[0] for p in pupils]))
        eyes_apart = float(abs(pupils[0][0] - pupils[1][0]))
        nose = next((px[k] for k in ("9.15", "9.1", "9.2") if k in px), None)
        if nose is not None and "2.1" in px:
            third = abs(px["2.1"][1] - nose[1])
        else:
            third = 1.3 * abs(np.mean([p[1] for p in pupils]) - brow_y) * 2.0
        # a face third and a quarter above the brows, or higher: just above the hairline
        # when the photo marks it (11.1) high (a point placed low is not trusted)
        hy = brow_y - 1.25 * third
        if "11.1" in px:
            hy = min(hy, px["11.1"][1] - 0.3 * third)
        patch = _box(img, centre_x - 0.5 * eyes_apart, centre_x + 0.5 * eyes_apart, hy - 0.12 * third,
                     hy + 0.12 * third)
        forehead = _box(img, centre_x - 0.3 * eyes_apart, centre_x + 0.3 * eyes_apart, brow_y - 0.45 * third,
                        brow_y - 0.25 * third)
        if len(patch) >= 8 and len(forehead) >= 8:
            colour = _hls_colour(patch)
            skin = _hls_colour(forehead)
            de = float(np.linalg.norm(srgb_to_lab(colour) - srgb_to_lab(skin)))
            spread = float(np.mean(np.linalg.norm(srgb_to_lab(patch) - srgb_to_lab(colour), axis=1)))
            if spread > MAX_SPREAD:
                notes.append(f"no hair colour: the photo above the hairline is not of one colour (a mean ΔE "
                             f"{spread:.0f} from its colour: headwear?)")
            elif de >= SKIN_DELTA_E:
                hair = srgb_to_linear(colour)
                notes.append(f"hair colour from {len(patch)} photo pixels above the hairline (ΔE {de:.0f} from "
                             "the forehead)")
            else:
                notes.append(f"no hair colour: the photo above the hairline looks like the forehead (ΔE {de:.0f})")
    return HairColours(hair, brows, tuple(notes))
