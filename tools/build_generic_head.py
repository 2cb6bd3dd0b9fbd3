#!/usr/bin/env python3
"""Build the generic head (package data) from the CC0 MakeHuman head in assets/.

    python tools/build_generic_head.py            # writes decoder/face/data/head/*

What it does, in order (every step is deterministic; docs/generic_head.md explains why):

1. Reads ``assets/makehuman/mh_head.obj`` (groups skin, eye_l, eye_r, teeth_upper,
   teeth_lower, tongue) and renumbers the vertices so that every part is one contiguous
   range, in that order.  Skin vertices keep their OBJ numbers (0..4327).
2. Puts the head in the MPEG-4 neutral state:
   * the lips touch: the small gap (about 0.7 mm) between the upper and lower halves of
     the inner lip contour is closed by moving each half half-way, vertically, with a
     smooth geodesic falloff over the lips;
   * the eyeballs are raised by the small offset (0.26 mm) that centres the iris in the
     lid opening, so that both eyelids are tangent to the iris; the iris diameter is set
     equal to the lid opening (IRISD0) and the pupil to a third of it;
   * the teeth already touch (gaps under 0.6 mm), the gaze is +z and the tongue lies flat
     behind the lower incisors: checked, not changed;
   * the neck opening is closed with a flat cap (its own vertices, so the neck rim keeps
     its smooth normals).
3. Places the 84 MPEG-4 feature points by the rules of ``place_feature_points`` below:
   on lip and eyelid contours found as edge loops of the quad mesh, on the surface by rays,
   on the eyeballs, teeth and tongue; left points are placed and then mirrored.
4. Bakes per-vertex materials, albedo (skin, lips, brows, mouth interior) and ambient
   occlusion.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from decoder.face import mesh as M  # noqa: E402  (run from a checkout, not the installed package)
from decoder.face import tables  # noqa: E402
from decoder.face.head import MATERIALS, MOUTH_MATERIALS, PART_NAMES  # noqa: E402
from decoder.fdp.obj import read_obj  # noqa: E402

SOURCE = os.path.join(ROOT, "assets", "makehuman", "mh_head.obj")
OUT_DIR = os.path.join(ROOT, "decoder", "face", "data", "head")

# Seeds in hm08 skin numbering (checked geometrically below; see docs/generic_head.md).
SEED_INNER_LIP_UPPER = 474     # midline vertex of the lip contact loop (upper lip)
SEED_OUTER_LIP_UPPER = 455     # midline vertex of the vermilion-border loop (upper lip)
NECK_CUT_Y = 5.90             # height of the planar neck cut (model units)
#: Feature points whose anatomical landmark no simple geometric rule finds reliably on
#: hm08 (ear landmarks, the alae); left side, hm08 skin numbering; mirrored for the right.
HAND_PICKED = {"10.1": 3944, "10.3": 3971, "10.5": 4261, "10.7": 4281, "10.9": 4270,
               "9.1": 2539, "9.5": 2492}
AO_FLOOR = 0.12                # darkest ambient occlusion kept (fully hidden vertices)
CORNEA_CAP_DEG = 34.0         # the cornea shell is kept within this angle of the gaze axis
TEETH_KEEP = 0.3              # fraction of each tooth's triangles kept by the decimation
GUM_KEEP = 0.45               # fraction of the gums' triangles kept
LIP_GAP_LEFT = 0.0             # remaining vertical gap between the lips (model units)


@dataclass
class Parts:
    positions: np.ndarray            # (N, 3)
    quads: dict[str, list[list[int]]]   # per part, global indices
    ranges: dict[str, tuple[int, int]]


def load_parts(path: str) -> Parts:
    obj = read_obj(path)
    order = list(PART_NAMES)
    missing = [p for p in order if p not in obj.groups]
    if missing:
        raise SystemExit(f"{path}: missing groups {missing}")
    positions, quads, ranges = [], {}, {}
    offset = 0
    for name in order:
        polys = obj.groups[name]
        used = np.unique(np.concatenate([np.asarray(p) for p in polys]))
        remap = {int(v): offset + k for k, v in enumerate(used)}
        positions.append(obj.positions[used])
        quads[name] = [[remap[int(v)] for v in p] for p in polys]
        ranges[name] = (offset, offset + len(used))
        offset += len(used)
    pos = np.concatenate(positions)
    assert ranges["skin"] == (0, 4328), "skin must keep hm08 numbering"
    return Parts(pos, quads, ranges)


def _simplify(points, tris, keep):
    """Quadric-error decimation keeping about ``keep`` of the triangles and every border
    vertex (fast-simplification, MIT; a build-time dependency only)."""
    import fast_simplification

    p, t = fast_simplification.simplify(np.asarray(points, float), np.asarray(tris, np.int32),
                                        target_reduction=1.0 - keep, preserve_border=True)
    return np.asarray(p), np.asarray(t, np.int64)


def _mirror_half(points, tris):
    """The mesh and its mirror image across x = 0, welded on the plane."""
    n = len(points)
    on_plane = np.abs(points[:, 0]) < 1e-7
    mirrored = points * (-1.0, 1.0, 1.0)
    index = np.where(on_plane, np.arange(n), n + np.arange(n))
    all_points = np.r_[points, mirrored]
    all_tris = np.r_[tris, index[tris][:, ::-1]]
    used = np.unique(all_tris)
    remap = -np.ones(len(all_points), np.int64)
    remap[used] = np.arange(len(used))
    return all_points[used], remap[all_tris]


def _trim_cornea(points, quads, max_angle=CORNEA_CAP_DEG):
    """Keep only the front cap of the cornea shell (within ``max_angle`` of the gaze
    axis): beyond it the shell lies on the sclera, adds nothing and costs a blended pass."""
    comps = components(quads, len(points))
    k = int(np.argmax([points[cpt, 2].max() for cpt in comps]))     # the cornea reaches furthest forward
    cornea, ball = comps[k], comps[1 - k]
    centre, _ = sphere_fit(points[ball])
    d = points - centre
    angle = np.degrees(np.arccos(np.clip(d[:, 2] / np.linalg.norm(d, axis=1), -1, 1)))
    keep = np.ones(len(points), bool)
    keep[cornea] = angle[cornea] <= max_angle
    kept = [q for q in quads if keep[q].all()]
    used = np.unique(np.concatenate([np.asarray(q) for q in kept]))
    remap = -np.ones(len(points), np.int64)
    remap[used] = np.arange(len(used))
    return points[used], [[int(remap[v]) for v in q] for q in kept]


def decimate_teeth(parts: "Parts", keep_teeth: float = TEETH_KEEP, keep_gum: float = GUM_KEEP) -> list[str]:
    """Decimate the teeth proxies symmetrically: each left tooth is simplified and
    mirrored onto its right twin; the left half of each gum is simplified (its border,
    the midline included, kept) and mirrored.  Renumbers the parts that follow."""
    report = []
    positions, quads, ranges = [], {}, {}
    offset = 0
    for name in PART_NAMES:
        a, b = parts.ranges[name]
        local_pos = parts.positions[a:b]
        local_tri = M.triangulate([[v - a for v in q] for q in parts.quads[name]])
        if name.startswith("eye_"):
            local_pos, kept = _trim_cornea(local_pos, [[v - a for v in q] for q in parts.quads[name]])
            report.append(f"{name}: cornea shell trimmed to its front cap ({b - a} -> {len(local_pos)} vertices)")
            positions.append(local_pos)
            quads[name] = [[v + offset for v in q] for q in kept]
            ranges[name] = (offset, offset + len(local_pos))
            offset += len(local_pos)
            continue
        if name.startswith("teeth_"):
            before = len(local_tri)
            comps = components(local_tri.tolist(), len(local_pos))
            comps.sort(key=len)
            gum, teeth = comps[-1], comps[:-1]
            pieces = []
            # the gum: left half, simplified with its border, then mirrored
            in_gum = np.zeros(len(local_pos), bool)
            in_gum[gum] = True
            gt = local_tri[in_gum[local_tri[:, 0]]]
            left = gt[(local_pos[gt][:, :, 0] >= -1e-9).all(axis=1)]
            used = np.unique(left)
            remap = -np.ones(len(local_pos), np.int64)
            remap[used] = np.arange(len(used))
            pieces.append(_mirror_half(*_simplify(local_pos[used], remap[left], keep_gum)))
            for tooth in teeth:
                if local_pos[tooth, 0].mean() <= 0:
                    continue
                mask = np.zeros(len(local_pos), bool)
                mask[tooth] = True
                tt = local_tri[mask[local_tri[:, 0]]]
                remap = -np.ones(len(local_pos), np.int64)
                remap[tooth] = np.arange(len(tooth))
                p_s, t_s = _simplify(local_pos[tooth], remap[tt], keep_teeth)
                pieces.append((p_s, t_s))
                pieces.append((p_s * (-1.0, 1.0, 1.0), t_s[:, ::-1]))
            pts, tris, base = [], [], 0
            for p_s, t_s in pieces:
                pts.append(p_s)
                tris.append(t_s + base)
                base += len(p_s)
            local_pos = np.concatenate(pts)
            local_tri = np.concatenate(tris)
            report.append(f"{name}: {before} -> {len(local_tri)} triangles (symmetric decimation)")
        positions.append(local_pos)
        quads[name] = (local_tri + offset).tolist() if name.startswith("teeth_") else \
            [[v - a + offset for v in q] for q in parts.quads[name]]
        ranges[name] = (offset, offset + len(local_pos))
        offset += len(local_pos)
    parts.positions = np.concatenate(positions)
    parts.quads = quads
    parts.ranges = ranges
    return report


def components(quads: list[list[int]], n: int) -> list[np.ndarray]:
    e = []
    for q in quads:
        for k in range(len(q)):
            e.append((q[k], q[(k + 1) % len(q)]))
    e = np.asarray(e)
    A = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, lab = connected_components(A, directed=False)
    used = np.unique(np.concatenate([np.asarray(q) for q in quads]))
    return [used[lab[used] == l] for l in np.unique(lab[used])]


def sphere_fit(p: np.ndarray) -> tuple[np.ndarray, float]:
    A = np.c_[2 * p, np.ones(len(p))]
    b = (p ** 2).sum(1)
    x = np.linalg.lstsq(A, b, rcond=None)[0]
    c = x[:3]
    return c, float(np.sqrt(x[3] + c @ c))


def edge_graph(triangles: np.ndarray, pos: np.ndarray, n: int):
    e = M.edges_of(triangles)
    w = np.linalg.norm(pos[e[:, 0]] - pos[e[:, 1]], axis=1)
    return coo_matrix((np.r_[w, w], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n)).tocsr()


def lateral_loop(topo: M.QuadTopology, pos: np.ndarray, seed: int) -> np.ndarray:
    """The closed edge loop through ``seed`` that leaves it sideways (+x first)."""
    nb = sorted(topo.vertex_neighbours[seed], key=lambda k: -abs(pos[k, 0] - pos[seed, 0]))
    for k in nb:
        loop = topo.loop(seed, k)
        if loop[-1] == loop[0] and len(loop) > 8:
            return np.asarray(loop[:-1])
    raise SystemExit(f"no closed lateral loop through vertex {seed}")


def split_halves(loop: np.ndarray, pos: np.ndarray, side_axis_y: float):
    """Split a closed contour loop into its upper and lower halves (each from the left
    corner to the right corner) and return (upper, lower, left_corner, right_corner)."""
    x = pos[loop, 0]
    il, ir = int(np.argmax(x)), int(np.argmin(x))
    n = len(loop)
    a = [loop[(il + k) % n] for k in range(((ir - il) % n) + 1)]
    b = [loop[(ir + k) % n] for k in range(((il - ir) % n) + 1)]
    b = b[::-1]  # also from the left corner to the right corner
    ya, yb = pos[a, 1].mean(), pos[b, 1].mean()
    upper, lower = (a, b) if ya > yb else (b, a)
    return np.asarray(upper), np.asarray(lower), loop[il], loop[ir]


def point_on_polyline_at_x(poly: np.ndarray, pos: np.ndarray, x: float):
    """Weights (2 vertices) of the point of the polyline where it crosses ``x``."""
    px = pos[poly, 0]
    for k in range(len(poly) - 1):
        x0, x1 = px[k], px[k + 1]
        if (x0 - x) * (x1 - x) <= 0 and x0 != x1:
            t = (x - x0) / (x1 - x0)
            return [int(poly[k]), int(poly[k + 1])], [1.0 - t, t]
    raise SystemExit(f"polyline does not cross x={x}")


# ----------------------------------------------------------------------------- neutral

def close_lips(pos, tri, n, inner_upper, inner_lower):
    """Move the two halves of the lip contact loop onto each other (y only)."""
    def interp_y(half, x):
        hx, hy = pos[half, 0], pos[half, 1]
        o = np.argsort(hx)
        return np.interp(x, hx[o], hy[o])

    seeds, disp = [], []
    for half, other, sign in ((inner_upper[1:-1], inner_lower, -1.0), (inner_lower[1:-1], inner_upper, 1.0)):
        for v in half:
            gap = abs(pos[v, 1] - interp_y(other, pos[v, 0]))
            move = max(gap - LIP_GAP_LEFT, 0.0) / 2.0
            seeds.append(int(v))
            disp.append((0.0, sign * move, 0.0))
    seeds = np.asarray(seeds)
    disp = np.asarray(disp)
    graph = edge_graph(tri, pos, n)
    radius = 0.06
    dist, _, src = dijkstra(graph, indices=seeds, min_only=True, return_predecessors=True, limit=radius)
    ok = np.isfinite(dist)
    s = np.clip(1.0 - dist[ok] / radius, 0.0, 1.0)
    w = s * s * (3.0 - 2.0 * s)
    where = {int(v): k for k, v in enumerate(seeds)}
    d = np.zeros_like(pos)
    d[ok] = disp[[where[int(v)] for v in src[ok]]] * w[:, None]
    max_gap_before = max(abs(pos[v, 1] - interp_y(inner_lower, pos[v, 0])) for v in inner_upper[1:-1])
    return pos + d, max_gap_before


def flatten_neck(pos, tri, skin_range, y_cut):
    """Slide every skin vertex below ``y_cut`` up its mesh column onto the plane
    y = y_cut, so that the neck ends in a clean horizontal cut."""
    lo, hi = skin_range
    skin_tri = tri[tri[:, 0] < hi]
    nb = M.neighbours(skin_tri, len(pos))
    pos = pos.copy()
    low = [v for v in range(lo, hi) if pos[v, 1] < y_cut]
    for v in sorted(low, key=lambda v: -pos[v, 1]):
        u = max(nb[v], key=lambda k: pos[k, 1])
        a, b = pos[v], pos[u]
        if b[1] > y_cut + 1e-9:
            t = (y_cut - a[1]) / (b[1] - a[1])
            pos[v] = a + t * (b - a)
        else:
            pos[v] = (b[0], y_cut, b[2])
    return pos, len(low)


def build_cap(pos, tri, skin_range):
    """Close the neck opening: a fan around the loop centroid with duplicated rim vertices."""
    skin_tri = tri[(tri[:, 0] < skin_range[1])]
    loops = M.boundary_loops(skin_tri)
    if len(loops) != 1:
        raise SystemExit(f"expected one skin boundary (the neck), found {len(loops)}")
    loop = loops[0]
    rim = pos[loop]
    centre = rim.mean(0)
    return loop, centre


# ----------------------------------------------------------------------------- points

class FP:
    """A feature point: sum(weights * vertices) + offset, plus optionally a distance
    along the surface normal at the anchor (the normal of the given triangles)."""

    def __init__(self, part, vertices, weights, offset=(0.0, 0.0, 0.0), how="",
                 normal_offset=0.0, normal_tris=()):
        self.part = part
        self.vertices = [int(v) for v in vertices]
        self.weights = [float(w) for w in weights]
        self.offset = [float(o) for o in offset]
        self.normal_offset = float(normal_offset)
        self.normal_tris = [[int(i) for i in t] for t in normal_tris]
        self.how = how

    def position(self, pos):
        p = np.asarray(self.offset, dtype=np.float64).copy()
        for v, w in zip(self.vertices, self.weights):
            p += w * pos[v]
        if self.normal_offset:
            t = np.asarray(self.normal_tris)
            n = np.cross(pos[t[:, 1]] - pos[t[:, 0]], pos[t[:, 2]] - pos[t[:, 0]]).sum(0)
            p += self.normal_offset * n / np.linalg.norm(n)
        return p

    def mirrored(self, mirror):
        return FP(self.part, [mirror[v] for v in self.vertices], self.weights,
                  (-self.offset[0], self.offset[1], self.offset[2]), "mirror of left point",
                  self.normal_offset, [[mirror[i] for i in t][::-1] for t in self.normal_tris])

    def as_json(self, pos):
        d = {"part": self.part, "vertices": self.vertices,
             "weights": [round(w, 6) for w in self.weights]}
        if any(self.offset):
            d["offset"] = [round(o, 6) for o in self.offset]
        if self.normal_offset:
            d["normal_offset"] = self.normal_offset
            d["normal_triangles"] = self.normal_tris
        d["position"] = [round(float(c), 6) for c in self.position(pos)]
        d["placement"] = self.how
        return d


def place_feature_points(pos, tri, ranges, mirror, info):
    """The placement rules, left side first (x > 0), then mirrored."""
    lo, hi = ranges["skin"]
    skin_tri = tri[(tri[:, 0] >= lo) & (tri[:, 0] < hi)]
    part_tri = {p: tri[(tri[:, 0] >= ranges[p][0]) & (tri[:, 0] < ranges[p][1])] for p in ranges}
    fp: dict[str, FP] = {}
    skin = np.arange(lo, hi)
    mid = skin[np.abs(pos[skin, 0]) < 1e-4]

    def ray(part_tris, origin, direction, how, part="skin"):
        t, k, b = M.ray_hits(pos, part_tris, np.asarray([origin], float), np.asarray(direction, float))
        if k[0] < 0:
            raise SystemExit(f"ray for {how} missed: {origin} {direction}")
        return FP(part, part_tris[k[0]], b[0], how=how)

    def front(x, y, how):
        return ray(skin_tri, (x, y, 10.0), (0, 0, -1), how)

    def vertex(v, how, part="skin"):
        return FP(part, [v], [1.0], how=how)

    # --- lips (groups 2 and 8) -----------------------------------------------------
    iu, il_, icl, icr = info["inner_upper"], info["inner_lower"], info["inner_corner_l"], info["inner_corner_r"]
    ou, ol, ocl, ocr = info["outer_upper"], info["outer_lower"], info["outer_corner_l"], info["outer_corner_r"]
    mid_of = lambda half: int(half[np.argmin(np.abs(pos[half, 0]))])  # noqa: E731
    fp["2.2"] = vertex(mid_of(iu), "midline vertex of the upper half of the lip contact loop")
    fp["2.3"] = vertex(mid_of(il_), "midline vertex of the lower half of the lip contact loop")
    fp["2.4"] = vertex(icl, "left end (max x) of the lip contact loop")
    fp["8.1"] = vertex(mid_of(ou), "midline vertex of the upper vermilion-border loop")
    fp["8.2"] = vertex(mid_of(ol), "midline vertex of the lower vermilion-border loop")
    fp["8.3"] = vertex(ocl, "left end (max x) of the vermilion-border loop")
    left = lambda half: half[pos[half, 0] >= -1e-9]  # noqa: E731
    x = (pos[fp["2.2"].vertices[0], 0] + pos[icl, 0]) / 2
    fp["2.6"] = FP("skin", *point_on_polyline_at_x(left(iu), pos, x), how="upper inner contour at x=(2.2.x+2.4.x)/2")
    fp["2.8"] = FP("skin", *point_on_polyline_at_x(left(il_), pos, x), how="lower inner contour at x=(2.3.x+2.4.x)/2")
    x = (pos[fp["8.1"].vertices[0], 0] + pos[ocl, 0]) / 2
    fp["8.5"] = FP("skin", *point_on_polyline_at_x(left(ou), pos, x), how="upper outer contour at x=(8.1.x+8.3.x)/2")
    fp["8.7"] = FP("skin", *point_on_polyline_at_x(left(ol), pos, x), how="lower outer contour at x=(8.2.x+8.3.x)/2")
    lu = left(ou)
    fp["8.10"] = vertex(int(lu[np.argmax(pos[lu, 1])]), "highest vertex of the left upper vermilion border (Cupid's bow)")

    # --- nose (group 9) --------------------------------------------------------------
    nose_tip = int(mid[np.argmax(pos[mid, 2])])
    fp["9.3"] = vertex(nose_tip, "most anterior midline vertex (pronasale)")
    y81 = fp["8.1"].position(pos)[1]
    between = mid[(pos[mid, 1] < pos[nose_tip, 1]) & (pos[mid, 1] > y81) & (pos[mid, 2] > pos[nose_tip, 2] - 0.4)]
    # only the outer profile: a midline vertex that a ray from the front reaches first
    # (the vestibule behind the upper lip is midline too, and deeper)
    front_z = np.array([ray(skin_tri, (0.0, pos[v, 1], 10.0), (0, 0, -1), "").position(pos)[2] for v in between])
    between = between[pos[between, 2] > front_z - 1e-3]
    sn = int(between[np.argmin(pos[between, 2])])
    fp["9.15"] = vertex(sn, "most posterior midline vertex between nose tip and upper lip (subnasale)")
    ysn, zsn = pos[sn, 1], pos[sn, 2]
    ytip = pos[nose_tip, 1]
    alare = HAND_PICKED["9.1"]
    fp["9.1"] = vertex(alare, "most lateral point of the left ala, in the alar-facial groove (hand-picked)")
    xa = pos[alare, 0]

    # --- eyes (group 3) --------------------------------------------------------------
    eu, el, ecl, ecr = info["eye_upper"], info["eye_lower"], info["eye_corner_l"], info["eye_corner_r"]
    fp["3.7"] = vertex(ecl, "lateral end (max x) of the left lid-contact loop")
    fp["3.11"] = vertex(ecr, "medial end (min x) of the left lid-contact loop")
    xm = (pos[ecl, 0] + pos[ecr, 0]) / 2
    fp["3.1"] = FP("skin", *point_on_polyline_at_x(eu, pos, xm), how="upper lid-contact loop at x=(3.7.x+3.11.x)/2")
    fp["3.3"] = FP("skin", *point_on_polyline_at_x(el, pos, xm), how="lower lid-contact loop at x=(3.7.x+3.11.x)/2")
    irisd0 = fp["3.1"].position(pos)[1] - fp["3.3"].position(pos)[1]
    c = info["eye_centre_l"]
    cornea_tri = info["cornea_tri_l"]
    fp["3.5"] = ray(cornea_tri, c, (0, 0, 1), "cornea apex on the gaze axis (+z) from the eye centre", part="eye_l")
    y31, y33 = fp["3.1"].position(pos)[1], fp["3.3"].position(pos)[1]
    fp["3.13"] = front(xm, y31 + 0.6 * irisd0, "front surface 0.6 IRISD0 above 3.1 (upper lid fold)")
    fp["3.9"] = front(xm, y33 - 0.5 * irisd0, "front surface 0.5 IRISD0 below 3.3 (lower lid-cheek junction)")
    ypupil = c[1]

    # --- eyebrows (group 4) ----------------------------------------------------------
    x311, x37 = pos[ecr, 0], pos[ecl, 0]
    fp["4.1"] = front(x311 - 0.015, ypupil + 0.15, "front surface above the inner eye corner, 0.15 above the pupils")
    fp["4.3"] = front(c[0] + 0.04, ypupil + 0.195, "front surface above the lateral iris edge, 0.195 above the pupils")
    fp["4.5"] = front(x37 + 0.06, ypupil + 0.14, "front surface beyond the outer eye corner, 0.14 above the pupils")

    # --- nose bone ---------------------------------------------------------------------
    fp["9.7"] = front(0.4 * x311, pos[ecr, 1], "front surface at 0.4 x(3.11), height of the inner eye corner")
    y97 = fp["9.7"].position(pos)[1]
    y912 = (y97 + ytip) / 2
    fp["9.12"] = front(0.0, y912, "midline front surface at y=(9.6.y+9.3.y)/2")
    fp["9.13"] = front(fp["9.7"].position(pos)[0] * 1.15, y912, "front surface at y=9.12.y beside the nose bone")
    fp["9.5"] = vertex(HAND_PICKED["9.5"], "lowest point of the left alar base, where it meets the lip (hand-picked)")

    # --- chin (group 2) -------------------------------------------------------------------
    y82 = fp["8.2"].position(pos)[1]
    chin = mid[(pos[mid, 1] < y82 - 0.05) & (pos[mid, 2] > 0.9)]
    gn = int(chin[np.argmax(pos[chin, 2] - pos[chin, 1])])
    fp["2.1"] = vertex(gn, "most antero-inferior midline vertex of the chin (gnathion)")
    boss = mid[(pos[mid, 1] < y82 - 0.03) & (pos[mid, 1] > pos[gn, 1])]
    pg = int(boss[np.argmax(pos[boss, 2])])
    fp["2.10"] = vertex(pg, "most anterior midline vertex of the chin (pogonion)")
    x83, x87 = pos[ocl, 0], fp["8.7"].position(pos)[0]
    fp["2.11"] = front((x83 + x87) / 2, (pos[gn, 1] + pos[pg, 1]) / 2, "front surface at x=(8.3.x+8.7.x)/2, y=(2.1.y+2.10.y)/2")

    # --- cheeks (group 5) -------------------------------------------------------------
    y83 = pos[ocl, 1]
    fp["5.1"] = front(x37, y83, "front surface below the outer eye corner at the height of 8.3")
    fp["5.3"] = front((c[0] + x37) / 2, ysn + 0.6 * (y912 - ysn), "front surface x=(3.5.x+3.7.x)/2 between 9.15 and 9.12")

    # --- ears (group 10) ---------------------------------------------------------------
    for lab, what in (("10.1", "top of the left helix"), ("10.3", "posterior rim of the left helix at mid-height"),
                      ("10.5", "bottom of the left lobe"), ("10.7", "front of the lobe where it joins the cheek"),
                      ("10.9", "front of the helix root where it joins the head")):
        fp[lab] = vertex(HAND_PICKED[lab], what + " (hand-picked)")

    # --- jaw (group 2) ---------------------------------------------------------------
    lobe = pos[HAND_PICKED["10.5"]]
    fp["2.13"] = ray(skin_tri, (3.0, lobe[1] - 0.2, lobe[2] + 0.1), (-1, 0, 0),
                     "side surface 0.2 below and 0.1 in front of the lobe bottom 10.5 (gonion)")

    # --- hair line, skull (group 11) --------------------------------------------------
    y41 = fp["4.1"].position(pos)[1]
    y111 = y41 + (y41 - ysn)
    fp["11.1"] = front(0.0, y111, "midline front surface one brow-to-subnasale distance above the brows")
    fp["11.3"] = front(fp["4.5"].position(pos)[0], y111 - 0.08, "front surface above 4.5, 0.08 below 11.1")
    crown = int(mid[np.argmax(pos[mid, 1])])
    fp["11.4"] = vertex(crown, "highest midline vertex (vertex of the skull)")
    fp["11.5"] = FP("skin", [crown], [1.0], normal_offset=0.1, normal_tris=skin_tri[np.any(skin_tri == crown, axis=1)],
                    how="0.1 (1 cm of notional hair) out from 11.4 along the surface normal")
    fp["11.6"] = ray(skin_tri, (0.0, ypupil, -10.0), (0, 0, 1), "midline back surface at the height of the pupils")

    # --- tongue (group 6) -------------------------------------------------------------
    tlo, thi = ranges["tongue"]
    tv = np.arange(tlo, thi)
    tmid = tv[np.abs(pos[tv, 0]) < 1e-4]
    tip = int(tmid[np.argmax(pos[tmid, 2])])
    fp["6.1"] = vertex(tip, "most anterior midline tongue vertex", part="tongue")
    zc = (pos[tip, 2] + pos[tv, 2].min()) / 2
    fp["6.2"] = ray(part_tri["tongue"], (0.0, 9.0, zc), (0, -1, 0), "top of the tongue, midline, half-way along it", part="tongue")
    y62 = fp["6.2"].position(pos)[1]
    near = tv[np.abs(pos[tv, 2] - zc) < 0.05]
    yb = pos[near[np.argmax(pos[near, 0])], 1]
    fp["6.3"] = ray(part_tri["tongue"], (3.0, yb, zc), (-1, 0, 0), "left border of the tongue at z=6.2.z", part="tongue")

    # --- teeth (group 9) --------------------------------------------------------------
    for label_top, label_bottom, part, top_how, bottom_how in (
            ("9.8", "9.10", "teeth_upper", "highest points (gum line) of the two upper central incisors, averaged",
             "lowest points (incisal edges) of the two upper central incisors, averaged"),
            ("9.11", "9.9", "teeth_lower", "highest points (incisal edges) of the two lower central incisors, averaged",
             "lowest points (gum line) of the two lower central incisors, averaged")):
        inc = info[f"incisor_{part}"]
        vt = int(inc[np.argmax(pos[inc, 1])])
        vb = int(inc[np.argmin(pos[inc, 1])])
        fp[label_top] = FP(part, [vt, mirror[vt]], [0.5, 0.5], how=top_how)
        fp[label_bottom] = FP(part, [vb, mirror[vb]], [0.5, 0.5], how=bottom_how)

    # --- top of the spine (group 7) -----------------------------------------------------
    canal = (pos[HAND_PICKED["10.9"]] + pos[HAND_PICKED["10.7"]]) / 2
    fp["7.1"] = FP(None, [], [], offset=(0.0, canal[1] - 0.28, canal[2] - 0.08),
                   how="midline, 0.28 below and 0.08 behind the ear canal (between 10.7 and 10.9): the atlanto-occipital joint")

    # mirror the left points
    out: dict[str, FP] = {}
    for p in tables.feature_points():
        lab = p.label
        if lab in fp:
            out[lab] = fp[lab]
    for p in tables.feature_points():
        lab = p.label
        if lab not in out:
            src = tables.mirror_label(lab)
            if src not in fp:
                raise SystemExit(f"no rule places {lab} or its mirror {src}")
            m = fp[src].mirrored(mirror)
            if m.part == "eye_l":
                m.part = "eye_r"
            out[lab] = m
    return out


# ----------------------------------------------------------------------------- albedo

SKIN = np.array([0.60, 0.37, 0.27])
LIP = np.array([0.50, 0.20, 0.19])
BROW = np.array([0.10, 0.065, 0.045])
MOUTH = np.array([0.20, 0.05, 0.05])
SOCKET = np.array([0.55, 0.30, 0.28])


def smoothstep(e0, e1, x):
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def bake_albedo(pos, tri, n, ranges, info, fps):
    lo, hi = ranges["skin"]
    albedo = np.zeros((n, 3))
    material = np.zeros(n, dtype=np.uint8)
    skin = np.arange(lo, hi)
    albedo[skin] = SKIN
    material[skin] = MATERIALS["skin"]
    # skin graph without a set of vertices -> the component on the far side
    skin_tri = tri[(tri[:, 0] >= lo) & (tri[:, 0] < hi)]
    graph = edge_graph(skin_tri, pos, n)
    top = fps["11.4"].vertices[0]

    def inside(cut):
        keep = np.ones(n, bool)
        keep[cut] = False
        g = graph.tocoo()
        m = keep[g.row] & keep[g.col]
        A = coo_matrix((g.data[m], (g.row[m], g.col[m])), shape=(n, n))
        _, lab = connected_components(A, directed=False)
        res = np.zeros(n, bool)
        res[skin] = lab[skin] != lab[top]
        res[cut] = False
        return res

    inner_loop = np.r_[info["inner_upper"], info["inner_lower"]]
    outer_loop = np.r_[info["outer_upper"], info["outer_lower"]]
    mouth = inside(inner_loop)
    lips = inside(outer_loop) & ~mouth
    lips[inner_loop] = True
    lips[outer_loop] = True
    # lips: a per-vertex weight that the shader sharpens into a crisp vermilion border
    # (the 0.5 iso-line runs 20 % of the way from the border loop to the next loop out)
    lip = np.zeros(n, np.float32)
    lip[lips] = 1.0
    lip[outer_loop] = 0.62
    # mouth interior: darker with depth
    d_in, _, _ = dijkstra(graph, indices=inner_loop, min_only=True, return_predecessors=True)
    t = smoothstep(0.0, 0.08, d_in[mouth])[:, None]
    albedo[mouth] = LIP * (1 - t) + MOUTH * t
    material[mouth] = MATERIALS["mouth"]
    # eye sockets behind the lid contact loops
    for key in ("eye_loop_l", "eye_loop_r"):
        sock = inside(info[key])
        albedo[sock] = SOCKET
        material[sock] = MATERIALS["socket"]
    # eyebrows: a band along 4.1 - 4.3 - 4.5 (and mirrored), tapering outwards
    for a, b, cc in (("4.1", "4.3", "4.5"), ("4.2", "4.4", "4.6")):
        pa, pb, pc = (fps[k].position(pos) for k in (a, b, cc))
        curve = np.array([_bezier(pa, pb, pc, t) for t in np.linspace(0, 1, 40)])
        widths = np.linspace(0.055, 0.025, 40)
        dist = np.linalg.norm(pos[skin, None, :] - curve[None], axis=2)
        k = np.argmin(dist / widths[None], axis=1)
        r = dist[np.arange(len(skin)), k] / widths[k]
        wb = (1.0 - smoothstep(0.25, 1.0, r)) * 0.85
        albedo[skin] = albedo[skin] * (1 - wb[:, None]) + BROW * wb[:, None]
    # other parts
    for part, mat, col in (("teeth_upper", "teeth", (0.92, 0.89, 0.80)), ("teeth_lower", "teeth", (0.92, 0.89, 0.80)),
                           ("tongue", "tongue", (0.72, 0.32, 0.32))):
        a, b = ranges[part]
        albedo[a:b] = col
        material[a:b] = MATERIALS[mat]
    for part in ("teeth_upper", "teeth_lower"):
        gum = info[f"gum_{part}"]
        albedo[gum] = (0.78, 0.40, 0.40)
        material[gum] = MATERIALS["gum"]
    for side in ("l", "r"):
        a, b = ranges[f"eye_{side}"]
        albedo[a:b] = (0.95, 0.94, 0.92)
        material[a:b] = MATERIALS["eye"]
        material[info[f"cornea_{side}"]] = MATERIALS["cornea"]
    lip[mouth] = 1.0
    return albedo.astype(np.float32), material, lip


def _bezier(a, b, c, t):
    # quadratic curve through a (t=0), b (t=0.5), c (t=1)
    ctrl = 2 * b - 0.5 * (a + c)
    return (1 - t) ** 2 * a + 2 * (1 - t) * t * ctrl + t * t * c


# ----------------------------------------------------------------------------- main

def build(args):
    parts = load_parts(SOURCE)
    report: list[str] = decimate_teeth(parts)
    pos = parts.positions.copy()
    ranges = dict(parts.ranges)
    quads_all = [q for p in PART_NAMES for q in parts.quads[p]]
    tri = M.triangulate(quads_all)
    n = len(pos)
    info: dict = {}

    mirror = M.mirror_map(pos, 2e-4)
    # --- eyes ---------------------------------------------------------------------------
    for side in ("l", "r"):
        comps = components(parts.quads[f"eye_{side}"], n)
        assert len(comps) == 2
        k_cornea = int(np.argmax([pos[cpt, 2].max() for cpt in comps]))   # the cornea reaches furthest forward
        cornea, ball = comps[k_cornea], comps[1 - k_cornea]
        c0, _ = sphere_fit(pos[ball])
        d = pos[ball] - c0
        ang = np.degrees(np.arccos(np.clip(d[:, 2] / np.linalg.norm(d, axis=1), -1, 1)))
        c, r = sphere_fit(pos[ball][ang > 30])
        info[f"cornea_{side}"] = cornea
        info[f"ball_{side}"] = ball
        info[f"eye_centre_{side}"] = c
        info[f"eye_radius_{side}"] = r
        g = pos[cornea] - c
        apex = g[np.argsort(-np.linalg.norm(g, axis=1))[:16]].mean(0)
        report.append(f"eye_{side}: centre {np.round(c, 4)}, radius {r:.4f}, gaze {np.round(apex / np.linalg.norm(apex), 4)}")
    # lid contact loop of the left eye: the skin loop touching the eyeball above the pupil
    topo = M.QuadTopology(parts.quads["skin"])
    c = info["eye_centre_l"]
    skin = np.arange(*ranges["skin"])
    cand = skin[(np.abs(pos[skin, 0] - c[0]) < 0.02) & (pos[skin, 1] > c[1] + 0.02) & (pos[skin, 1] < c[1] + 0.1)
                & (pos[skin, 2] > c[2])]
    dist = np.linalg.norm(pos[cand] - c, axis=1)
    r_eye = info["eye_radius_l"]
    outside = cand[(dist >= r_eye) & (dist < 1.1 * r_eye)]
    seed = int(outside[np.argmin(pos[outside, 1])])   # the lid margin: lowest lid vertex outside the ball
    loop = lateral_loop(topo, pos, seed)
    upper, lower, cl, cr = split_halves(loop, pos, c[1])
    info.update(eye_loop_l=loop, eye_upper=upper, eye_lower=lower, eye_corner_l=cl, eye_corner_r=cr)
    info["eye_loop_r"] = np.asarray([mirror[v] for v in loop])
    xm = (pos[cl, 0] + pos[cr, 0]) / 2
    y_up = np.interp(xm, *_sorted_xy(pos, upper))
    y_lo = np.interp(xm, *_sorted_xy(pos, lower))
    lid_mid = (y_up + y_lo) / 2
    dy = lid_mid - c[1]
    for side in ("l", "r"):
        a, b = ranges[f"eye_{side}"]
        pos[a:b, 1] += dy
        info[f"eye_centre_{side}"] = info[f"eye_centre_{side}"] + (0, dy, 0)
    irisd0 = y_up - y_lo
    report.append(f"eyes raised by {dy:.5f} to centre the iris in the lid opening; IRISD0 = {irisd0:.5f}")
    # cornea triangles for the pupil ray
    for side in ("l", "r"):
        corn = np.zeros(n, bool)
        corn[info[f"cornea_{side}"]] = True
        info[f"cornea_tri_{side}"] = tri[corn[tri[:, 0]]]

    # --- lips ---------------------------------------------------------------------------
    inner = lateral_loop(topo, pos, SEED_INNER_LIP_UPPER)
    iu, il, icl, icr = split_halves(inner, pos, 0)
    outer = lateral_loop(topo, pos, SEED_OUTER_LIP_UPPER)
    ou, ol, ocl, ocr = split_halves(outer, pos, 0)
    skin_tri = tri[tri[:, 0] < ranges["skin"][1]]
    pos, gap = close_lips(pos, skin_tri, n, iu, il)
    report.append(f"lips closed: largest vertical gap of the contact loop was {gap:.5f}")
    # upper/lower pairs along the contact loop: the renderer skips the mouth interior
    # while every pair is as close as in the neutral face (lips sealed)
    lower_x = pos[il[1:-1], 0]
    lip_pairs = np.asarray([(u, il[1:-1][np.argmin(np.abs(lower_x - pos[u, 0]))]) for u in iu[1:-1]], np.int32)
    info.update(inner_upper=iu, inner_lower=il, inner_corner_l=icl, inner_corner_r=icr,
                outer_upper=ou, outer_lower=ol, outer_corner_l=ocl, outer_corner_r=ocr)

    # --- teeth: central incisors and gums -----------------------------------------------
    for part in ("teeth_upper", "teeth_lower"):
        comps = components(parts.quads[part], n)
        comps.sort(key=len)
        gum = comps[-1]
        teeth = comps[:-1]
        info[f"gum_{part}"] = gum
        # the central incisor on the left: the tooth nearest the midline with x > 0
        left = [t for t in teeth if pos[t, 0].mean() > 0]
        inc = min(left, key=lambda t: abs(pos[t, 0].mean()))
        info[f"incisor_{part}"] = inc

    # --- a clean, planar neck cut ---------------------------------------------------------
    pos, moved = flatten_neck(pos, tri, ranges["skin"], NECK_CUT_Y)
    report.append(f"neck cut made planar at y={NECK_CUT_Y}: {moved} vertices slid up their columns")

    # --- feature points ----------------------------------------------------------------
    fps = place_feature_points(pos, tri, ranges, mirror, info)

    # --- neck cap -------------------------------------------------------------------------
    loop, centre = build_cap(pos, tri, ranges["skin"])
    cap_start = ranges["skin"][1]
    k = len(loop)
    new_pos = np.r_[pos[loop], centre[None]]
    rim = np.arange(cap_start, cap_start + k)
    cap_tri = np.c_[rim[(np.arange(k) + 1) % k], rim, np.full(k, cap_start + k)]
    shift = k + 1

    def sh(idx):
        idx = np.asarray(idx)
        return np.where(idx >= cap_start, idx + shift, idx)

    pos = np.r_[pos[:cap_start], new_pos, pos[cap_start:]]
    tri = sh(tri)
    tri = np.r_[tri[tri[:, 0] < cap_start], cap_tri, tri[tri[:, 0] >= cap_start]]
    for key in list(info):
        if key.startswith(("cornea_", "ball_", "gum_", "incisor_")) and not key.startswith("cornea_tri"):
            info[key] = sh(info[key])
    for f in fps.values():
        f.vertices = [int(v) for v in sh(f.vertices)]
        f.normal_tris = [[int(i) for i in sh(t)] for t in f.normal_tris]
    ranges = {p: ((a, b + shift) if p == "skin" else (a + shift, b + shift)) for p, (a, b) in ranges.items()}
    n = len(pos)
    report.append(f"neck closed with {k} rim vertices and one centre vertex")

    albedo, material, lip = bake_albedo(pos, tri, n, ranges, info, fps)
    material[cap_start:cap_start + shift] = MATERIALS["skin"]

    # eye directions (neutral frame), for iris shading
    eye_dir = np.zeros((n, 4), np.float32)
    for side, sgn in (("l", 1.0), ("r", -1.0)):
        a, b = ranges[f"eye_{side}"]
        d = pos[a:b] - info[f"eye_centre_{side}"]
        eye_dir[a:b, :3] = d / np.linalg.norm(d, axis=1, keepdims=True)
        eye_dir[a:b, 3] = sgn

    ao = np.ones(n, np.float32)
    if not args.no_ao:
        from bake_ao import bake_ambient_occlusion
        ao = bake_ambient_occlusion(pos.astype(np.float32), tri.astype(np.int32), directions=args.ao_directions)
        # Inside the closed mouth no light arrives at all.  Bake the mouth parts
        # (cavity, teeth, gums, tongue) as occluded by the teeth, gums and tongue only,
        # as they will be seen when the lips part; the cavity's darkness is its albedo.
        inner = np.isin(material, MOUTH_MATERIALS)
        solid = np.isin(material, (MATERIALS["teeth"], MATERIALS["gum"], MATERIALS["tongue"]))
        ao_inner = bake_ambient_occlusion(pos.astype(np.float32), tri.astype(np.int32),
                                          directions=args.ao_directions,
                                          occluders=tri[solid[tri[:, 0]]].astype(np.int32))
        ao[inner] = ao_inner[inner]
        # and the lips shade the mouth: the deeper inside, the darker
        z_front = (fps["9.10"].position(pos)[2] + fps["2.3"].position(pos)[2]) / 2
        depth = smoothstep(z_front - 0.5, z_front - 0.02, pos[:, 2])
        ao[inner] *= (0.2 + 0.8 * depth[inner]).astype(np.float32)
        ao = np.maximum(ao, AO_FLOOR)

    radius = (info["eye_radius_l"] + info["eye_radius_r"]) / 2
    data = dict(
        positions=pos.astype(np.float32),
        triangles=tri.astype(np.int32),
        part_names=np.asarray(PART_NAMES),
        part_ranges=np.asarray([ranges[p] for p in PART_NAMES], dtype=np.int32),
        material=material,
        albedo=albedo,
        ao=ao,
        lip=lip,
        lip_color=LIP.astype(np.float32),
        lip_pairs=lip_pairs,
        # named contours (vertex loops, each from the left (+x) end to the right end)
        contour_lip_inner_upper=np.asarray(info["inner_upper"], np.int32),
        contour_lip_inner_lower=np.asarray(info["inner_lower"], np.int32),
        contour_lip_outer_upper=np.asarray(info["outer_upper"], np.int32),
        contour_lip_outer_lower=np.asarray(info["outer_lower"], np.int32),
        contour_lid_upper_l=np.asarray(info["eye_upper"], np.int32),
        contour_lid_lower_l=np.asarray(info["eye_lower"], np.int32),
        contour_lid_upper_r=np.asarray([mirror[v] for v in info["eye_upper"]][::-1], np.int32),
        contour_lid_lower_r=np.asarray([mirror[v] for v in info["eye_lower"]][::-1], np.int32),
        eye_dir=eye_dir,
        eye_centres=np.asarray([info["eye_centre_l"], info["eye_centre_r"]], np.float64),
        eye_radius=np.float64(radius),
        iris_radius=np.float64(irisd0 / 2),
        pupil_radius=np.float64(irisd0 / 6),
    )
    out_dir = args.out_dir
    os.makedirs(out_dir, exist_ok=True)
    np.savez_compressed(os.path.join(out_dir, "generic_head.npz"), **data)
    digest = hashlib.sha256(pos.astype(np.float32).tobytes()).hexdigest()[:16]
    doc = {
        "format": "mpeg4face-feature-points/1",
        "head": "generic_head.npz",
        "positions_sha256_16": digest,
        "units": "model units (MakeHuman decimetres)",
        "note": "position = sum(weights[i] * vertex[vertices[i]]) + offset; 'position' is the neutral value",
        "points": {lab: fps[lab].as_json(pos) for lab in tables.feature_point_labels()},
    }
    with open(os.path.join(out_dir, "feature_points.json"), "w") as fh:
        json.dump(doc, fh, indent=1)
        fh.write("\n")
    for line in report:
        print(line)
    print(f"wrote {out_dir}: {n} vertices, {len(tri)} triangles")


def _sorted_xy(pos, half):
    x, y = pos[half, 0], pos[half, 1]
    o = np.argsort(x)
    return x[o], y[o]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--no-ao", action="store_true", help="skip the ambient-occlusion bake (faster)")
    ap.add_argument("--ao-directions", type=int, default=256)
    ap.add_argument("--out-dir", default=OUT_DIR, help="where to write (default: the package data folder)")
    args = ap.parse_args(argv)
    build(args)


if __name__ == "__main__":
    main()
