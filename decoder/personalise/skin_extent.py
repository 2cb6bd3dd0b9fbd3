"""Using the photo beyond the feature points' hull wherever it shows skin.

The texture fit trusts the photo inside the hull of the feature points' texture
coordinates.  With few points (a pupil-to-chin set, no hairline, no ears) that hull ends
at the brows and the cheeks, and the forehead, temples and the cheeks towards the ears
took a flat fill colour: a mask on a mannequin.  The photo shows more skin than that, and
the expanded triangulation already maps every vertex into it, so:

1. **A skin model** from the photo inside the hull: the median CIELAB chroma (a*, b*)
   and lightness, with a robust spread (1.48 x the median absolute deviation).
2. **Skin pixels** around the hull, out to :data:`REACH` of the hull's size: chroma
   within :data:`CHROMA_SIGMAS` robust spreads and lightness within
   :data:`LIGHTNESS_SIGMAS` of the model, inside the photo.  Hair, headwear, background
   and dark glasses frames fail one of the two; a skin-toned frame is found as ridges
   around the eyes (:func:`glasses_frame`) and left out as well.
   Above the hairline when the FDP gives it (11.1-11.3: hair there, however skin-like
   blond hair looks) and under the jaw line (2.14, 2.1, 2.13: collars, shadow) nothing
   is taken.
3. **Only skin joined to the face**: small specks are opened away and only the skin
   regions that touch the hull's inside are kept, so a skin-coloured wall far off is
   not pasted on the skull.
4. **A soft edge**: the kept region fades out over the last third of the reach and is
   blurred by a third of the hull's feather, and it only ever adds trust to the hull's
   own mask.

Where the photo is not trusted, the texture fit's fill continues the trusted photo's
colours outwards (a normalised convolution), fading to the skin's median colour far away.
"""
from __future__ import annotations

import numpy as np

from .colour import srgb_to_lab

__all__ = ["REACH", "glasses_frame", "skin_extension"]

#: how far beyond the hull skin may be taken, as a fraction of the hull's size
REACH = 0.6
CHROMA_SIGMAS = 2.5
LIGHTNESS_SIGMAS = 2.5


#: glasses: ridges this many times the skin's own (its median on the lower face), at a
#: scale of this fraction of the hull's size, around the eyes
FRAME_RIDGE = 3.0
FRAME_SCALE = 0.012
#: the search zone around each eye: an ellipse of these multiples of the eye's half width
FRAME_ZONE = (3.0, 2.0)


def glasses_frame(img: np.ndarray, gx: np.ndarray, gy: np.ndarray, eyes: list, lower_face: np.ndarray,
                  size: float, px_per_canvas: float) -> np.ndarray:
    """Where a glasses frame can be found around the eyes, ``(H, W)`` bool on the canvas.

    A frame is a thin band (rims, the bridge, the arms towards the ears) that a colour
    test passes when it is skin-toned.  It is found as ridges of the CIELAB channels (the
    Hessian's larger eigenvalue, at :data:`FRAME_SCALE` of the hull's size) stronger than
    :data:`FRAME_RIDGE` times the skin's own texture on ``lower_face`` (a (H, W) bool:
    the lower face between the mouth corners, under the nose), inside an ellipse around each eye (``eyes``: ``(centre (2,),
    half width)`` in photo pixels; ``gx``, ``gy``: photo coordinates of the canvas
    pixels), in pieces at least as long as an eye is wide.  Wrinkles there go with it:
    they are left to the fill, never painted where the frame was."""
    from scipy.ndimage import binary_dilation, gaussian_filter, label

    s = max(1.0, FRAME_SCALE * size / px_per_canvas)
    zone = np.zeros(img.shape[:2], bool)
    longest = 0.0
    for centre, half in eyes:
        zone |= ((gx - centre[0]) / (FRAME_ZONE[0] * half)) ** 2 + ((gy - centre[1]) / (FRAME_ZONE[1] * half)) ** 2 < 1
        longest = max(longest, 2.0 * half / px_per_canvas)
    if not zone.any() or not lower_face.any():
        return np.zeros(img.shape[:2], bool)

    def box(mask):
        # the mask's bounding box with a margin for the filters (canvas index slices)
        rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
        m = int(np.ceil(4 * s))
        return (slice(max(rows[0] - m, 0), rows[-1] + m + 1), slice(max(cols[0] - m, 0), cols[-1] + m + 1))

    def ridges(crop):
        lab = srgb_to_lab(img[crop])
        out = []
        for c in range(3):
            x = lab[..., c]
            xx = gaussian_filter(x, s, order=(0, 2))
            yy = gaussian_filter(x, s, order=(2, 0))
            xy = gaussian_filter(x, s, order=(1, 1))
            mean = (xx + yy) / 2
            rad = np.sqrt(((xx - yy) / 2) ** 2 + xy ** 2)
            out.append(np.maximum(np.abs(mean + rad), np.abs(mean - rad)))
        return out

    # computed on the eyes' box and the lower face's only
    zb, lb = box(zone), box(lower_face)
    ref = [np.median(r[lower_face[lb]]) for r in ridges(lb)]
    ridge = np.zeros(img.shape[:2])
    ridge[zb] = np.max([r / max(f, 1e-6) for r, f in zip(ridges(zb), ref)], axis=0)
    strong = (ridge > FRAME_RIDGE) & zone
    labels, n = label(strong, structure=np.ones((3, 3)))
    if n == 0:
        return strong
    ys, xs = np.nonzero(labels)
    lab_of = labels[ys, xs]
    x_lo = np.full(n + 1, np.inf)
    x_hi = np.full(n + 1, -np.inf)
    y_lo = np.full(n + 1, np.inf)
    y_hi = np.full(n + 1, -np.inf)
    np.minimum.at(x_lo, lab_of, xs)
    np.maximum.at(x_hi, lab_of, xs)
    np.minimum.at(y_lo, lab_of, ys)
    np.maximum.at(y_hi, lab_of, ys)
    extent = np.maximum(x_hi - x_lo, y_hi - y_lo) + 1
    long = extent >= longest
    long[0] = False
    return binary_dilation(long[labels], iterations=max(1, round(s)))


def skin_extension(img: np.ndarray, inside: np.ndarray, outside_px: np.ndarray, in_photo: np.ndarray,
                   size: float, feather: float, allowed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(trust (H, W) in [0, 1], skin-like (H, W) bool)`` on a canvas grid: how far the
    photo may be trusted beyond the hull, and which pixels look like the face's skin.

    ``img``: (H, W, 3) sRGB in [0, 1], the photo on the canvas grid; ``inside``: (H, W)
    bool, the hull's inside (where the skin model is learnt); ``outside_px``: (H, W)
    signed distance to the hull in photo pixels (> 0 outside); ``in_photo``: (H, W)
    bool; ``size``, ``feather``: the hull's size and feather, photo pixels; ``allowed``:
    (H, W) bool, where skin may be taken at all (not above a given hairline, not under
    the jaw)."""
    from scipy.ndimage import binary_opening, gaussian_filter, label

    h, w = inside.shape
    L = srgb_to_lab(img)
    sample = L[inside & in_photo]
    if len(sample) < 50:
        return np.zeros((h, w)), np.zeros((h, w), bool)
    if len(sample) > 20000:
        sample = sample[np.random.default_rng(0).choice(len(sample), 20000, replace=False)]
    med = np.median(sample, axis=0)
    spread = 1.48 * np.median(np.abs(sample - med), axis=0) + np.array([1.0, 0.5, 0.5])
    chroma = np.sqrt(((L[..., 1] - med[1]) / spread[1]) ** 2 + ((L[..., 2] - med[2]) / spread[2]) ** 2)
    light = np.abs(L[..., 0] - med[0]) / spread[0]
    reach = REACH * size
    skin = (chroma < CHROMA_SIGMAS) & (light < LIGHTNESS_SIGMAS) & in_photo & (outside_px < reach)
    if allowed is not None:
        skin &= allowed
    skin = binary_opening(skin, iterations=2)
    labels, n = label(skin | (inside & in_photo))
    if n == 0:
        return np.zeros((h, w)), np.zeros((h, w), bool)
    touching = np.unique(labels[inside & in_photo])
    keep = np.isin(labels, touching[touching > 0]) & skin
    fade = np.clip((reach - outside_px) / (reach / 3.0), 0.0, 1.0)
    trust = gaussian_filter(keep.astype(float), max(1.0, feather / 3.0)) * fade
    trust = np.where(outside_px > 0, trust, 0.0)             # inside the hull the hull's own mask rules
    skinlike = (chroma < CHROMA_SIGMAS) & (light < LIGHTNESS_SIGMAS) & in_photo
    return np.clip(trust, 0.0, 1.0), skinlike
