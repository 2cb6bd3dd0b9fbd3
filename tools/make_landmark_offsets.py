#!/usr/bin/env python3
"""Measure where FaceMesh's landmarks lie off the MPEG-4 feature points.

Writes ``encoder/data/mediapipe_offsets.csv``.  The generic head is rendered neutral
(front view, 512x512, the renderer's camera) and tracked for 30 frames; the neutral face
is measured as the tracker measures it (:func:`mpeg4face.encoder.tracking.calibrate`).
The generic head is brought into that face's frame by a similarity on the seen feature
points; for each of them the offset is the generic point minus its landmark, in eye
separations (ES0) of that frame: how far the landmark the table chose lies from the
MPEG-4 point (the canonical mesh's choice of vertex, and FaceMesh's own placement, depth
included).

The tracker adds these offsets, scaled by the person's ES0, to the person's neutral
landmarks: the FDP's feature points and the FAPUs are measured on the result.  (Depth
offsets for the whole surface, towards the reference head's skin, were tried and made
the camera FDP of test identities worse: they are not used.)  Needs the track extra and
EGL.
Run from the repository root: ``python tools/make_landmark_offsets.py``.
"""
from __future__ import annotations

import csv
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
OUT = os.path.join(ROOT, "encoder", "data", "mediapipe_offsets.csv")
FRAMES = 30


def main() -> int:
    from mpeg4face.decoder.face import tables
    from mpeg4face.decoder.face.head import load_generic_head
    from mpeg4face.decoder.personalise.feature_points import fit_similarity
    from mpeg4face.encoder.tracker import FaceMesh
    from mpeg4face.encoder.tracking import calibrate, camera_points, landmark_map
    from mpeg4face.render.offscreen import OffscreenRenderer

    head = load_generic_head()
    image = OffscreenRenderer((512, 512), samples=0, head=head).render()
    with FaceMesh() as mesh:
        marks = [mesh.process(image) for _ in range(FRAMES)]
    if any(m is None for m in marks):
        print("FaceMesh did not find the generic head", file=sys.stderr)
        return 1
    neutral = calibrate(camera_points(np.stack(marks), (512, 512)), raw=True)
    m = landmark_map()
    generic = dict(zip(tables.feature_point_labels(), head.feature_points.positions(head.positions)))
    seen = list(m.labels)
    fit = fit_similarity(np.array([generic[k] for k in seen]), np.array([neutral.points[k] for k in seen]))
    es = neutral.fapu.ES0
    rows = [(k, *np.round((fit.apply(generic[k][None])[0] - neutral.points[k]) / es, 5)) for k in seen]
    tmp = OUT + ".tmp"
    with open(tmp, "w", newline="") as fh:
        fh.write("# FaceMesh landmark -> MPEG-4 feature point, in ES0 of the neutral face's frame; "
                 "written by tools/make_landmark_offsets.py\n")
        w = csv.writer(fh)
        w.writerow(("feature_point", "dx", "dy", "dz"))
        w.writerows(rows)
    os.replace(tmp, OUT)
    d = np.array([r[1:] for r in rows], float)
    print(f"wrote {OUT}: {len(rows)} feature points, offsets RMS {np.sqrt((d ** 2).sum(1).mean()):.3f} ES0",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
