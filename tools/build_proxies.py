#!/usr/bin/env python3
"""Build the hair, eyebrow and eyelash proxies (package data) from MakeHuman's CC0 proxies.

    python tools/build_proxies.py            # writes decoder/face/data/proxies/*.npz

Each proxy in ``assets/makehuman/proxies/`` is a mesh and a ``.mhclo`` fitting file that
ties every proxy vertex to three vertices of the hm08 base mesh: barycentric weights and
an offset (model units, scaled per axis by the ratio of two base-mesh vertices' distance
to a reference distance).  The generic head keeps the hm08 skin vertices
(``mh_head_index_map.json``), so the binding carries over:

* a vertex tied to three head vertices keeps them and their weights; its offset, scaled
  on the generic head, is stored in that triangle's own frame (edge, in-plane normal to
  it, triangle normal), so it turns and stretches with the skin under personalisation and
  every FAP pose (:mod:`decoder.face.proxies` rebuilds it);
* a vertex tied to hm08 helper geometry that the head does not have (the eyelashes hang
  on helper vertices) is placed where that helper vertex is, then bound the same way to
  the nearest skin triangle of its eyelid.

Faces are split into triangles, and a vertex that carries two texture coordinates
becomes two drawn vertices (``corner`` names the proxy vertex of each drawn one).
"""
from __future__ import annotations

import json
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from decoder.face.head import MATERIALS, load_generic_head
from decoder.face.mesh import closest_surface_points
from decoder.face.proxies import (
    NEAR_SKIN,
    lift_out_of_skin,
    scalp_triangles,
    triangle_frames,
)

ASSETS = os.path.join(ROOT, "assets", "makehuman")
OUT_DIR = os.path.join(ROOT, "decoder", "face", "data", "proxies")
PROXIES = {                       # name -> (kind, folder)
    "short02": ("hair", "hair/short02"), "short04": ("hair", "hair/short04"), "afro01": ("hair", "hair/afro01"),
    "bob01": ("hair", "hair/bob01"), "ponytail01": ("hair", "hair/ponytail01"),
    "eyebrow001": ("eyebrows", "eyebrows/eyebrow001"), "eyebrow006": ("eyebrows", "eyebrows/eyebrow006"),
    "eyelashes01": ("eyelashes", "eyelashes/eyelashes01"),
}


def read_mhclo(path: str):
    """``(refs (P, 3) hm08 indices, weights (P, 3), offsets (P, 3), scales {axis: (a, b, ref)})``;
    a vertex tied to one base vertex has weights (1, 0, 0) and no offset."""
    refs, weights, offsets, scales = [], [], [], {}
    in_verts = False
    with open(path, encoding="utf-8") as f:
        for line in f:
            t = line.split()
            if not t or t[0].startswith("#"):
                continue
            if t[0] in ("x_scale", "y_scale", "z_scale"):
                scales["xyz".index(t[0][0])] = (int(t[1]), int(t[2]), float(t[3]))
            elif t[0] == "verts":
                in_verts = True
            elif in_verts and t[0].lstrip("-").isdigit():
                if len(t) == 9:
                    refs.append([int(x) for x in t[:3]])
                    weights.append([float(x) for x in t[3:6]])
                    offsets.append([float(x) for x in t[6:9]])
                elif len(t) == 1:
                    refs.append([int(t[0])] * 3)
                    weights.append([1.0, 0.0, 0.0])
                    offsets.append([0.0, 0.0, 0.0])
                else:
                    raise ValueError(f"{path}: a verts line with {len(t)} fields")
            elif in_verts and t[0] in ("delete_verts",):
                break
    return np.array(refs), np.array(weights), np.array(offsets), scales


def read_proxy_obj(path: str):
    """``(positions (V, 3), uv (T, 2), triangles as (v, vt) corners (F, 3, 2))``."""
    v, vt, faces = [], [], []
    with open(path, encoding="utf-8") as f:
        for line in f:
            t = line.split()
            if not t:
                continue
            if t[0] == "v":
                v.append([float(x) for x in t[1:4]])
            elif t[0] == "vt":
                vt.append([float(x) for x in t[1:3]])
            elif t[0] == "f":
                corners = [(int(c.split("/")[0]) - 1, int(c.split("/")[1]) - 1) for c in t[1:]]
                for k in range(1, len(corners) - 1):
                    faces.append([corners[0], corners[k], corners[k + 1]])
    return np.array(v), np.array(vt), np.array(faces)


def _outer_skin(head) -> np.ndarray:
    return scalp_triangles(head.positions, head.part_triangles("skin"), head.material, MATERIALS["skin"])


def _out_of_the_skin(head, rest: np.ndarray) -> np.ndarray:
    """Hair vertices that MakeHuman lets dip under the skin (at the temples, by the
    ears) moved out along the skin's normal to ``SCALP_GAP`` above it."""
    return lift_out_of_skin(rest, head.positions, _outer_skin(head))[0]


def _near_the_skin(head, rest: np.ndarray) -> np.ndarray:
    g = np.asarray(head.positions, float)
    _, d, _ = closest_surface_points(rest, g, _outer_skin(head))
    return d < NEAR_SKIN


#: eyebrow feature points per side: inner corner, top, outer corner (x > 0: the face's left)
BROW_POINTS = {1: ("4.1", "4.3", "4.5"), -1: ("4.2", "4.4", "4.6")}


def _brows_on_their_points(head, rest: np.ndarray) -> np.ndarray:
    """MakeHuman's brow cards sit lower than the generic head's eyebrow feature points
    (the top of the brow, 4.3/4.4, is 4 mm above the card; the lid crease, 3.13/3.14,
    under it).  Each brow is stretched along x so that its ends meet the corner points
    (4.1/4.5, 4.2/4.6) and lifted, by an amount interpolated along x, so that its
    inner end's middle, its top and its outer end's middle pass through the three
    points; then laid back on the skin at its own height above it."""
    g = np.asarray(head.positions, float)
    fp = head.feature_point_positions()
    t = _outer_skin(head)
    cp, _, ct = closest_surface_points(rest, g, t)
    nrm = np.cross(g[t[ct, 1]] - g[t[ct, 0]], g[t[ct, 2]] - g[t[ct, 0]])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    height = np.einsum("ij,ij->i", rest - cp, nrm)
    out = rest.copy()
    for sign, (inner, top, outer) in BROW_POINTS.items():
        side = np.flatnonzero(np.sign(rest[:, 0]) == sign)
        ax = np.abs(rest[side, 0])
        a0, a1 = ax.min(), ax.max()
        end = 0.1 * (a1 - a0)
        f_in, f_top, f_out = (np.abs(fp[k][0]) for k in (inner, top, outer))
        # stretch along x: the ends onto the corner points
        new_ax = f_in + (ax - a0) * (f_out - f_in) / (a1 - a0)
        near_top = np.abs(new_ax - f_top) < end
        lift = np.array([fp[inner][1] - rest[side[ax < a0 + end], 1].mean(),
                         fp[top][1] - rest[side[near_top], 1].max(),
                         fp[outer][1] - rest[side[ax > a1 - end], 1].mean()])
        dy = np.interp(new_ax, [f_in, f_top, f_out], lift)
        out[side, 0] = sign * new_ax
        out[side, 1] = rest[side, 1] + dy
    # back onto the skin, at the height each vertex had above it
    cp, _, ct = closest_surface_points(out, g, t)
    nrm = np.cross(g[t[ct, 1]] - g[t[ct, 0]], g[t[ct, 2]] - g[t[ct, 0]])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return cp + height[:, None] * nrm


def _bind_to(points: np.ndarray, g: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each point's closest triangle of ``t`` (vertices ``g``) and the barycentric
    weights of its closest point there: ``(refs (P, 3), weights (P, 3))``."""
    from decoder.face.mesh import barycentric_weights

    cp, _, ct = closest_surface_points(points, g, t)
    return t[ct], barycentric_weights(cp, g[t[ct, 0]], g[t[ct, 1]], g[t[ct, 2]])


#: skin that moves less than this (a fraction of the head's height) under every FAP but
#: the head's rotation is skull
RIGID = 1e-4


def _rigid_skin(head) -> np.ndarray:
    """``(N,)`` bool: the head vertices no FAP moves except the head's rotation (48-50):
    each low-level FAP posed at +-600 on the generic rig."""
    from decoder.face.rig import generic_rig

    rig = generic_rig()
    g = np.asarray(head.positions, float)
    moved = np.zeros(len(g))
    for fap in range(3, 69):
        if fap in (48, 49, 50):
            continue
        for value in (600.0, -600.0):
            v = np.zeros(68)
            v[fap - 1] = value
            moved = np.maximum(moved, np.linalg.norm(np.asarray(rig.pose(v).positions, float) - g, axis=1))
    return moved < RIGID * np.ptp(g[:, 1])


def _read_base(path: str) -> np.ndarray:
    with open(path, encoding="utf-8") as f:
        return np.array([[float(x) for x in line.split()[1:4]] for line in f if line.startswith("v ")])


def build_one(name: str, head, base: np.ndarray, b2s: dict[int, int]) -> dict:
    kind, folder = PROXIES[name]
    d = os.path.join(ASSETS, "proxies", folder)
    refs, weights, offsets, scales = read_mhclo(os.path.join(d, f"{name}.mhclo"))
    pos_obj, uv, faces = read_proxy_obj(os.path.join(d, f"{name}.obj"))
    if len(refs) != len(pos_obj):
        raise ValueError(f"{name}: {len(refs)} fitting lines for {len(pos_obj)} vertices")
    g = np.asarray(head.positions, float)
    # the per-axis offset scale, measured on the generic head (the pairs are head vertices)
    scale_pairs = np.array([[b2s[scales[k][0]], b2s[scales[k][1]]] for k in range(3)])
    scale_ref = np.array([scales[k][2] for k in range(3)])
    axis_scale = np.abs(g[scale_pairs[:, 0], range(3)] - g[scale_pairs[:, 1], range(3)]) / scale_ref
    lut = np.full(len(base), -1)
    lut[list(b2s)] = list(b2s.values())
    head_refs = lut[refs]
    in_head = np.all(head_refs >= 0, axis=1)
    head_refs[~in_head] = 0
    w = weights.copy()
    rest = np.einsum("pk,pkc->pc", w, g[head_refs]) + offsets * axis_scale
    # degenerate binding triangles (repeated vertices) are rebound like the helper-tied ones
    tri_p = g[head_refs]
    area = np.linalg.norm(np.cross(tri_p[:, 1] - tri_p[:, 0], tri_p[:, 2] - tri_p[:, 0]), axis=1)
    loose = ~in_head | (area < 1e-10)
    if np.any(~in_head):
        rest[~in_head] = np.einsum("pk,pkc->pc", weights[~in_head], base[refs[~in_head]]) + offsets[~in_head] * axis_scale
    if kind == "eyebrows":
        rest = _brows_on_their_points(head, rest)
        loose[:] = True
    if np.any(loose):
        t = _outer_skin(head)
        if kind == "eyelashes":
            # the nearest skin of the eyelids: triangles within 3 mm of a lid contour
            lid = np.concatenate([np.asarray(head.contours[c]) for c in head.contours if "lid" in c])
            near = np.linalg.norm(g[t][:, :, None, :] - g[lid][None, None], axis=3).min(axis=(1, 2)) < 0.03
            t = t[near]
        head_refs[loose], w[loose] = _bind_to(rest[loose], g, t)
    if kind == "hair":
        # hair held away from the skin hangs from the skull: bound to skin that a FAP
        # moves (the face), its offset would swing it with every smile and blink, so it
        # is bound to the nearest skin that only turns with the head
        _, d, _ = closest_surface_points(rest, g, _outer_skin(head))
        rigid = _rigid_skin(head)
        swings = (d > NEAR_SKIN) & ~np.all(rigid[head_refs], axis=1)
        hangs = swings.copy()                   # they do not follow a new face: checked at each fit
        if swings.any():
            t = _outer_skin(head)
            head_refs[swings], w[swings] = _bind_to(rest[swings], g, t[np.all(rigid[t], axis=1)])
            loose |= swings
    if kind == "hair":
        rest = _out_of_the_skin(head, rest)
        # the head ends at the neck cut: hair that would hang below it in the air (a
        # ponytail's end) is left out
        keep = rest[faces[:, :, 0], 1].max(axis=1) > g[:, 1].min()
        faces = faces[keep]
        used, inverse = np.unique(faces[:, :, 0], return_inverse=True)
        faces[:, :, 0] = inverse.reshape(faces.shape[:2])
        head_refs, w, rest, loose, hangs = head_refs[used], w[used], rest[used], loose[used], hangs[used]
    base_point = np.einsum("pk,pkc->pc", w, g[head_refs])
    frames = triangle_frames(g[head_refs])
    local = np.einsum("pij,pj->pi", frames, rest - base_point)
    # drawn vertices: one per distinct (vertex, texture coordinate) pair
    pairs, inverse = np.unique(faces.reshape(-1, 2), axis=0, return_inverse=True)
    return {
        "kind": np.array(kind), "name": np.array(name),
        "refs": head_refs.astype(np.int32), "weights": w, "offsets": local,
        "scale_pairs": scale_pairs.astype(np.int32),
        "scale_lengths": np.linalg.norm(g[scale_pairs[:, 0]] - g[scale_pairs[:, 1]], axis=1),
        "corner": pairs[:, 0].astype(np.int32), "uv": uv[pairs[:, 1]].astype(np.float32),
        "triangles": inverse.reshape(-1, 3).astype(np.int32),
        "rebound": loose,
        "near_skin": (_near_the_skin(head, rest) | hangs) if kind == "hair" else np.zeros(len(rest), bool),
    }


def build(out_dir: str = OUT_DIR) -> list[str]:
    head = load_generic_head()
    base = _read_base(os.path.join(ASSETS, "base.obj"))
    with open(os.path.join(ASSETS, "mh_head_index_map.json"), encoding="utf-8") as f:
        m = json.load(f)["skin_vertex_to_basemesh_vertex"]
    b2s = {int(v): int(k) for k, v in m.items()}
    os.makedirs(out_dir, exist_ok=True)
    written = []
    for name in PROXIES:
        data = build_one(name, head, base, b2s)
        path = os.path.join(out_dir, f"{name}.npz")
        tmp = path + ".tmp.npz"
        np.savez_compressed(tmp, **data)
        os.replace(tmp, path)
        written.append(path)
        print(f"{name}: {len(data['refs'])} vertices ({int(data['rebound'].sum())} rebound), "
              f"{len(data['triangles'])} triangles")
    return written


if __name__ == "__main__":
    build()
