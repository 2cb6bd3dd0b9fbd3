"""Texturing a head from a photo and its feature-point texture coordinates.

Escher, Pandzic & Magnenat-Thalmann, "Facial deformations for MPEG-4", sections 3.2 and
3.4, with the choices this decoder makes where the paper is terse:

1. **Projection.**  Every vertex of the (personalised) head and every feature point is
   projected onto the head's vertical cylinder (:mod:`.cylindrical`): ``(u, v) =
   (radius * azimuth, height)``.  With ``useOrthoTexture`` the projection is the
   orthographic front view ``(x, y)`` instead.
2. **Expanded triangulation.**  The projected feature points that have texture
   coordinates are Delaunay-triangulated after adding copies, so that every vertex
   falls inside a triangle: the points shifted left and right by one period of the
   cylinder (for the orthographic view: mirrored about the leftmost and rightmost
   points), then all of these mirrored about the highest point (filling the skull) and
   about the lowest (filling the neck).  A copy's texture coordinates continue the
   affine fit of texture coordinates to projected positions, so the mapping is
   continuous everywhere and exact at the given points.
3. **Texture coordinates** of each vertex are the barycentric combination of its
   triangle's.  Triangles across the back of the head, where the azimuth wraps, take
   their corners from the same side of the wrap; the renderer splits the vertices there.
4. **Completion.**  The photo is trusted only inside the hull of the feature points'
   texture coordinates (fading out over a band along its edge).  Outside it - the back
   of the head, the skull, the neck, or past the photo's edge - the texture is the
   photo's own skin colour, the median of patches on the cheeks and forehead, so
   nothing shows stretched background or hair.  An eye picture, recoloured to the iris
   colour found in the photo (:mod:`.iris`), and a mouth-interior picture are
   concatenated below it: the eyeballs and the teeth, gums, tongue and mouth cavity are
   mapped onto those.

The result is a :class:`~.head.HeadTexture`: one atlas image, texture coordinates per
render vertex, and which head vertex each render vertex copies.
"""
from __future__ import annotations

import functools
import json
import time
from dataclasses import dataclass
from importlib import resources

import numpy as np
from scipy.spatial import ConvexHull, Delaunay, QhullError

from ..errors import InputError
from ..face.head import MATERIALS, HeadModel, HeadTexture
from .colour import hls_to_rgb, linear_to_srgb, rgb_to_hls, srgb_to_linear
from .cylindrical import head_cylinder
from .degenerate import lstsq, svd
from .iris import estimate_iris_colour

__all__ = ["ExpandedTriangulation", "expanded_triangulation", "fit_texture", "load_texture_parts",
           "recolour_eye", "texture_labels", "MIN_TEXTURE_POINTS"]

MIN_TEXTURE_POINTS = 4
GUTTER = 4                 # pixels between atlas regions (mipmaps must not bleed)
MAX_CANVAS = 4096          # the photo part of the atlas is scaled down beyond this
FEATHER = 0.15             # the photo fades out inside its hull over this fraction of the hull size
BLEND_SIGMA = 0.08         # blur (fraction of the hull size) of the fill around the photo
FINE_FILL = 0.02           # the fill's small scale, for narrow gaps in the trusted skin (fraction of the hull size)
#: chart ids of the atlas regions
PHOTO, CAVITY, SOCKET, TEETH_UPPER, TEETH_LOWER, TONGUE, EYE = range(7)
CHARTS = ("photo", "cavity", "socket", "teeth_upper", "teeth_lower", "tongue", "eye")


@functools.cache
def load_texture_parts() -> dict:
    """The eye and mouth pictures (``decoder/personalise/data/texture``) and their layout."""
    from PIL import Image

    folder = resources.files(__package__).joinpath("data", "texture")
    out = json.loads(folder.joinpath("texture_parts.json").read_text("utf-8"))
    for name in ("eye", "mouth"):
        with folder.joinpath(f"{name}.png").open("rb") as fh:
            arr = np.asarray(Image.open(fh).convert("RGB"), np.uint8)
        arr.setflags(write=False)
        out[f"{name}_picture"] = arr
    return out


def texture_labels(head: HeadModel, tex_coords: dict) -> list[str]:
    """Labels whose texture coordinates drive the skin mapping: points on the skin or the
    pupils (not 7.1 inside the neck, 11.5 above the scalp, teeth or tongue)."""
    fps = head.feature_points
    out = []
    for label in fps.labels:
        if label not in tex_coords or label == "11.5":
            continue
        part = fps.parts[fps.index(label)]
        if part == "skin" or label in ("3.5", "3.6"):
            out.append(label)
    return out


# --------------------------------------------------------------------------- triangulation

@dataclass
class ExpandedTriangulation:
    points: np.ndarray          # (K, 2) projected positions, originals first
    tex: np.ndarray             # (K, 2) their texture coordinates
    n_original: int
    delaunay: Delaunay

    def interpolate(self, q: np.ndarray) -> np.ndarray:
        """Texture coordinates at projected positions ``q`` (M, 2): barycentric in the
        enclosing triangle; a point outside the (expanded) hull takes the value at the
        closest point of the hull."""
        q = np.asarray(q, float)
        out = np.empty((len(q), 2))
        s = self.delaunay.find_simplex(q)
        inside = s >= 0
        if inside.any():
            T = self.delaunay.transform[s[inside]]
            b = np.einsum("mij,mj->mi", T[:, :2], q[inside] - T[:, 2])
            w = np.c_[b, 1 - b.sum(1)]
            out[inside] = np.einsum("mk,mkc->mc", w, self.tex[self.delaunay.simplices[s[inside]]])
        if (~inside).any():
            out[~inside] = self._nearest_on_hull(q[~inside])
        return out

    def covers(self, q: np.ndarray) -> np.ndarray:
        return self.delaunay.find_simplex(np.asarray(q, float)) >= 0

    def _nearest_on_hull(self, q):
        e = self.delaunay.convex_hull                   # (E, 2) point indices
        a, b = self.points[e[:, 0]], self.points[e[:, 1]]
        d = b - a
        t = np.clip(np.einsum("mec,ec->me", q[:, None, :] - a[None], d) / np.maximum((d * d).sum(1), 1e-30), 0, 1)
        c = a[None] + t[..., None] * d[None]
        k = np.argmin(((c - q[:, None, :]) ** 2).sum(-1), axis=1)
        tk = t[np.arange(len(q)), k][:, None]
        return (1 - tk) * self.tex[e[k, 0]] + tk * self.tex[e[k, 1]]


def expanded_triangulation(points: np.ndarray, tex: np.ndarray, period: float | None = None) -> ExpandedTriangulation:
    """Delaunay triangulation of ``points`` (n, 2) with copies that cover the whole
    projection plane (see the module docstring): shifted by ``+-period`` (cylindrical
    projection) or mirrored about the leftmost/rightmost point (``period=None``,
    orthographic), then mirrored about the highest and the lowest point.  ``tex`` (n, 2)
    are the points' texture coordinates; copies continue their affine fit."""
    P = np.asarray(points, float)
    T = np.asarray(tex, float)
    A = lstsq(np.c_[P, np.ones(len(P))], T, "the feature points' projection", min_rows=3)
    L = A[:2]                                           # d(tex) = d(point) @ L

    def copy(Q):
        return Q, T + (Q - P) @ L

    sets = [(P, T)]
    if period is not None:
        for du in (-period, period):
            sets.append(copy(P + (du, 0.0)))
    else:
        lo, hi = P[:, 0].min(), P[:, 0].max()
        for c in (lo, hi):
            sets.append(copy(np.c_[2 * c - P[:, 0], P[:, 1]]))
    row_P = np.concatenate([s[0] for s in sets])
    row_T = np.concatenate([s[1] for s in sets])
    out_P, out_T = [row_P], [row_T]
    base_P = np.tile(P, (len(sets), 1))
    base_T = np.tile(T, (len(sets), 1))
    for c in (P[:, 1].max(), P[:, 1].min()):
        Q = np.c_[row_P[:, 0], 2 * c - row_P[:, 1]]
        out_P.append(Q)
        out_T.append(row_T + (Q - row_P) @ L)
    allP, allT = np.concatenate(out_P), np.concatenate(out_T)
    # mirrored copies of points on a mirror line coincide with them: keep the first
    scale = max(np.ptp(allP, axis=0).max(), 1e-12)
    key = np.round(allP / (scale * 1e-9)).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    first = np.sort(first)
    del base_P, base_T
    try:
        tri = Delaunay(allP[first])
    except QhullError as exc:
        raise ValueError(f"the texture feature points cannot be triangulated ({str(exc).splitlines()[0]})") from None
    return ExpandedTriangulation(allP[first], allT[first], len(P), tri)


# --------------------------------------------------------------------------- pictures

def recolour_eye(picture: np.ndarray, layout: dict, iris_linear: np.ndarray) -> np.ndarray:
    """The eye picture with its iris turned to ``iris_linear`` (linear RGB): hue set,
    saturation and lightness scaled so that their iris means match, the fibre pattern
    kept.  Pixels outside the iris are unchanged."""
    n = picture.shape[0]
    yy, xx = np.mgrid[0:n, 0:n]
    r = np.hypot((xx + 0.5) / n * 2 - 1, 1 - (yy + 0.5) / n * 2)
    theta = r * layout["theta_max"]
    aa = 1.5 / n * layout["theta_max"]
    w = np.clip((layout["iris_angle"] - theta) / aa + 0.5, 0, 1) * np.clip((theta - layout["pupil_angle"]) / aa + 0.5, 0, 1)
    src = picture.astype(np.float64) / 255.0
    hls = rgb_to_hls(src)
    core = w > 0.99
    target = rgb_to_hls(linear_to_srgb(np.asarray(iris_linear, float)))
    mean_l = max(np.mean(hls[core, 1]), 1e-3)
    mean_s = max(np.mean(hls[core, 2]), 1e-3)
    new = np.stack([np.full(hls.shape[:2], target[0]),
                    np.clip(hls[..., 1] * target[1] / mean_l, 0, 1),
                    np.clip(hls[..., 2] * target[2] / mean_s, 0, 1)], -1)
    out = src * (1 - w[..., None]) + hls_to_rgb(new) * w[..., None]
    return np.round(np.clip(out, 0, 1) * 255).astype(np.uint8)


def _skin_colour(image, hull_px, tex_px_of):
    """Median linear colour of small patches on the cheeks and forehead (or, without
    those points, of the middle of the feature-point hull)."""
    h, w = image.shape[:2]
    size = np.ptp(hull_px, axis=0).max()
    r = max(1.5, 0.03 * size)
    centres = [tex_px_of[k] for k in ("5.1", "5.2", "5.3", "5.4") if k in tex_px_of]
    if "4.1" in tex_px_of and "4.2" in tex_px_of and "11.1" in tex_px_of:
        brow = (tex_px_of["4.1"] + tex_px_of["4.2"]) / 2
        centres.append(brow + 0.4 * (tex_px_of["11.1"] - brow))
    if not centres:
        centres = [hull_px.mean(0)]
        r = max(1.5, 0.1 * size)
    px = []
    for c in centres:
        x0, x1 = int(max(c[0] - r, 0)), int(min(c[0] + r, w - 1)) + 1
        y0, y1 = int(max(c[1] - r, 0)), int(min(c[1] + r, h - 1)) + 1
        if x1 > x0 and y1 > y0:
            px.append(image[y0:y1, x0:x1].reshape(-1, 3))
    if not px:
        return np.array([0.55, 0.38, 0.30])
    return np.median(srgb_to_linear(np.concatenate(px) / 255.0), axis=0)


def _hull_signed_distance(hull_px: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Signed distance (pixels; > 0 outside) to a convex polygon, on a grid."""
    try:
        hull = ConvexHull(hull_px)
        eq = hull.equations                              # n.x + d <= 0 inside
    except QhullError:
        c = hull_px.mean(0)
        return np.hypot(xs[None, :] - c[0], ys[:, None] - c[1])
    d = np.full((len(ys), len(xs)), -np.inf)
    for nx, ny, off in eq:
        d = np.maximum(d, nx * xs[None, :] + ny * ys[:, None] + off)
    return d


# --------------------------------------------------------------------------- the fit

def _wide_blur(stack: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """A Gaussian blur (``sigma`` pixels, edges continued) of the channels of ``stack``
    (H, W, C): ``(channel 0, channels 1..)``.  A wide blur of a smooth field is taken on a
    grid coarser by a factor of about sigma / 6 (block means), then interpolated back:
    the same to a fraction of a percent, a fraction of the cost."""
    from scipy.ndimage import gaussian_filter

    h, w = stack.shape[:2]
    k = int(max(1, min(sigma // 6, h // 8, w // 8)))
    if k == 1:
        out = np.stack([gaussian_filter(stack[..., c], sigma, mode="nearest") for c in range(stack.shape[2])], -1)
        return out[..., 0], out[..., 1:]
    hh, ww = -(-h // k) * k, -(-w // k) * k
    padded = np.pad(stack, ((0, hh - h), (0, ww - w), (0, 0)), mode="edge")
    coarse = padded.reshape(hh // k, k, ww // k, k, -1).mean(axis=(1, 3))
    coarse = np.stack([gaussian_filter(coarse[..., c], sigma / k, mode="nearest") for c in range(stack.shape[2])], -1)
    # block centres sit at (i + 0.5) k - 0.5 in pixel coordinates: sample there
    from scipy.ndimage import map_coordinates

    yy = (np.arange(h) + 0.5) / k - 0.5
    xx = (np.arange(w) + 0.5) / k - 0.5
    gy, gx = np.meshgrid(yy, xx, indexing="ij")
    out = np.stack([map_coordinates(coarse[..., c], [gy, gx], order=1, mode="nearest")
                    for c in range(stack.shape[2])], -1)
    return out[..., 0], out[..., 1:]


def fit_texture(head: HeadModel, tex_coords: dict, image: np.ndarray, ortho: bool = False,
                source: str = "<texture>", coords_source: str | None = None) -> HeadTexture:
    """Texture ``head`` (neutral positions, model units) from ``image`` ((H, W, 3) uint8
    sRGB) and feature-point texture coordinates (label -> (u, v) in [0, 1], v up).
    ``source`` names the image, ``coords_source`` the file of the coordinates (the FDP)
    in error messages."""
    t0 = time.perf_counter()
    where = coords_source or source
    labels = texture_labels(head, tex_coords)
    if len(labels) < MIN_TEXTURE_POINTS:
        raise InputError(f"texture coordinates are given for {len(labels)} feature points on the face; "
                         f"at least {MIN_TEXTURE_POINTS} are needed", where)
    ih, iw = image.shape[:2]
    fp = head.feature_point_positions()
    P3 = np.array([fp[k] for k in labels])
    T = np.array([tex_coords[k] for k in labels], float)
    sv = svd(T - T.mean(axis=0), "the texture coordinates", compute_uv=False)
    if sv[-1] < 1e-4:          # (in units of the image: a spread below 1e-4 across one direction)
        raise InputError("the texture coordinates lie in one place or on one line", where)
    pos = head.positions
    if ortho:
        project, period = (lambda p: np.asarray(p)[:, :2]), None
    else:
        cyl = head_cylinder(pos)
        project, period = cyl.project, 2 * np.pi * cyl.radius
    P = project(P3)
    # a photo with parted lips: open the head's projection alike (texture lookup only)
    A = lstsq(np.c_[P, np.ones(len(P))], T, "the feature points' projection", min_rows=3)
    lip_offset = _lip_opening(head, project, dict(zip(labels, T)), A[:2])
    if lip_offset is not None:
        P = P + lip_offset[_fp_vertex(head, labels)]
    if np.ptp(P, axis=0).min() < 1e-9 * max(np.ptp(P, axis=0).max(), 1e-12):
        raise InputError("the feature points with texture coordinates lie on one line in the projection", where)
    try:
        et = expanded_triangulation(P, T, period)
    except ValueError as exc:
        raise InputError(str(exc), where) from None

    tri = np.asarray(head.triangles, np.int64)
    chart = triangle_charts(head)

    # photo chart: per-vertex texture coordinates, and the other side of the wrap
    photo_tri = chart == PHOTO
    photo_v = np.unique(tri[photo_tri])
    q = project(pos[photo_v])
    if lip_offset is not None:
        q = q + lip_offset[photo_v]
    tex_v = np.full((len(pos), 2), np.nan)
    tex_v[photo_v] = et.interpolate(q)
    seam = np.zeros((len(tri), 3), bool)
    tex_seam = np.full((len(pos), 2), np.nan)
    if period is not None:
        uq = np.full(len(pos), np.nan)
        uq[photo_v] = q[:, 0]
        cu = uq[tri[photo_tri]]
        wraps = (cu.max(1) - cu.min(1)) > period / 2
        sub = np.zeros((len(tri), 3), bool)
        sub[np.flatnonzero(photo_tri)[wraps]] = cu[wraps] < 0
        seam = sub
        sv = np.unique(tri[seam])
        if len(sv):
            qs = project(pos[sv]) + (period, 0.0)
            if lip_offset is not None:
                qs = qs + lip_offset[sv]
            tex_seam[sv] = et.interpolate(qs)

    # far from the given points the affine continuation can run far outside the photo;
    # there the texture is the skin fill anyway, so keep the canvas to a bounded margin
    tex_v = np.clip(tex_v, -0.5, 1.5)
    tex_seam = np.clip(tex_seam, -0.5, 1.5)
    # canvas: the photo region of the atlas, covering every corner's texture coordinates
    corner_tex = np.where(seam[..., None], tex_seam[tri], tex_v[tri])[photo_tri].reshape(-1, 2)
    cx = corner_tex[:, 0] * iw
    cy = (1.0 - corner_tex[:, 1]) * ih
    x_lo, x_hi = np.floor(cx.min()) - GUTTER, np.ceil(cx.max()) + GUTTER
    y_lo, y_hi = np.floor(cy.min()) - GUTTER, np.ceil(cy.max()) + GUTTER
    scale = min(1.0, MAX_CANVAS / max(x_hi - x_lo, y_hi - y_lo))
    cw, ch = int(np.ceil((x_hi - x_lo) * scale)), int(np.ceil((y_hi - y_lo) * scale))
    xs = x_lo + (np.arange(cw) + 0.5) / scale            # photo pixel coordinates of canvas pixel centres
    ys = y_lo + (np.arange(ch) + 0.5) / scale
    tex_px = {k: np.array([tex_coords[k][0] * iw, (1 - tex_coords[k][1]) * ih]) for k in tex_coords}
    hull_px = np.array([tex_px[k] for k in labels])
    skin = _skin_colour(image, hull_px, tex_px)
    skin_srgb = linear_to_srgb(skin)
    feather = max(2.0, FEATHER * np.ptp(hull_px, axis=0).max())          # photo pixels
    sd = _hull_signed_distance(hull_px, xs, ys)
    mask = np.clip(-sd / feather, 0.0, 1.0)               # 0 on the hull (the silhouette), 1 inside
    # photo pixels (nearest sample at scale 1, bilinear otherwise), 0 outside the photo
    xi = np.floor(xs).astype(int)
    yi = np.floor(ys).astype(int)
    inx = (xi >= 0) & (xi < iw)
    iny = (yi >= 0) & (yi < ih)
    mask *= iny[:, None] & inx[None, :]
    canvas = np.empty((ch, cw, 3))
    canvas[:] = skin_srgb
    if scale >= 1.0:
        sub_img = image[np.clip(yi, 0, ih - 1)][:, np.clip(xi, 0, iw - 1)].astype(np.float64) / 255.0
    else:
        from scipy.ndimage import map_coordinates
        gy, gx = np.meshgrid(ys - 0.5, xs - 0.5, indexing="ij")
        sub_img = np.stack([map_coordinates(image[..., c].astype(np.float64) / 255.0, [gy, gx], order=1, mode="nearest")
                            for c in range(3)], -1)
    # beyond the hull, the photo is used wherever it shows skin joined to the face
    from .skin_extent import glasses_frame, skin_extension

    in_photo = iny[:, None] & inx[None, :]
    inside = (sd < -feather) & in_photo
    allowed = np.ones_like(in_photo)
    gx, gy = np.meshgrid(xs, ys)
    for line, keep_below in ((("11.2", "11.1", "11.3"), True), (("2.14", "2.1", "2.13"), False)):
        pts = [tex_px[k] for k in line if k in tex_px]
        if len(pts) >= 2 or (len(pts) == 1 and line[1] in tex_px):
            pts = np.array(sorted(pts, key=lambda p: p[0]))
            yline = np.interp(gx, pts[:, 0], pts[:, 1])                # image y grows downwards
            allowed &= (gy >= yline) if keep_below else (gy <= yline)
    # a glasses frame around the eyes is no skin, however skin-toned
    eyes = [(tex_px[c], abs(tex_px[a][0] - tex_px[b][0]) / 2) for c, a, b in (("3.5", "3.7", "3.11"),
                                                                            ("3.6", "3.8", "3.12"))
            if all(k in tex_px for k in (c, a, b))]
    frame = np.zeros_like(in_photo)
    if eyes and all(k in tex_px for k in ("9.15", "2.1", "8.3", "8.4")):
        lower = ((gy > tex_px["9.15"][1]) & (gy < tex_px["2.1"][1]) & (gx > tex_px["8.4"][0])
                 & (gx < tex_px["8.3"][0]) & in_photo)
        frame = glasses_frame(sub_img, gx, gy, eyes, lower, float(np.ptp(hull_px, axis=0).max()), 1.0 / scale)
    allowed &= ~frame
    extra, skinlike = skin_extension(sub_img, inside, sd, in_photo, float(np.ptp(hull_px, axis=0).max()),
                                        feather, allowed)
    mask = np.maximum(mask, extra)
    # around the photo, the fill continues the trusted photo's own skin colours outwards
    # (a normalised convolution: the skin-like trusted pixels, blurred, over their blurred
    # weight), so the photo ends without a visible border and the fill matches it locally;
    # far off it fades to the skin's median colour
    from scipy.ndimage import gaussian_filter
    sigma = max(1.0, BLEND_SIGMA * feather / FEATHER * scale)
    wide = 3.0 * sigma
    weight = mask * skinlike
    trusted = sub_img * weight[..., None]
    den, num = _wide_blur(np.concatenate([weight[..., None], trusted], axis=-1), wide)
    reach_w = np.clip(den / 0.2, 0.0, 1.0)[..., None]
    local = num / np.maximum(den, 1e-6)[..., None]
    # a narrow gap in the trusted skin (a glasses frame's rim, a strand of hair) takes
    # the colours right beside it, not the wide fill's average (which showed as a light
    # line along a frame): the same normalised convolution at a small scale first
    fine = max(1.0, FINE_FILL * np.ptp(hull_px, axis=0).max() * scale)
    den_f = gaussian_filter(weight, fine, mode="nearest")
    num_f = np.stack([gaussian_filter(trusted[..., c], fine, mode="nearest") for c in range(3)], -1)
    near_w = np.clip(den_f / 0.3, 0.0, 1.0)[..., None]
    local = num_f / np.maximum(den_f, 1e-6)[..., None] * near_w + local * (1 - near_w)
    fill = canvas * (1 - reach_w) + local * reach_w
    canvas = sub_img * mask[..., None] + fill * (1 - mask[..., None])

    # iris colour and the eye picture
    notes = []
    est = estimate_iris_colour(image, tex_coords)
    photo = np.c_[(tex_v[:, 0] * iw - x_lo) * scale, ((1 - tex_v[:, 1]) * ih - y_lo) * scale]
    photo_seam = np.c_[(tex_seam[:, 0] * iw - x_lo) * scale, ((1 - tex_seam[:, 1]) * ih - y_lo) * scale]
    corner_px = np.where(seam[..., None], photo_seam[tri], photo[tri])
    out = assemble_texture(head, canvas, corner_px, chart, est, skin, source, notes)
    # hair and brow colours for the hair and brow meshes
    from .hair_colour import estimate_hair_colours

    hc = estimate_hair_colours(image, tex_coords)
    out.hair_color, out.brow_color = hc.hair, hc.brows
    out.notes = out.notes + hc.notes
    out.notes = out.notes + (f"texture fitted in {1e3 * (time.perf_counter() - t0):.0f} ms; "
                             f"atlas {out.atlas.shape[1]}x{out.atlas.shape[0]}",)
    return out


def triangle_charts(head: HeadModel) -> np.ndarray:
    """The atlas region (chart id) of every head triangle."""
    tri = np.asarray(head.triangles, np.int64)
    mat = head.material[tri[:, 0]]
    chart = np.full(len(tri), PHOTO)
    chart[_mouth_cavity_triangles(head, tri)] = CAVITY
    chart[mat == MATERIALS["socket"]] = SOCKET
    chart[np.isin(mat, (MATERIALS["eye"], MATERIALS["cornea"]))] = EYE
    for part, cid in (("teeth_upper", TEETH_UPPER), ("teeth_lower", TEETH_LOWER), ("tongue", TONGUE)):
        sl = head.part(part)
        chart[(tri[:, 0] >= sl.start) & (tri[:, 0] < sl.stop)] = cid
    return chart


def assemble_texture(head: HeadModel, canvas: np.ndarray, corner_px: np.ndarray, chart: np.ndarray,
                     iris_estimate, skin_linear: np.ndarray, source: str, notes: list) -> HeadTexture:
    """The atlas (``canvas``: (h, w, 3) sRGB floats on top; the recoloured eye picture,
    the mouth picture and a skin patch below) and the render vertices: one per distinct
    (head vertex, chart, texture coordinates) among the triangle corners.
    ``corner_px``: (T, 3, 2) canvas pixel coordinates of the photo-chart corners."""
    parts = load_texture_parts()
    eye_layout = parts["eye"]
    if iris_estimate is not None:
        iris = iris_estimate.color_linear
        op = {k: (round(float(v), 3) if v is not None else None) for k, v in iris_estimate.openness.items()}
        notes.append(f"iris colour from the {iris_estimate.eye} eye (lid opening / width: {op}), "
                     f"{iris_estimate.samples} pixels")
        eye_pic = recolour_eye(parts["eye_picture"], eye_layout, iris)
    else:
        iris = np.asarray(eye_layout["iris_base_linear_rgb"], float)
        notes.append("no pupil in the texture: the default iris colour is kept")
        eye_pic = parts["eye_picture"]
    mouth_pic = parts["mouth_picture"]
    skin_srgb = linear_to_srgb(np.asarray(skin_linear, float))
    ch, cw = canvas.shape[:2]
    S = eye_pic.shape[0]
    mh, mw = mouth_pic.shape[:2]
    strip_y = ch + GUTTER
    eye_x, mouth_x, patch_x = GUTTER, S + 3 * GUTTER, S + mw + 5 * GUTTER
    W = int(np.ceil(max(cw, patch_x + 32 + GUTTER) / 4) * 4)
    H = int(np.ceil((strip_y + max(S, mh) + GUTTER) / 4) * 4)
    atlas = np.empty((H, W, 3))
    atlas[:] = skin_srgb
    atlas[:ch, :cw] = canvas
    _paste(atlas, eye_pic / 255.0, strip_y, eye_x)
    _paste(atlas, mouth_pic / 255.0, strip_y, mouth_x)
    atlas8 = np.round(np.clip(atlas, 0, 1) * 255).astype(np.uint8)

    n = head.n_vertices
    uv_px = {EYE: _eye_chart(head, eye_layout, eye_x, strip_y, S)}
    strips = parts["mouth"]
    uv_px[TEETH_UPPER] = _teeth_chart(head, head.part("teeth_upper"), True, strips, mouth_x, strip_y, mw, mh)
    uv_px[TEETH_LOWER] = _teeth_chart(head, head.part("teeth_lower"), False, strips, mouth_x, strip_y, mw, mh)
    uv_px[TONGUE] = _tongue_chart(head, head.part("tongue"), strips, mouth_x, strip_y, mw, mh)
    uv_px[CAVITY] = _cavity_chart(head, strips, mouth_x, strip_y, mw, mh)
    uv_px[SOCKET] = np.tile([patch_x + 16.0, strip_y + 16.0], (n, 1))
    tri = np.asarray(head.triangles, np.int64)
    corners = np.empty((len(tri), 3, 2))
    for cid, arr in uv_px.items():
        sel = chart == cid
        corners[sel] = arr[tri[sel]]
    sel = chart == PHOTO
    corners[sel] = corner_px[sel]
    if not np.all(np.isfinite(corners)):
        raise InputError("texture fitting produced undefined coordinates (an internal error)", source)
    # render vertices: corners that share vertex, chart and coordinates share one
    q = np.round(corners * 256).astype(np.int64)                  # 1/256 pixel
    rows = np.c_[tri.ravel(), np.repeat(chart, 3), q.reshape(-1, 2)]
    uniq, first, inverse = np.unique(rows, axis=0, return_index=True, return_inverse=True)
    uv = corners.reshape(-1, 2)[first] / (W, H)
    u0, v0 = eye_x / W, strip_y / H
    return HeadTexture(
        atlas=atlas8, vertex=uniq[:, 0].astype(np.int64), uv=np.clip(uv, 0, 1).astype(np.float32),
        triangles=inverse.reshape(-1, 3).astype(np.int32),
        eye_rect=(u0, v0, (eye_x + S) / W, (strip_y + S) / H), eye_theta_max=float(eye_layout["theta_max"]),
        eye_iris_angle=float(eye_layout["iris_angle"]), eye_pupil_angle=float(eye_layout["pupil_angle"]),
        iris_color=np.asarray(iris, np.float32), skin_color=np.asarray(skin_linear, np.float32), source=source,
        notes=tuple(notes), chart=uniq[:, 1].astype(np.uint8))


#: inner-lip feature points facing each other across the mouth (upper, lower)
LIP_PAIRS = (("2.2", "2.3"), ("2.6", "2.8"), ("2.7", "2.9"))


def _fp_vertex(head: HeadModel, labels) -> np.ndarray:
    """The main anchor vertex of each feature point (for per-vertex offsets)."""
    fps = head.feature_points
    out = []
    for k in labels:
        i = fps.index(k)
        out.append(fps.vertices[i][np.argmax(fps.weights[i])])
    return np.asarray(out, np.int64)


def _lip_opening(head: HeadModel, project, tex: dict, L: np.ndarray) -> np.ndarray | None:
    """Projection offsets (N, 2) that part the head's lips as far as the photo's lips
    are parted, or None when the photo's mouth is closed.

    The head's inner lip points meet (its lips are sealed) while a smiling photo shows
    teeth between them; triangulating the projection as it is would paint those teeth
    onto a lip.  Each upper inner point is moved by half the photo's opening (brought
    back from texture units to projection units), each lower one by the other half, and
    the lips' vertices follow with a weight that falls off with the distance along the
    skin (not through the mouth) from their lip's contact line; the mouth corners stay."""
    have = [(u, d) for u, d in LIP_PAIRS if u in tex and d in tex]
    if not have:
        return None
    try:
        Linv = np.linalg.inv(L)
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(Linv)):
        return None
    fp = head.feature_point_positions()
    up_c, lo_c = head.contours["lip_inner_upper"], head.contours["lip_inner_lower"]
    # opening per pair, in projection units, placed at the pair's projected u
    us, gaps = [], []
    for u_lab, d_lab in have:
        g = (np.asarray(tex[u_lab]) - np.asarray(tex[d_lab])) @ Linv       # upper minus lower
        if g[1] <= 0:                                                     # not parted here
            g = np.zeros(2)
        us.append(project(fp[u_lab][None])[0, 0])
        gaps.append(g)
    if max(np.linalg.norm(g) for g in gaps) < 1e-9:
        return None
    corners = [project(fp[k][None])[0, 0] for k in ("2.4", "2.5") if k in fp]
    us += corners
    gaps += [np.zeros(2)] * len(corners)
    order = np.argsort(us)
    us, gaps = np.asarray(us)[order], np.asarray(gaps)[order]
    from ..face.fap_fields import geodesic_distance
    sl = head.part("skin")
    pos = head.positions[sl]
    tri = head.part_triangles("skin") - sl.start
    tri = tri[head.material[tri[:, 0] + sl.start] != MATERIALS["mouth"]]       # around the corners, not across
    reach = 1.5 * float(np.linalg.norm(fp["8.1"] - fp["2.2"]) + np.linalg.norm(fp["8.2"] - fp["2.3"])) / 2
    n = len(pos)
    d_up = geodesic_distance(pos, tri, n, up_c - sl.start, limit=reach)
    d_lo = geodesic_distance(pos, tri, n, lo_c - sl.start, limit=reach)
    w_up = np.clip(1 - d_up / reach, 0, 1) ** 2
    w_lo = np.clip(1 - d_lo / reach, 0, 1) ** 2
    side = np.where(d_up < d_lo, w_up, -w_lo)                            # +1 upper lip, -1 lower lip
    u = project(head.positions[sl])[:, 0]
    g = np.c_[np.interp(u, us, gaps[:, 0], left=0, right=0), np.interp(u, us, gaps[:, 1], left=0, right=0)]
    out = np.zeros((head.n_vertices, 2))
    out[sl] = 0.5 * side[:, None] * g
    return out


def _mouth_cavity_triangles(head: HeadModel, tri: np.ndarray) -> np.ndarray:
    """Triangles of the mouth cavity: "mouth" material connected to the inner lip
    contours (the nostrils' insides share the dark material but are on the photo)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    m = head.material == MATERIALS["mouth"]
    sel = np.all(m[tri], axis=1)
    e = np.concatenate([tri[sel][:, [0, 1]], tri[sel][:, [1, 2]], tri[sel][:, [2, 0]]])
    n = head.n_vertices
    g = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, lab = connected_components(g, directed=False)
    lips = np.r_[head.contours["lip_inner_upper"], head.contours["lip_inner_lower"]]
    touching = np.zeros(n, bool)
    for t in tri[np.any(np.isin(tri, lips), axis=1)]:
        touching[t] = True
    cavity_labels = np.unique(lab[touching & m])
    cavity = m & np.isin(lab, cavity_labels)
    return (head.material[tri[:, 0]] == MATERIALS["mouth"]) & cavity[tri[:, 0]]


def _paste(atlas, pic, y, x):
    """Put ``pic`` at (y, x) and repeat its border into the gutter around it."""
    h, w = pic.shape[:2]
    g = GUTTER
    padded = np.pad(pic, ((g, g), (g, g), (0, 0)), mode="edge")
    y0, x0 = y - g, x - g
    ys, xs = slice(max(y0, 0), y0 + h + 2 * g), slice(max(x0, 0), x0 + w + 2 * g)
    atlas[ys, xs] = padded[ys.start - y0: ys.stop - y0, xs.start - x0: xs.stop - x0][: atlas[ys, xs].shape[0], : atlas[ys, xs].shape[1]]


def _eye_chart(head, layout, x0, y0, size):
    """Eyeball vertices -> the polar eye picture (centre = gaze axis)."""
    d = np.asarray(head.eye_dir, float)
    out = np.full((len(d), 2), np.nan)
    sel = d[:, 3] != 0
    dd = d[sel, :3] / np.maximum(np.linalg.norm(d[sel, :3], axis=1, keepdims=True), 1e-12)
    theta = np.arccos(np.clip(dd[:, 2], -1, 1))
    r = np.minimum(theta / layout["theta_max"], 1.0)
    phi = np.arctan2(dd[:, 1], dd[:, 0] * d[sel, 3])
    out[sel, 0] = x0 + size * (0.5 + 0.5 * r * np.cos(phi))
    out[sel, 1] = y0 + size * (0.5 - 0.5 * r * np.sin(phi))
    return out


def _strip(strips, name, x0, y0, w, h):
    a, b = strips[name]
    return x0, y0 + a * h, w, (b - a) * h


def _teeth_chart(head, sl, upper, strips, x0, y0, w, h):
    """Teeth and gums: across = x (the front view of the arch), down = from the biting
    edge to the gum line (teeth strip), then on to the top of the gums (gum strip)."""
    p = head.positions[sl]
    m = head.material[sl]
    out = np.full((len(head.positions), 2), np.nan)
    u = (p[:, 0] - p[:, 0].min()) / max(np.ptp(p[:, 0]), 1e-12)
    depth = (p[:, 1] - p[:, 1].min()) if upper else (p[:, 1].max() - p[:, 1])
    res = np.empty((len(p), 2))
    for mat, name in ((MATERIALS["teeth"], "teeth"), (MATERIALS["gum"], "gum")):
        sel = m == mat
        if not sel.any():
            continue
        d = depth[sel]
        t = (d - d.min()) / max(np.ptp(d), 1e-12)
        sx, sy, sw, sh = _strip(strips, name, x0, y0, w, h)
        res[sel, 0] = sx + u[sel] * sw
        res[sel, 1] = sy + np.clip(t, 0.02, 0.98) * sh
    out[sl] = res
    return out


def _tongue_chart(head, sl, strips, x0, y0, w, h):
    p = head.positions[sl]
    out = np.full((len(head.positions), 2), np.nan)
    sx, sy, sw, sh = _strip(strips, "tongue", x0, y0, w, h)
    u = (p[:, 0] - p[:, 0].min()) / max(np.ptp(p[:, 0]), 1e-12)
    v = (p[:, 2].max() - p[:, 2]) / max(np.ptp(p[:, 2]), 1e-12)      # tip (front) first
    out[sl] = np.c_[sx + u * sw, sy + np.clip(v, 0.02, 0.98) * sh]
    return out


def _cavity_chart(head, strips, x0, y0, w, h):
    """The mouth cavity, seen from the front; defined on every skin vertex (cavity
    triangles reach the inner lips), normalised by the cavity's own extent."""
    out = np.full((len(head.positions), 2), np.nan)
    sl = head.part("skin")
    cav = head.material[sl] == MATERIALS["mouth"]
    if not cav.any():
        return out
    p = head.positions[sl]
    lo, hi = p[cav].min(0), p[cav].max(0)
    sx, sy, sw, sh = _strip(strips, "cavity", x0, y0, w, h)
    u = np.clip((p[:, 0] - lo[0]) / max(hi[0] - lo[0], 1e-12), 0, 1)
    v = np.clip((hi[1] - p[:, 1]) / max(hi[1] - lo[1], 1e-12), 0.05, 0.95)
    out[sl] = np.c_[sx + u * sw, sy + v * sh]
    return out
