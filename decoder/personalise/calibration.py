"""Fitting the head to a calibration mesh (Escher, Pandzic & Magnenat-Thalmann, 3.3).

An FDP may carry a calibration mesh: a scanned or modelled face surface in the sender's
frame, in any topology.  After the feature-point deformation (:mod:`.pipeline`):

1. **Both heads are projected on the head's cylinder** (:mod:`.cylindrical`): the
   personalised head's vertices and the calibration mesh's triangles.
2. **The generic projection is mapped onto the calibration one** through the feature
   points (barycentric in the expanded triangulation of :mod:`.texture_fit`, whose
   copies cover the whole plane); when the FDP's points lie on the scan, as they
   should, this map is close to the identity.
3. **Every outer skin vertex is placed on the calibration surface** by the barycentric
   coordinates of its mapped projection in the projected calibration triangle that
   contains it.  Where several layers of the scan project to the same place (an ear in
   front of the head behind it, the underside of the nose), the layer nearest to the
   vertex's position after the feature-point deformation is taken.
4. **Folds are resolved.**  A vertex whose chosen point is far from where the
   deformation put it, or whose triangles flip, is projected onto the calibration
   surface along the shortest way instead (its closest point); where even that flips a
   triangle, the vertex keeps a smooth interpolation of its neighbours' displacements.
   Vertices the scan does not cover (the back of a face-only scan), and the hidden skin
   (mouth cavity, nostrils, eye sockets), follow their neighbours smoothly the same way.
5. **Feature points stay exact**: the small residual at the given points is spread by
   the Sibson field as in personalisation; the eyeballs, teeth and tongue keep their
   placement, with the lids kept off the eyes.

A textured calibration mesh also hands its texture over: every placed vertex knows the
calibration triangle and barycentric coordinates it landed on (see
:func:`transfer_texture`).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..face.head import MATERIALS, HeadModel
from ..fdp.surface import Surface
from .cylindrical import Cylinder, head_cylinder
from .repair import (
    correct_residual_smoothly,
    keep_lids_off_the_eyes,
    neighbour_mean_operator,
    snap_feature_points,
    unfold,
)

__all__ = ["CalibrationFit", "fit_to_surface", "project_onto_cylinder_triangles"]

#: a placement that departs from its neighbours' by this many times the median departure is suspect
FAR_FACTOR = 4.0
#: a calibration triangle is a candidate layer only if it faces the vertex's way this much (cos)
FACING = 0.2
#: placement rounds (each starts from the previous round's result)
ROUNDS = 3
#: no vertex moves further than this fraction of the head's size
MAX_MOVE = 0.15
#: a scan that takes fewer outer skin vertices than this fraction is partial (a face scan):
#: the rest of the head follows the shape prior fitted to what it covers
PARTIAL_COVERAGE = 0.85
#: the misfit allowed per covered vertex when the prior is fitted to a partial scan (a
#: fraction of the head's height), and the rounds of that fit (alternating with a similarity)
PARTIAL_NOISE = 0.03
PARTIAL_ROUNDS = 3
#: a closest point counts as inside a partial scan when the way to it is this close to
#: the triangle's normal (cosine)
BORDER_COS = 0.8
#: fewer head vertices than this on the calibration mesh after the first placement: the
#: mesh and the feature points have nothing in common (nothing can be fitted)
MIN_PLACED = 3
#: feature points named in that error, the farthest first
NAMED_POINTS = 8
#: the median distance of the skin feature points from the calibration mesh, as a
#: fraction of the head's size, beyond which the mesh is taken to be in other units or
#: another frame
MAX_FEATURE_POINT_GAP = 0.03


@dataclass
class CalibrationFit:
    positions: np.ndarray            # (N, 3) the fitted head's vertices (model units, generic frame)
    placed: np.ndarray               # (N,) bool: put on the calibration surface
    resolved: np.ndarray             # (N,) bool: placed by the fold fallback (closest point)
    filled: np.ndarray               # (N,) bool: interpolated from neighbours (not on the surface)
    triangle: np.ndarray             # (N,) calibration triangle of each placed vertex, -1 otherwise
    barycentric: np.ndarray          # (N, 3) its barycentric coordinates there
    seconds: dict = field(default_factory=dict)
    #: a partial scan: the shape prior's coefficients (standard deviations) fitted to what
    #: it covers, which shape the rest of the head; None for a whole-head scan
    prior_weights: np.ndarray | None = None


# --------------------------------------------------------------------------- projection lookup

class _ProjectedTriangles:
    """The calibration triangles in the cylinder's (u, v) plane, binned on a grid, so
    that the triangles containing a point are found without a loop."""

    def __init__(self, positions: np.ndarray, triangles: np.ndarray, cyl: Cylinder):
        self.p3 = positions
        uv = cyl.project(positions)
        t = np.asarray(triangles, np.int64)
        self.triangles = t
        nrm = np.cross(positions[t[:, 1]] - positions[t[:, 0]], positions[t[:, 2]] - positions[t[:, 0]])
        self.normals = nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-30)
        c = uv[t]                                              # (T, 3, 2)
        period = 2 * np.pi * cyl.radius
        # a triangle across the back of the head: bring its corners to one side, and
        # keep a copy one period to the left so both sides find it
        wraps = np.ptp(c[:, :, 0], axis=1) > period / 2
        c[wraps] = np.where(c[wraps][..., :1] < 0, c[wraps] + (period, 0.0), c[wraps])
        self.tri_index = np.r_[np.arange(len(t)), np.flatnonzero(wraps)]
        self.corners = np.r_[c, c[wraps] - (period, 0.0)]
        lo, hi = self.corners.min(1), self.corners.max(1)
        size = np.median(np.maximum(hi - lo, 1e-12), axis=0)
        self.cell = np.maximum(size * 2.0, 1e-9)
        self.origin = lo.min(0) - self.cell
        c0 = np.floor((lo - self.origin) / self.cell).astype(np.int64)
        c1 = np.floor((hi - self.origin) / self.cell).astype(np.int64)
        self.nx = int(c1[:, 0].max()) + 2
        # (triangle, cell) pairs: the cells each triangle's box overlaps
        nxs, nys = c1[:, 0] - c0[:, 0] + 1, c1[:, 1] - c0[:, 1] + 1
        cnt = nxs * nys
        rep = np.repeat(np.arange(len(cnt)), cnt)
        k = np.arange(len(rep)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        cx = c0[rep, 0] + k % nxs[rep]
        cy = c0[rep, 1] + k // nxs[rep]
        key = cy * self.nx + cx
        o = np.argsort(key, kind="stable")
        self.keys, self.pair_tri = key[o], rep[o]

    def lookup(self, q: np.ndarray, near: np.ndarray, normals: np.ndarray | None = None):
        """For each (u, v) in ``q``: the surface point projecting there nearest to
        ``near`` (3-D), among the triangles facing the same way as ``normals`` (when
        given); ``(points, triangle, barycentric)``, triangle -1 where none."""
        qi, tri, bary = self.candidates(q)
        if normals is not None and len(qi):
            tn = self.normals[tri]
            keep = np.einsum("ij,ij->i", tn, normals[qi]) > FACING
            qi, tri, bary = qi[keep], tri[keep], bary[keep]
        m = len(q)
        out = np.full((m, 3), np.nan)
        out_t = np.full(m, -1, np.int64)
        out_b = np.zeros((m, 3))
        if len(qi):
            p = np.einsum("ik,ikc->ic", bary, self.p3[self.triangles[tri]])
            d = np.linalg.norm(p - near[qi], axis=1)
            o = np.lexsort((d, qi))
            first = o[np.r_[True, qi[o][1:] != qi[o][:-1]]]
            out[qi[first]] = p[first]
            out_t[qi[first]] = tri[first]
            out_b[qi[first]] = bary[first]
        return out, out_t, out_b

    def candidates(self, q: np.ndarray, eps: float = 1e-9):
        """All (query, triangle, barycentric) with ``q`` inside the projected triangle."""
        cell = np.floor((q - self.origin) / self.cell).astype(np.int64)
        key = cell[:, 1] * self.nx + cell[:, 0]
        a = np.searchsorted(self.keys, key, "left")
        b = np.searchsorted(self.keys, key, "right")
        cnt = b - a
        qi = np.repeat(np.arange(len(q)), cnt)
        k = np.arange(len(qi)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        ti = self.pair_tri[np.repeat(a, cnt) + k]
        c = self.corners[ti]
        v0, v1, v2 = c[:, 1] - c[:, 0], c[:, 2] - c[:, 0], q[qi] - c[:, 0]
        den = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
        ok = np.abs(den) > 1e-30
        den = np.where(ok, den, 1.0)
        b1 = (v2[:, 0] * v1[:, 1] - v2[:, 1] * v1[:, 0]) / den
        b2 = (v0[:, 0] * v2[:, 1] - v0[:, 1] * v2[:, 0]) / den
        b0 = 1 - b1 - b2
        inside = ok & (b0 >= -eps) & (b1 >= -eps) & (b2 >= -eps)
        bary = np.c_[b0, b1, b2][inside]
        return qi[inside], self.tri_index[ti[inside]], bary


def project_onto_cylinder_triangles(points_uv: np.ndarray, near: np.ndarray, positions: np.ndarray,
                                    triangles: np.ndarray, cyl: Cylinder):
    """For each ``(u, v)`` the point of the surface ``(positions, triangles)`` that
    projects there, the layer nearest to ``near`` (3-D) when several do.  Returns
    ``(points (M, 3), triangle (M,), barycentric (M, 3))``, triangle -1 where none does."""
    return _ProjectedTriangles(positions, triangles, cyl).lookup(points_uv, near)


# --------------------------------------------------------------------------- the fit

def fit_to_surface(head: HeadModel, surface: Surface, targets: np.ndarray, weights=None, prior=None,
                   rest: np.ndarray | None = None, given=None) -> CalibrationFit:
    """Fit ``head`` (personalised: its feature points on ``targets``) to ``surface``
    (already in the head's frame and units).  ``weights``: the head's DFFD weights, for
    the exact feature-point correction.  ``prior`` (an :class:`~.prior.IdentityPrior`
    on the generic head, whose positions are ``rest``): when the surface covers only
    part of the head (a face scan), the rest of the head takes the prior's shape fitted
    to the part it covers (see :func:`complete_with_prior`).  ``given``: the indices of
    the feature points the FDP gave (the others were completed), named when the mesh and
    the points have nothing in common (an :class:`InputError`)."""
    from ..face.fap_fields import cotangent_laplacian, geodesic_distance
    from ..face.mesh import closest_surface_points
    from .texture_fit import expanded_triangulation

    t0 = time.perf_counter()
    pos = np.array(head.positions, float)
    n = len(pos)
    cyl = head_cylinder(pos)
    fps = head.feature_points
    skin = head.part("skin")
    outer = np.zeros(n, bool)
    outer[skin] = head.material[skin] == MATERIALS["skin"]
    # 2. the map between the projections, through the (skin) feature points
    labels = [k for k, part in zip(fps.labels, fps.parts) if part == "skin" and k != "11.5"]
    li = [fps.labels.index(k) for k in labels]
    head_fp = fps.positions(pos)[li]
    P = cyl.project(head_fp)
    Q = cyl.project(np.asarray(targets, float)[li])
    # a calibration mesh in other units or another frame than the feature points would
    # pull the head apart: it must pass through (close to) the skin feature points
    size = float(np.ptp(pos, axis=0).max())
    _, fp_gap, _ = closest_surface_points(np.asarray(targets, float)[li], surface.positions, surface.triangles)
    if float(np.median(fp_gap)) > MAX_FEATURE_POINT_GAP * size:
        raise InputError(f"the calibration mesh does not pass through the feature points (median distance "
                         f"{100 * float(np.median(fp_gap)) / size:.0f} % of the head's size): is it in the "
                         "units and frame of the FDP's points?", surface.source)
    et = expanded_triangulation(P, Q, 2 * np.pi * cyl.radius)
    idx = np.flatnonzero(outer)
    q = et.interpolate(cyl.project(pos[idx]))
    # 3./4. place on the surface (nearest layer), resolve folds, fill the rest; a few
    # rounds, each taking the layers nearest to the previous round's result
    pt = _ProjectedTriangles(surface.positions, surface.triangles, cyl)
    t1 = time.perf_counter()
    skin_tri = head.part_triangles("skin")
    tri_outer = skin_tri[np.all(outer[skin_tri], axis=1)]
    n0 = _normals(pos, tri_outer)
    sl_tri = skin_tri - skin.start
    ps = pos[skin]
    ns = skin.stop - skin.start
    L, _ = cotangent_laplacian(ps, sl_tri, ns)
    mean_op = neighbour_mean_operator(tri_outer, n)
    ref = pos.copy()
    partial = False
    prior_weights = None
    for round_ in range(ROUNDS):
        new, placed, resolved, triangle, barycentric = _place(pt, surface, q, idx, ref, n, outer, tri_outer, n0, size,
                                                              mean_op, border_check=partial)
        if round_ == 0 and int(placed[outer].sum()) < MIN_PLACED:
            raise InputError(_nothing_in_common(int(placed[outer].sum()), fps, np.asarray(targets, float), surface,
                                                size, given), surface.source)
        if round_ == 0 and prior is not None and rest is not None and placed[outer].mean() < PARTIAL_COVERAGE:
            # a partial scan (a face): what it does not cover follows the prior's shape
            # fitted to what it does, blended into the scan harmonically below
            partial = True
            completed, prior_weights = complete_with_prior(prior, np.asarray(rest, float), new, placed & outer)
            ps = completed[skin]
        # the rest of the skin follows the placed vertices smoothly (harmonic in the
        # displacement from the feature-point fit, or from the prior's completion of a
        # partial scan); far from all of them it keeps that shape
        known = np.flatnonzero(placed[skin])
        filled = np.zeros(n, bool)
        if 0 < len(known) < ns:
            reach = 0.15 * size
            dfar = geodesic_distance(ps, sl_tri, ns, known, limit=reach)
            zero = np.flatnonzero(~(dfar < reach))
            fix = np.r_[known, zero]
            vals = np.r_[new[skin][known] - ps[known], np.zeros((len(zero), 3))]
            disp = _harmonic(L, ns, fix, vals)
            free = np.setdiff1d(np.arange(ns), fix)
            new[skin.start + free] = ps[free] + disp[free]
            filled[skin.start + free] = True
        ref = new
    # outer vertices left to the interpolation go onto the surface too, wherever that
    # flips nothing (their closest point, from their smoothly interpolated place)
    _snap_without_folds(new, np.flatnonzero(outer & ~placed), surface, n0, tri_outer, size, placed, resolved, filled,
                        triangle, barycentric, border_check=partial)
    t2 = time.perf_counter()
    # 5. feature points exact, parts in place, lids off the eyes
    if weights is not None:
        correct_residual_smoothly(head, weights, new, np.asarray(targets, float))
    keep_lids_off_the_eyes(head, new, np.asarray(head.eye_centres, float))
    snap_feature_points(fps, new, np.asarray(targets, float))
    unfold(head, new, fps)
    repaired = _repair_folds(head, new, pos, L, fps, mean_op)            # what smoothing did not untangle
    if len(repaired):
        placed[repaired] = False
        filled[repaired] = True
        anchors = np.zeros(n, bool)
        anchors[fps.vertices[fps.weights != 0]] = True
        again = repaired[outer[repaired] & ~anchors[repaired]]
        _snap_without_folds(new, again, surface, n0, tri_outer, size, placed, resolved, filled, triangle, barycentric,
                            border_check=partial)
    unfold(head, new, fps)
    t3 = time.perf_counter()
    return CalibrationFit(new, placed, resolved, filled, triangle, barycentric,
                          {"projection": t1 - t0, "placement": t2 - t1, "finish": t3 - t2, "total": t3 - t0},
                          prior_weights)


def _nothing_in_common(count: int, fps, targets: np.ndarray, surface: Surface, size: float, given=None) -> str:
    """The error when (almost) no vertex lands on the calibration mesh, naming the feature
    points that lie farthest off it."""
    from ..face.mesh import closest_surface_points

    _, gap, _ = closest_surface_points(targets, surface.positions, surface.triangles)
    gap = np.where(np.isfinite(gap), gap, np.inf)
    if given is not None:
        keep = np.zeros(len(gap), bool)
        keep[np.asarray(list(given), np.int64)] = True
        gap = np.where(keep, gap, -1.0)
    order = [i for i in np.argsort(-gap) if gap[i] >= 0]
    far = [i for i in order if gap[i] > MAX_FEATURE_POINT_GAP * size][:NAMED_POINTS] or order[:3]
    where = (f"feature points {', '.join(fps.labels[i] for i in far)} lie farthest off it (the farthest "
             f"{gap[far[0]] / size:.3g} times the head's size away)" if far
             else "the mesh does not cover the head where its feature points put it")
    return (f"{count} vertices of the head land on the calibration mesh, so the fit has no points in common with "
            f"it: {where}; are the points and the mesh in one frame and in the same units?")


def _neighbour_average(mean_op, idx, values, valid, rounds: int = 4):
    """Average of ``values`` (rows for the vertices ``idx``) over their neighbourhood
    (a few rings), counting only the ``valid`` rows."""
    n = mean_op.shape[0]
    v = np.zeros((n, values.shape[1]))
    w = np.zeros(n)
    v[idx[valid]] = values[valid]
    w[idx[valid]] = 1.0
    for _ in range(rounds):
        v = 0.5 * v + 0.5 * (mean_op @ v)
        w = 0.5 * w + 0.5 * (mean_op @ w)
    return v[idx] / np.maximum(w[idx], 1e-12)[:, None]


def complete_with_prior(prior, rest: np.ndarray, positions: np.ndarray, covered: np.ndarray,
                        noise: float = PARTIAL_NOISE) -> tuple[np.ndarray, np.ndarray]:
    """The prior's shape (all its modes) and a similarity fitted to ``positions`` at the
    ``covered`` vertices: ``(positions of the whole head (N, 3), mode coefficients)``.
    ``rest``: the generic head the modes displace; ``noise``: the misfit allowed per
    vertex, as a fraction of the head's height (it sets the Gaussian prior's weight)."""
    from .degenerate import DegenerateFit, solve
    from .feature_points import fit_similarity

    sel = np.flatnonzero(covered)
    if len(sel) < 3:
        raise DegenerateFit(f"{len(sel)} vertices of the head land on the calibration mesh: the shape prior cannot be "
                            "fitted to it")
    K = len(prior.modes)
    A = prior.modes[:, sel].reshape(K, -1).astype(np.float64).T             # (3P, K)
    lam = (noise * prior.height) ** 2
    G = A.T @ A + lam * np.eye(K)
    model = rest.copy()
    w = np.zeros(K)
    for _ in range(PARTIAL_ROUNDS):
        sim = fit_similarity(model[sel], positions[sel], "the head's vertices on the calibration mesh")
        x = sim.inverse().apply(positions[sel])
        w = solve(G, A.T @ (x - rest[sel]).ravel(), "the shape prior's fit to the calibration mesh")
        model = rest + prior.shape(w)
    return sim.apply(model), w


def _off_the_border(points, closest, triangle, surface, size):
    """True where a closest surface point lies inside the surface, not on its border:
    the way to it is along the triangle's normal (beyond a scan's edge, the closest point
    is on the edge and the way to it slants)."""
    t = surface.triangles[triangle]
    p = surface.positions
    nrm = np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-30)
    v = np.asarray(points, float) - closest
    d = np.linalg.norm(v, axis=1)
    return (d < 2e-3 * size) | (np.abs(np.einsum("ij,ij->i", v, nrm)) >= BORDER_COS * d)


def _place(pt, surface, q, idx, ref, n, outer, tri_outer, n0, size, mean_op, border_check: bool = False):
    """One round: each outer vertex on the layer nearest to ``ref``; outliers and
    vertices of flipped triangles on the closest surface point instead; what still
    flips is left unplaced.  ``border_check`` (a partial scan): a closest point on the
    scan's border does not count."""
    from ..face.mesh import closest_surface_points

    vn = _vertex_normals(ref, tri_outer, n)
    hit, tri, bary = pt.lookup(q, ref[idx], vn[idx])
    new = ref.copy()
    placed = np.zeros(n, bool)
    triangle = np.full(n, -1, np.int64)
    barycentric = np.zeros((n, 3))
    ok = tri >= 0
    disp = np.where(ok[:, None], hit - ref[idx], 0.0)
    # a wrong layer shows as a jump against the neighbours' displacements (a smooth
    # misfit of the feature-point fit, however large, does not)
    smooth = _neighbour_average(mean_op, idx, disp, ok)
    jump = np.linalg.norm(disp - smooth, axis=1)
    far = FAR_FACTOR * max(float(np.percentile(jump[ok], 90)) if ok.any() else 0.0, 2e-3 * size)
    ok &= (jump < far) & (np.linalg.norm(disp, axis=1) < MAX_MOVE * size)
    expect = ref[idx] + smooth                         # where a fallback point should be
    new[idx[ok]] = hit[ok]
    placed[idx[ok]] = True
    triangle[idx[ok]] = tri[ok]
    barycentric[idx[ok]] = bary[ok]
    resolved = np.zeros(n, bool)
    suspect = idx[~ok & (tri >= 0)]
    for _ in range(3):
        flipped = np.einsum("ij,ij->i", n0, _normals(new, tri_outer)) <= 0.05 * np.einsum("ij,ij->i", n0, n0)
        bad = np.unique(np.r_[suspect, tri_outer[flipped].ravel()])
        bad = bad[outer[bad] & ~resolved[bad]]
        if len(bad) == 0:
            break
        cp, d, ct = closest_surface_points(ref[bad], surface.positions, surface.triangles)
        pos_in_idx = np.searchsorted(idx, bad)
        good = (np.linalg.norm(cp - expect[pos_in_idx], axis=1) < far) & \
            (np.linalg.norm(cp - ref[bad], axis=1) < MAX_MOVE * size)
        if border_check:
            good &= _off_the_border(ref[bad], cp, ct, surface, size)
        g = bad[good]
        new[g] = cp[good]
        placed[g] = resolved[g] = True
        triangle[g] = ct[good]
        barycentric[g] = _barycentric(cp[good], surface.positions[surface.triangles[ct[good]]])
        new[bad[~good]] = ref[bad[~good]]
        placed[bad[~good]] = resolved[bad[~good]] = False
        triangle[bad[~good]] = -1
        suspect = np.zeros(0, np.int64)
    flipped = np.einsum("ij,ij->i", n0, _normals(new, tri_outer)) <= 0
    stubborn = np.unique(tri_outer[flipped].ravel())
    placed[stubborn] = False
    triangle[stubborn] = -1
    return new, placed, resolved, triangle, barycentric


def _snap_without_folds(new, verts, surface, n0, tri_outer, size, placed, resolved, filled, triangle, barycentric,
                        border_check: bool = False):
    """Move ``verts`` to their closest points on the surface, except those whose move
    would leave a triangle facing the other way (in place, on the arrays given);
    ``border_check``: nor those whose closest point is on the scan's border."""
    from ..face.mesh import closest_surface_points

    if len(verts) == 0:
        return
    verts = np.unique(verts)
    cp, d, ct = closest_surface_points(new[verts], surface.positions, surface.triangles)
    ok = d < MAX_MOVE * size
    if border_check:
        ok &= _off_the_border(new[verts], cp, ct, surface, size)
    trial = new.copy()
    trial[verts[ok]] = cp[ok]
    for _ in range(4):
        flipped = np.einsum("ij,ij->i", n0, _normals(trial, tri_outer)) <= 0
        if not flipped.any():
            break
        back = np.intersect1d(np.unique(tri_outer[flipped].ravel()), verts)
        trial[back] = new[back]
    moved = verts[np.any(trial[verts] != new[verts], axis=1)]
    k = np.searchsorted(verts, moved)
    placed[moved] = resolved[moved] = True
    filled[moved] = False
    triangle[moved] = ct[k]
    barycentric[moved] = _barycentric(cp[k], surface.positions[surface.triangles[ct[k]]])
    new[:] = trial


def _repair_folds(head: HeadModel, new: np.ndarray, pos0: np.ndarray, L, fps, mean_op) -> np.ndarray:
    """Where skin triangles still face the other way (the ear's folds can trap the
    placement), the vertices around them (not the feature points' anchors) take a
    harmonic interpolation of the displacement from the surrounding skin, over a
    growing neighbourhood until nothing is folded.  Returns the vertices repaired."""
    skin = head.part("skin")
    tri = head.part_triangles("skin")
    n0 = _normals(pos0, tri)
    anchors = np.zeros(len(pos0), bool)
    anchors[fps.vertices[fps.weights != 0]] = True
    done = np.zeros(0, np.int64)
    region = np.zeros(len(pos0), bool)
    for _ in range(6):
        bad = np.einsum("ij,ij->i", n0, _normals(new, tri)) <= 0
        if not bad.any():
            break
        region[tri[bad].ravel()] = True
        region |= (mean_op @ region.astype(float)) > 0               # and one ring more
        region &= ~anchors
        r = np.flatnonzero(region[skin])
        ns = skin.stop - skin.start
        known = np.setdiff1d(np.arange(ns), r)
        disp = (new[skin] - pos0[skin])[known]
        sol = _harmonic(L, ns, known, disp)
        new[skin.start + r] = pos0[skin.start + r] + sol[r]
        done = np.flatnonzero(region)
    return done


def _harmonic(L, n, known, values):
    from .degenerate import spsolve

    mask = np.zeros(n, bool)
    mask[known] = True
    unknown = np.flatnonzero(~mask)
    out = np.zeros((n, values.shape[1]))
    out[known] = values
    if len(unknown) == 0:
        return out
    A = L[unknown][:, unknown].tocsc()
    b = -(L[unknown][:, known] @ values)
    from scipy.sparse import diags
    A = A + diags(np.full(len(unknown), 1e-9 * abs(A).max()))
    sol = spsolve(A, b, "the smooth completion of the calibration fit")
    out[unknown] = np.asarray(sol).reshape(len(unknown), -1)
    return out


def _vertex_normals(p, t, n):
    fn = _normals(p, t)
    vn = np.zeros((n, 3))
    for k in range(3):
        np.add.at(vn, t[:, k], fn)
    return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-30)


def _normals(p, t):
    return np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]])


def _barycentric(points, tri_pts):
    a, b, c = tri_pts[:, 0], tri_pts[:, 1], tri_pts[:, 2]
    v0, v1, v2 = b - a, c - a, points - a
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    den = np.maximum(d00 * d11 - d01 * d01, 1e-30)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    return np.c_[1 - v - w, v, w]


# --------------------------------------------------------------------------- texture

#: a head triangle whose corners land this far apart in the scan's texture (uv units)
#: straddles one of the scan's texture seams
SEAM_SPAN = 0.2


def transfer_texture(head: HeadModel, fit: CalibrationFit, surface: Surface, image: np.ndarray,
                     source: str = "<calibration texture>"):
    """The textured calibration mesh's texture on the fitted head: every placed vertex
    takes the texture coordinates of the point it landed on.  A head triangle across
    one of the scan's texture seams takes all three corners from the texture map of one
    scan triangle (extended affinely), so it never spans the texture; triangles the
    scan does not reach are skin-coloured."""
    from ..face.mesh import closest_surface_points
    from .colour import srgb_to_linear
    from .iris import EYES, estimate_iris_colour
    from .texture_fit import MAX_CANVAS, PHOTO, SOCKET, assemble_texture, triangle_charts

    img = np.asarray(image)
    ih, iw = img.shape[:2]
    scale = min(1.0, MAX_CANVAS / max(ih, iw))
    if scale < 1.0:
        from PIL import Image
        img = np.asarray(Image.fromarray(img).resize((int(iw * scale), int(ih * scale)), Image.LANCZOS))
        ih, iw = img.shape[:2]
    tri = np.asarray(head.triangles, np.int64)
    chart = triangle_charts(head)
    cuv = surface.corner_uv
    stri = surface.triangles
    have = fit.triangle >= 0
    uv = np.full((head.n_vertices, 2), np.nan)
    uv[have] = np.einsum("ik,ikc->ic", fit.barycentric[have], cuv[fit.triangle[have]])
    photo = chart == PHOTO
    corner = uv[tri]                                                  # (T, 3, 2)
    reached = np.all(have[tri], axis=1)
    chart = np.where(photo & ~reached, SOCKET, chart)                 # the skin patch
    photo = chart == PHOTO
    span = np.ptp(corner, axis=1).max(1)
    seam = photo & (span > SEAM_SPAN)
    if seam.any():
        ref = fit.triangle[tri[seam, 0]]
        P = surface.positions[stri[ref]]                              # (S, 3, 3) the reference triangles
        for k in range(3):
            b = _barycentric(fit.positions[tri[seam, k]], P)
            corner[seam, k] = np.einsum("ik,ikc->ic", b, cuv[ref])
    corner_px = np.stack([corner[..., 0] * iw, (1.0 - corner[..., 1]) * ih], -1)
    corner_px = np.where(photo[:, None, None], corner_px, 0.0)
    canvas = img.astype(np.float64) / 255.0
    # the skin colour: the median of the texture under the placed outer skin
    outer = np.flatnonzero(have & (head.material == MATERIALS["skin"]))
    px = np.clip(np.c_[uv[outer, 0] * iw, (1 - uv[outer, 1]) * ih].astype(int), 0, (iw - 1, ih - 1))
    skin = np.median(srgb_to_linear(img[px[:, 1], px[:, 0]] / 255.0), axis=0) if len(px) else np.array([0.55, 0.38, 0.3])
    # the eyes' feature points in the texture, for the iris colour
    fp = head.feature_point_positions(fit.positions)
    labels = sorted({k for v in EYES.values() for k in v})
    cp, d, ct = closest_surface_points(np.array([fp[k] for k in labels]), surface.positions, stri)
    b = _barycentric(cp, surface.positions[stri[ct]])
    tex = {k: np.einsum("k,kc->c", b[i], cuv[ct[i]]) for i, k in enumerate(labels)}
    notes = [f"texture transferred from the calibration mesh ({int(have.sum())} vertices placed on it)"]
    est = estimate_iris_colour(img, tex)
    return assemble_texture(head, canvas, corner_px, chart, est, skin, source, notes)
