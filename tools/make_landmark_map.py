#!/usr/bin/env python3
"""Choose the MediaPipe FaceMesh landmarks behind each MPEG-4 feature point.

Writes ``encoder/data/mediapipe_feature_points.csv`` (label, landmarks, how, distance).
How the table is derived:

1. MediaPipe's canonical face mesh (``encoder/data/mediapipe/canonical_face_model.obj``;
   vertex ``i`` is landmark ``i``) is aligned to the generic head's feature points by a
   similarity transform fitted on ten points whose landmark is unambiguous (nose tip 1,
   chin 152, the four eye corners 33/133/362/263, the mouth corners 61/291 and the inner
   lip midpoints 13/14).
2. The anchors keep their landmark.  Every other feature point takes the nearest aligned vertex *of its contour*: the inner lip
   ring for 2.2-2.9, the outer lip ring for 8.1-8.10, the lid margins for 3.1-3.4 and the
   eye corners, each split into its upper and lower half, the brows for 4.1-4.6; the
   pupils 3.5/3.6 are the iris centres 473/468 (the refined landmarks).  The rings come
   from the tesselation's contour lists, written out below (landmark numbers are facts
   of the model's topology).
3. Any other point takes the nearest vertex of the whole mesh, when it is within
   ``MAX_DISTANCE_ES`` eye separations of the generic point; farther points are not
   seen by the tracker (the mesh ends at the hair line, in front of the ears and under
   the chin), and neither are the points inside the mouth: tongue 6.x, teeth
   9.8-9.11; nor the ears 10.x, the skull 11.4-11.6 and the spine 7.1.

The distance column is the aligned vertex's distance to the generic point in ES0 units
(how well the two faces agree there, not a tracking error).

Run from the repository root: ``python tools/make_landmark_map.py``.
"""
from __future__ import annotations

import csv
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

OUT = os.path.join(ROOT, "encoder", "data", "mediapipe_feature_points.csv")
CANONICAL = os.path.join(ROOT, "encoder", "data", "mediapipe", "canonical_face_model.obj")
MAX_DISTANCE_ES = 0.15

ANCHORS = {"9.3": 1, "2.1": 152, "3.12": 33, "3.8": 133, "3.11": 362, "3.7": 263,
           "8.4": 61, "8.3": 291, "2.2": 13, "2.3": 14}
# contours of the FaceMesh topology (landmark numbers, in ring order)
LIPS_OUTER = (61, 185, 40, 39, 37, 0, 267, 269, 270, 409, 291, 375, 321, 405, 314, 17, 84, 181, 91, 146)
LIPS_INNER = (78, 191, 80, 81, 82, 13, 312, 311, 310, 415, 308, 324, 318, 402, 317, 14, 87, 178, 88, 95)
EYE_RIGHT = (33, 246, 161, 160, 159, 158, 157, 173, 133, 155, 154, 153, 145, 144, 163, 7)   # the subject's right
EYE_LEFT = (263, 466, 388, 387, 386, 385, 384, 398, 362, 382, 381, 380, 374, 373, 390, 249)
BROW_RIGHT = (46, 53, 52, 65, 55, 70, 63, 105, 66, 107)
BROW_LEFT = (276, 283, 282, 295, 285, 300, 293, 334, 296, 336)
IRIS = {"3.5": 473, "3.6": 468}
UNSEEN = {"6.1": "tongue", "6.2": "tongue", "6.3": "tongue", "6.4": "tongue",
          "7.1": "inside the neck", "9.8": "teeth", "9.9": "teeth", "9.10": "teeth", "9.11": "teeth",
          "11.4": "skull, under the hair", "11.5": "hair", "11.6": "back of the skull"}
for _k in range(1, 11):
    UNSEEN[f"10.{_k}"] = "ear (the mesh ends in front of the ears)"


def read_canonical() -> np.ndarray:
    pts = []
    with open(CANONICAL) as fh:
        for line in fh:
            if line.startswith("v "):
                pts.append([float(t) for t in line.split()[1:4]])
    return np.asarray(pts)


def main() -> int:
    from mpeg4face.decoder.face import tables
    from mpeg4face.decoder.face.head import load_generic_head
    from mpeg4face.decoder.personalise.feature_points import fit_similarity

    head = load_generic_head()
    labels = tables.feature_point_labels()
    generic = dict(zip(labels, head.feature_points.positions(head.positions)))
    es = abs(generic["3.5"][0] - generic["3.6"][0])
    canon = read_canonical()
    fit = fit_similarity(canon[list(ANCHORS.values())], np.array([generic[k] for k in ANCHORS]))
    aligned = fit.apply(canon)
    residual = np.linalg.norm(aligned[list(ANCHORS.values())] - np.array([generic[k] for k in ANCHORS]), axis=1)
    print(f"alignment residual on the anchors: median {np.median(residual) / es:.3f} ES0, "
          f"max {residual.max() / es:.3f} ES0", file=sys.stderr)

    def halves(ring, corner_a, corner_b):
        ring = list(ring)
        ia, ib = ring.index(corner_a), ring.index(corner_b)
        first = ring[ia:ib + 1] if ia < ib else ring[ia:] + ring[:ib + 1]
        second = ring[ib:] + ring[:ia + 1] if ia < ib else ring[ib:ia + 1]
        up = first if aligned[first, 1].mean() > aligned[second, 1].mean() else second
        down = second if up is first else first
        return up, down

    inner_up, inner_down = halves(LIPS_INNER, 78, 308)
    outer_up, outer_down = halves(LIPS_OUTER, 61, 291)
    reye_up, reye_down = halves(EYE_RIGHT, 33, 133)
    leye_up, leye_down = halves(EYE_LEFT, 263, 362)
    candidates = {
        **{k: inner_up for k in ("2.2", "2.6", "2.7")}, **{k: inner_down for k in ("2.3", "2.8", "2.9")},
        "2.4": LIPS_INNER, "2.5": LIPS_INNER,
        **{k: outer_up for k in ("8.1", "8.5", "8.6", "8.9", "8.10")},
        **{k: outer_down for k in ("8.2", "8.7", "8.8")}, "8.3": LIPS_OUTER, "8.4": LIPS_OUTER,
        "3.1": leye_up, "3.3": leye_down, "3.2": reye_up, "3.4": reye_down,
        "3.7": EYE_LEFT, "3.11": EYE_LEFT, "3.8": EYE_RIGHT, "3.12": EYE_RIGHT,
        **{k: BROW_LEFT for k in ("4.1", "4.3", "4.5")}, **{k: BROW_RIGHT for k in ("4.2", "4.4", "4.6")},
    }
    rows = []
    for label in labels:
        g = generic[label]
        if label in UNSEEN:
            rows.append((label, "", "unseen: " + UNSEEN[label], ""))
            continue
        if label in ANCHORS:
            i = ANCHORS[label]
            rows.append((label, str(i), "alignment anchor (the landmark's own meaning)",
                         f"{np.linalg.norm(aligned[i] - g) / es:.3f}"))
            continue
        if label in IRIS:
            i = IRIS[label]
            rows.append((label, str(i), "iris centre (refined landmark)", ""))
            continue
        pool = np.asarray(candidates.get(label, range(468)))
        d = np.linalg.norm(aligned[pool] - g, axis=1)
        i = int(pool[np.argmin(d)])
        dist = float(d.min()) / es
        if label in candidates:
            how = "nearest vertex of its contour"
        elif dist <= MAX_DISTANCE_ES:
            how = "nearest vertex of the mesh"
        else:
            rows.append((label, "", f"unseen: nearest vertex {i} is {dist:.2f} ES0 away", ""))
            continue
        rows.append((label, str(i), how, f"{dist:.3f}"))
    tmp = OUT + ".tmp"
    with open(tmp, "w", newline="") as fh:
        fh.write("# MPEG-4 feature point -> MediaPipe FaceMesh landmark(s); written by tools/make_landmark_map.py\n")
        w = csv.writer(fh)
        w.writerow(("feature_point", "landmarks", "how", "distance_es0"))
        w.writerows(rows)
    os.replace(tmp, OUT)
    seen = sum(1 for r in rows if r[1])
    print(f"wrote {OUT}: {seen} feature points seen, {len(rows) - seen} not", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
