#!/usr/bin/env python3
"""Test identities: ground-truth heads in the generic topology, and FDPs made from them.

A test identity is the generic head plus a random mix of the four MakeHuman macro
targets in ``assets/makehuman/targets/macrodetails`` (CC0): young/old x female/male
body shapes, which change the head's proportions.  Its feature points come from the
generic annotation (same topology).  :func:`make_fdp` moves them by a random similarity
transform, as an encoder in another frame and unit would send them.

Used by the tests and the benchmark; it reads the repository's ``assets/`` folder.
"""
from __future__ import annotations

import functools
import json
import os
from dataclasses import dataclass

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ASSETS = os.path.join(ROOT, "assets", "makehuman")
MACROS = ("caucasian-female-young", "caucasian-female-old", "caucasian-male-young", "caucasian-male-old")


def _read_target(path: str) -> dict[int, np.ndarray]:
    out = {}
    with open(path) as fh:
        for line in fh:
            if line.startswith("#") or not line.strip():
                continue
            i, x, y, z = line.split()[:4]
            out[int(i)] = np.array([float(x), float(y), float(z)])
    return out


@functools.cache
def macro_deltas(head_positions_key: int = 0):
    """Per-vertex deltas (4, N, 3) of the macro targets on the generic head."""
    from mpeg4face.decoder.face.head import load_generic_head

    head = load_generic_head()
    with open(os.path.join(ASSETS, "mh_head_index_map.json")) as fh:
        index_map = {int(k): int(v) for k, v in json.load(fh)["skin_vertex_to_basemesh_vertex"].items()}
    n = head.n_vertices
    skin = head.part("skin")
    out = np.zeros((len(MACROS), n, 3))
    p = head.positions
    for m, name in enumerate(MACROS):
        t = _read_target(os.path.join(ASSETS, "targets", "macrodetails", f"{name}.target"))
        d = np.zeros((n, 3))
        have = np.zeros(n, bool)
        for v, b in index_map.items():
            if b in t:
                d[v] = t[b]
            have[v] = True
        # neck-cap vertices copy their nearest hm08 skin vertex
        from scipy.spatial import cKDTree

        known = np.flatnonzero(have[: skin.stop])
        tree = cKDTree(p[known])
        rest = np.setdiff1d(np.arange(skin.start, skin.stop), known)
        if len(rest):
            d[rest] = d[known[tree.query(p[rest])[1]]]
        # rigid parts move with the skin around them: each eyeball with its lid margins,
        # the teeth and tongue with the inside of the lips
        for part, side in (("eye_l", "l"), ("eye_r", "r")):
            ring = np.r_[head.contours[f"lid_upper_{side}"], head.contours[f"lid_lower_{side}"]]
            d[head.part(part)] = d[ring].mean(0)
        for part, around in (("teeth_upper", "lip_inner_upper"), ("teeth_lower", "lip_inner_lower"),
                             ("tongue", "lip_inner_lower")):
            ring = head.contours[around]
            d[head.part(part)] = d[ring].mean(0)
        out[m] = d
    return out


@dataclass
class Identity:
    positions: np.ndarray          # (N, 3) the true head, generic frame and topology
    feature_points: np.ndarray     # (84, 3) its feature points
    weights: np.ndarray


def make_identity(seed: int, strength: float = 1.0) -> Identity:
    from mpeg4face.decoder.face.head import load_generic_head

    head = load_generic_head()
    rng = np.random.default_rng(seed)
    w = rng.dirichlet(np.ones(len(MACROS))) * rng.uniform(0.7, 1.0) * strength
    pos = head.positions + np.tensordot(w, macro_deltas(), axes=1)
    fp = head.feature_points.positions(pos)
    # 7.1 (a free point inside the neck) moves with the skin around it
    labels = head.feature_points.labels
    k = labels.index("7.1")
    near = np.linalg.norm(head.positions[head.part("skin")] - head.feature_point_positions()["7.1"], axis=1) < 0.5
    fp[k] = head.feature_point_positions()["7.1"] + (pos - head.positions)[head.part("skin")][near].mean(0)
    return Identity(pos, fp, w)


def random_similarity(seed: int):
    rng = np.random.default_rng(seed + 1000)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    a, b, c, d = q
    R = np.array([[a*a+b*b-c*c-d*d, 2*(b*c-a*d), 2*(b*d+a*c)],
                  [2*(b*c+a*d), a*a-b*b+c*c-d*d, 2*(c*d-a*b)],
                  [2*(b*d-a*c), 2*(c*d+a*b), a*a-b*b-c*c+d*d]])
    return float(rng.uniform(5.0, 200.0)), R, rng.uniform(-500, 500, 3)


def make_fdp(identity: Identity, seed: int, keep: list[str] | None = None, transform=None):
    """An FDP of ``identity``: its feature points (all, or ``keep``) in a random frame."""
    from mpeg4face.decoder.face import tables
    from mpeg4face.decoder.fdp.definition import FaceDefinition

    s, R, t = transform or random_similarity(seed)
    labels = tables.feature_point_labels()
    pts = s * identity.feature_points @ R.T + t
    chosen = keep if keep is not None else labels
    return FaceDefinition({k: pts[labels.index(k)] for k in chosen}, f"identity-{seed}")


def make_scan(identity: Identity, seed: int, triangles: int = 10000, transform=None):
    """A calibration mesh of ``identity``: its outer skin (no mouth cavity, nostrils or
    eye sockets) remeshed - split once, then simplified to about ``triangles`` triangles
    (fast-simplification, the test extra) - with its vertices and triangles shuffled, in
    the same random frame as :func:`make_fdp` (same ``seed``)."""
    import fast_simplification
    from mpeg4face.decoder.face.head import MATERIALS, load_generic_head
    from mpeg4face.decoder.fdp.surface import Surface

    head = load_generic_head()
    tri = head.part_triangles("skin")
    tri = tri[np.all(head.material[tri] == MATERIALS["skin"], axis=1)]
    used, t = np.unique(tri, return_inverse=True)
    t = t.reshape(-1, 3)
    p = identity.positions[used]
    # split every triangle in four (midpoints): the same surface, a different mesh
    e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    edges, inv = np.unique(e, axis=0, return_inverse=True)
    mid = len(p) + inv.reshape(3, -1).T                       # (T, 3): edges 01, 12, 20
    p = np.r_[p, (p[edges[:, 0]] + p[edges[:, 1]]) / 2]
    a, b, c = t[:, 0], t[:, 1], t[:, 2]
    m01, m12, m20 = mid[:, 0], mid[:, 1], mid[:, 2]
    t = np.concatenate([np.c_[a, m01, m20], np.c_[m01, b, m12], np.c_[m20, m12, c], np.c_[m01, m12, m20]])
    target = 1.0 - triangles / len(t)
    p2, t2 = fast_simplification.simplify(p.astype(np.float32), t.astype(np.int32), target_reduction=target)
    rng = np.random.default_rng(seed + 7)
    perm = rng.permutation(len(p2))
    inv_perm = np.empty_like(perm)
    inv_perm[perm] = np.arange(len(perm))
    p3 = np.asarray(p2, float)[perm]
    t3 = inv_perm[np.asarray(t2, np.int64)][rng.permutation(len(t2))]
    s, R, tr = transform or random_similarity(seed)
    return Surface(s * p3 @ R.T + tr, t3, source=f"scan-{seed}")


def make_face_scan(identity: Identity, seed: int, triangles: int = 10000, transform=None):
    """A calibration mesh of the face only, as a depth camera in front of the person sees
    it: :func:`make_scan` cut in front of the ears (10.9, 10.10) and below the hairline
    (11.1), in the same random frame as :func:`make_fdp` (same ``seed``)."""
    from mpeg4face.decoder.face import tables
    from mpeg4face.decoder.fdp.surface import Surface

    scan = make_scan(identity, seed, triangles, transform=(1.0, np.eye(3), np.zeros(3)))
    labels = tables.feature_point_labels()
    fp = identity.feature_points
    front = max(fp[labels.index("10.9")][2], fp[labels.index("10.10")][2]) + 0.05
    top = fp[labels.index("11.1")][1] - 0.05
    p = scan.positions
    keep_v = (p[:, 2] > front) & (p[:, 1] < top) & (p[:, 1] > fp[labels.index("2.1")][1] - 0.25)
    t = scan.triangles[np.all(keep_v[scan.triangles], axis=1)]
    used, t = np.unique(t, return_inverse=True)
    s, R, tr = transform or random_similarity(seed)
    return Surface(s * p[used] @ R.T + tr, t.reshape(-1, 3), source=f"face-scan-{seed}")
