#!/usr/bin/env python3
"""Build the statistical shape prior (issue 19): the ICT Face Model's identity modes as
displacement fields on the generic head.

1. **Registration, once.** The generic head is personalised to the ICT neutral face by
   the project's own pipeline: the ICT face's feature points (from its 68 landmarks and
   eyeballs, as for the ARKit table) as an FDP, and the ICT neutral's face, head and
   neck as its calibration mesh.  The calibration fit puts every outer skin vertex on
   the ICT surface and says where: an ICT triangle and barycentric coordinates.
2. **Modes.** Each identity mode (one standard deviation, centimetres) is read at those
   places, rotated and scaled into the generic head's frame (the registration's
   similarity), and carried to the hidden skin (mouth cavity, nostrils, eye sockets)
   by harmonic interpolation over the skin.  The eyeballs follow the mode's eyeball
   centres, the teeth and tongue the mean of the ICT teeth; as translations.
3. **What is kept:** the first :data:`MODES` modes (99 % of the model's variance), as
   float16 model units: ``skin`` (K, skin vertices, 3), ``parts`` (K, 5, 3) for eye_l,
   eye_r, teeth_upper, teeth_lower, tongue, and ``sigma`` (K,) each mode's RMS over the
   skin, for the record.

Writes ``decoder/personalise/data/prior/ict_identity.npz`` and copies the ICT licence
next to it.  Reads ``../shared/assets/ict_facekit/`` (MIT).

``--cv``: the cross-validation that chose how many modes the fit uses and its noise
level (``decoder/personalise/prior.py``), on test identities nothing else uses.
"""
from __future__ import annotations

import json
import os
import shutil
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ICT = os.path.join(os.path.dirname(ROOT), "shared", "assets", "ict_facekit")
OUT = os.path.join(ROOT, "decoder", "personalise", "data", "prior")
#: modes kept: 60 of 100 hold 99.2 % of the model's variance (40: 97.9 %, 80: 99.7 %)
MODES = 60
PARTS = ("eye_l", "eye_r", "teeth_upper", "teeth_lower", "tongue")


def triangles(quads: np.ndarray) -> np.ndarray:
    q = np.asarray(quads, np.int64)
    tri = q[:, [0, 1, 2]]
    quad = q[:, 3] != q[:, 2]
    return np.r_[tri, q[quad][:, [0, 2, 3]]]


def main() -> int:
    sys.path.insert(0, os.path.join(ROOT, "tools"))
    from make_arkit_map import ict_feature_points
    from mpeg4face.decoder.face.fap_fields import cotangent_laplacian
    from mpeg4face.decoder.face.head import MATERIALS, load_generic_head
    from mpeg4face.decoder.fdp.definition import FaceDefinition
    from mpeg4face.decoder.fdp.surface import Surface
    from mpeg4face.decoder.personalise.pipeline import personalise
    from scipy.sparse.linalg import splu

    t0 = time.perf_counter()
    d = np.load(os.path.join(ICT, "ict_face_light.npz"))
    neutral = d["neutral"].astype(np.float64)
    ranges = json.loads(str(d["ranges"]))
    tri = triangles(d["quads"])
    last = ranges["head_and_neck"][1]
    surface_tri = tri[np.all(tri <= last, axis=1)]
    head = load_generic_head()
    vertex = ict_feature_points(d, head.feature_point_positions())
    points = {label: neutral[v] for label, v in vertex.items()}
    fdp = FaceDefinition(points=dict(points), source="ICT neutral",
                         calibration=Surface(neutral, surface_tri, source="ICT neutral (face, head and neck)"))
    result = personalise(head, fdp)
    fit = result.calibration.fit
    sim = result.transform
    print(f"registration: {len(points)} feature points, {int(fit.placed.sum())} vertices placed on the ICT surface "
          f"({int(fit.resolved.sum())} by the closest point), {int(fit.filled.sum())} interpolated; "
          f"{time.perf_counter() - t0:.1f} s")
    skin = head.part("skin")
    ns = skin.stop - skin.start
    placed = np.flatnonzero(fit.placed[skin])
    tri_of = surface_tri[fit.triangle[skin][placed]]            # (P, 3) ICT vertices
    bary = fit.barycentric[skin][placed]                         # (P, 3)
    # the modes in the head's frame: rotated and scaled as the registration's similarity
    modes = d["identity"][:MODES].astype(np.float64) @ sim.rotation.T * sim.scale      # (K, V, 3)
    K = len(modes)
    out = np.zeros((K, ns, 3))
    out[:, placed] = np.einsum("pc,kpcx->kpx", bary, modes[:, tri_of])
    # the rest of the skin: harmonic from the placed vertices
    ps = np.asarray(head.positions, float)[skin]
    L, _ = cotangent_laplacian(ps, head.part_triangles("skin") - skin.start, ns)
    known = np.zeros(ns, bool)
    known[placed] = True
    free = np.flatnonzero(~known)
    if len(free):
        A = L[free][:, free].tocsc()
        rhs = -(L[free][:, placed] @ out[:, placed].transpose(1, 0, 2).reshape(len(placed), -1))
        out[:, free] = splu(A).solve(np.asarray(rhs)).reshape(len(free), K, 3).transpose(1, 0, 2)
    # rigid parts: the eyeballs' centres, the teeth (upper and lower alike: the ICT model has one set)
    parts = np.zeros((K, len(PARTS), 3))
    eye_left_is_plus_x = neutral[ranges["eyeball_left"][0]:ranges["eyeball_left"][1] + 1, 0].mean() > 0
    for k, part in enumerate(PARTS):
        if part.startswith("eye"):
            key = ("eyeball_left" if (part == "eye_l") == eye_left_is_plus_x else "eyeball_right")
        else:
            key = "teeth"
        a, b = ranges[key]
        parts[:, k] = modes[:, a:b + 1].mean(axis=1)
    outer = head.material[skin] == MATERIALS["skin"]
    sigma = np.sqrt((out[:, outer] ** 2).sum(axis=2).mean(axis=1))
    os.makedirs(OUT, exist_ok=True)
    path = os.path.join(OUT, "ict_identity.npz")
    tmp = path + ".tmp.npz"
    np.savez_compressed(tmp, skin=out.astype(np.float16), parts=parts.astype(np.float16),
                        sigma=sigma.astype(np.float32), modes=np.int32(K),
                        scale=np.float64(sim.scale), source=np.str_("ICT Face Model light, identity modes 0.."
                                                                       f"{K - 1}, registered by tools/make_identity_prior.py"))
    os.replace(tmp, path)
    shutil.copy(os.path.join(ICT, "LICENSE"), os.path.join(OUT, "ICT-FaceKit-LICENSE.txt"))
    h = float(np.ptp(head.positions[:, 1]))
    print(f"{K} modes: RMS over the outer skin {sigma[0] / h * 100:.2f} % of the head's height (mode 0) .. "
          f"{sigma[-1] / h * 100:.2f} % (mode {K - 1}); {os.path.getsize(path) / 1e6:.2f} MB -> {path}; "
          f"{time.perf_counter() - t0:.1f} s")
    return 0


def cross_validate(seeds=range(100, 120)) -> int:
    """Choose the modes used and the noise level (:mod:`~.decoder.personalise.prior`'s
    MODES and NOISE) on test identities that neither the tests (seeds below 20) nor the
    benchmark (1 to 5) use: the visible-face surface RMS of prior + DFFD over the
    similarity-only error, median and worst, for each setting."""
    sys.path.insert(0, os.path.join(ROOT, "tools"))
    import identities as ids
    from mpeg4face.decoder.face.head import MATERIALS, load_generic_head
    from mpeg4face.decoder.face.mesh import surface_distance
    from mpeg4face.decoder.personalise import prior as prior_module
    from mpeg4face.decoder.personalise.dffd import dffd_weights
    from mpeg4face.decoder.personalise.feature_points import fit_similarity
    from mpeg4face.decoder.personalise.pipeline import personalise

    head = load_generic_head()
    generic = head.feature_points.positions(head.positions)
    weights = dffd_weights(head.positions, generic)
    fp0 = head.feature_point_positions()
    p = head.positions
    m = np.zeros(len(p), bool)
    m[head.part("skin")] = True
    m &= (head.material == MATERIALS["skin"]) & (p[:, 2] > fp0["10.9"][2] + 0.1) & (p[:, 1] > fp0["2.1"][1]) \
        & (p[:, 1] < fp0["11.1"][1])
    idx = np.flatnonzero(m)
    tri = head.part_triangles("skin")
    tri = tri[np.all(m[tri], axis=1)]

    def rms(a, b):
        d = np.r_[surface_distance(a[idx], b, tri), surface_distance(b[idx], a, tri)]
        return float(np.sqrt((d ** 2).mean()))

    cases = []
    for seed in seeds:
        idn = ids.make_identity(seed)
        fdp = ids.make_fdp(idn, seed)
        res = personalise(head, fdp, weights, prior=False)
        truth = fit_similarity(idn.feature_points, res.targets).apply(idn.positions)
        base = rms(fit_similarity(generic, res.targets).apply(p), truth)
        cases.append((idn, fdp, base, rms(res.head.positions, truth) / base))
    print(f"{len(cases)} identities (seeds {min(seeds)}..{max(seeds)}); DFFD alone: median "
          f"{np.median([c[3] for c in cases]):.3f}")
    print("| modes | noise (of head height) | prior + DFFD / similarity: median | worst |")
    print("|---:|---:|---:|---:|")
    keep = prior_module.MODES, prior_module.NOISE
    best = None
    try:
        for modes in (6, 8, 10, 12, 15, 20, 40, 60):
            for noise in (0.001, 0.002, 0.005, 0.01):
                prior_module.MODES, prior_module.NOISE = modes, noise
                out = []
                for idn, fdp, base, _ in cases:
                    res = personalise(head, fdp, weights)
                    truth = fit_similarity(idn.feature_points, res.targets).apply(idn.positions)
                    out.append(rms(res.head.positions, truth) / base)
                med = float(np.median(out))
                print(f"| {modes} | {noise:g} | {med:.3f} | {max(out):.3f} |", flush=True)
                if best is None or med < best[0]:
                    best = (med, modes, noise)
    finally:
        prior_module.MODES, prior_module.NOISE = keep
    print(f"best: {best[1]} modes, noise {best[2]:g} (median {best[0]:.3f}); in use: {keep[0]} modes, "
          f"noise {keep[1]:g}")
    return 0


if __name__ == "__main__":
    sys.exit(cross_validate() if "--cv" in sys.argv[1:] else main())
