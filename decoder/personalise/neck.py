"""A clean neck cut after personalisation and calibration.

The generic head ends in a planar, horizontal cut (y = 5.90) closed by a flat cap with
its own rim vertices.  Feature points, the DFFD and above all a calibration mesh (whose
own lower border is whatever the scanner left) move the skin's rim off that plane and
make its outline ragged.  The scan decides the face, not the cut, so afterwards:

1. the rim (the skin's boundary loop), and the few skin vertices beside it that lie on
   the generic cut's plane, are put back on one horizontal plane, at the rim's mean
   height;
2. its outline in that plane is smoothed: the radius about the rim's centre, as a
   function of the angle, keeps its first :data:`HARMONICS` Fourier harmonics;
3. the change is blended up the neck harmonically over :data:`BLEND_HEIGHT` model units
   (nothing above moves), so no step appears above the cut;
4. the cap's rim copies take the rim's places and its centre the rim's centroid.

The cap faces straight down, so no view preset (all at head height) can see it.
"""
from __future__ import annotations

import numpy as np

from ..face.head import HeadModel

__all__ = ["BLEND_HEIGHT", "HARMONICS", "clean_neck_cut", "neck_loop"]

#: Fourier harmonics of the rim's outline kept (46 rim vertices; the generic head's own
#: outline moves by at most 0.5 mm)
HARMONICS = 10
#: model units above the cut over which the change fades (25 mm)
BLEND_HEIGHT = 0.25


def neck_loop(head: HeadModel) -> tuple[np.ndarray, np.ndarray, int]:
    """``(loop, cap_rim, cap_centre)``: the skin's boundary loop in order, the cap's rim
    vertex at each loop vertex, and the cap's centre vertex (head vertex indices).
    Cached on the head."""
    got = head._cache.get("neck_loop")
    if got is not None:
        return got
    skin = head.part("skin")
    tri = np.asarray(head.triangles, np.int64)
    in_skin = np.all((tri >= skin.start) & (tri < skin.stop), axis=1)
    t = tri[in_skin]
    e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    u, c = np.unique(e, axis=0, return_counts=True)
    border = u[c == 1]
    p = np.asarray(head.positions, float)
    # two boundary loops share positions: the skin's rim and the cap's own rim (the one
    # whose triangles fan around a single vertex)
    loops = _loops(border)
    if len(loops) != 2:
        raise ValueError(f"the head's skin has {len(loops)} open borders, not the neck cut's two")
    fan = [_is_fan(lp, t) for lp in loops]
    if sorted(fan) != [False, True]:
        raise ValueError("the neck cut has no cap")
    loop, cap_loop = (loops[0], loops[1]) if fan[1] else (loops[1], loops[0])
    # the cap rim vertex at each skin rim vertex (same position in the generic head)
    d = np.linalg.norm(p[loop][:, None] - p[cap_loop][None], axis=2)
    cap_rim = cap_loop[np.argmin(d, axis=1)]
    cap_tri = t[np.any(np.isin(t, cap_loop), axis=1)]
    centre = np.setdiff1d(np.unique(cap_tri), cap_loop)
    if len(centre) != 1:
        raise ValueError("the neck cap has no single centre vertex")
    got = (loop, cap_rim, int(centre[0]))
    head._cache["neck_loop"] = got
    return got


def _is_fan(loop: np.ndarray, t: np.ndarray) -> bool:
    """The loop's triangles fan around one vertex outside it (the cap)."""
    tl = t[np.any(np.isin(t, loop), axis=1)]
    return len(np.setdiff1d(np.unique(tl), loop)) == 1


def _loops(edges: np.ndarray) -> list[np.ndarray]:
    nxt: dict[int, list[int]] = {}
    for a, b in edges:
        nxt.setdefault(int(a), []).append(int(b))
        nxt.setdefault(int(b), []).append(int(a))
    seen: set[int] = set()
    out = []
    for start in nxt:
        if start in seen:
            continue
        loop = [start]
        seen.add(start)
        prev, cur = None, start
        while True:
            options = [v for v in nxt[cur] if v != prev and v not in seen]
            if not options:
                break
            prev, cur = cur, options[0]
            loop.append(cur)
            seen.add(cur)
        out.append(np.array(loop, np.int64))
    return out


def clean_neck_cut(generic: HeadModel, positions: np.ndarray) -> np.ndarray:
    """``positions`` (N, 3, model units, the generic head's frame) of a personalised
    head with its neck cut planar, horizontal and smooth (see the module's steps); the
    generic head's topology gives the rim and the cap."""
    from ..face.fap_fields import cotangent_laplacian
    from .degenerate import lstsq, require_finite, spsolve

    loop, cap_rim, centre = neck_loop(generic)
    q = np.array(positions, float)
    require_finite("the head's neck", q)
    r = q[loop]
    y = float(r[:, 1].mean())
    c = r[:, [0, 2]].mean(axis=0)
    rel = r[:, [0, 2]] - c
    ang = np.arctan2(rel[:, 1], rel[:, 0])
    rad = np.linalg.norm(rel, axis=1)
    # least-squares Fourier series of the radius over the rim's angles
    k = np.arange(1, HARMONICS + 1)
    A = np.c_[np.ones(len(ang)), np.cos(np.outer(ang, k)), np.sin(np.outer(ang, k))]
    coef = lstsq(A, rad, "the neck's cut", min_rows=A.shape[1])
    smooth = A @ coef
    new = np.empty_like(r)
    new[:, 0] = c[0] + smooth * np.cos(ang)
    new[:, 2] = c[1] + smooth * np.sin(ang)
    new[:, 1] = y
    delta = new - r
    # blend the change up the neck: harmonic in the skin (cap excluded), fixed on the rim,
    # zero from BLEND_HEIGHT above the cut's generic height
    skin = generic.part("skin")
    g = np.asarray(generic.positions, float)
    tri = np.asarray(generic.triangles, np.int64)
    cap_set = np.zeros(len(g), bool)
    cap_set[cap_rim] = True
    cap_set[centre] = True
    region = np.zeros(len(g), bool)
    region[skin] = g[skin, 1] < g[loop, 1].mean() + BLEND_HEIGHT
    region &= ~cap_set
    t = tri[np.all(region[tri], axis=1)]
    idx = np.flatnonzero(region)
    local = -np.ones(len(g), np.int64)
    local[idx] = np.arange(len(idx))
    L, _ = cotangent_laplacian(g[idx], local[t], len(idx))
    fixed = np.zeros(len(idx), bool)
    fixed[local[loop]] = True
    # skin vertices that lie on the generic cut's plane besides the rim (the lowest ring
    # touches it) go onto the new plane, where they are
    flat = np.setdiff1d(idx[np.abs(g[idx, 1] - g[loop, 1].mean()) < 1e-6], loop)
    fixed[local[flat]] = True
    top = g[idx, 1] >= g[loop, 1].mean() + BLEND_HEIGHT - 0.03        # the region's upper edge
    # vertices on the region's open upper border stay put
    border_top = np.zeros(len(idx), bool)
    e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    u, cnt = np.unique(e, axis=0, return_counts=True)
    border_top[local[np.unique(u[cnt == 1])]] = True
    border_top &= ~fixed
    fixed |= border_top | top
    vals = np.zeros((len(idx), 3))
    vals[local[loop]] = delta
    vals[local[flat], 1] = y - q[flat, 1]
    free = np.flatnonzero(~fixed)
    out = q.copy()
    if len(free):
        Lf = L[free][:, free].tocsc()
        b = -(L[free][:, np.flatnonzero(fixed)] @ vals[fixed])
        from scipy.sparse import diags

        sol = spsolve(Lf + diags(np.full(len(free), 1e-12)), b, "the neck's smooth blend")
        vals[free] = np.asarray(sol).reshape(len(free), 3)
    out[idx] += vals
    out[loop] = new
    out[cap_rim] = new
    out[centre] = np.array([c[0], y, c[1]])
    return out
