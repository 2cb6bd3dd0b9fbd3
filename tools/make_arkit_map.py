#!/usr/bin/env python3
"""Derive the ARKit blendshape -> FAP table from the ICT Face Model's expression shapes.

Writes ``decoder/face/data/tables/arkit_faps.csv`` (arkit, fap, value: the FAP values, in
FAP units, of each of Apple's 52 blendshapes at weight 1) and
``decoder/face/data/tables/arkit_fit.csv`` (arkit, residual, motion: how well the FAPs
reproduce the shape).  How:

1. **Feature points on the ICT neutral face.**  The 68 Multi-PIE landmarks the model
   ships give the eye, brow, nose and lip points (``ANCHORS``; midpoints of the lid and
   lip contours are the face vertex nearest the mean of two landmarks); the pupils are
   the front-most vertices of the eyeballs; the generic head's feature points are then
   aligned to the ICT face by a similarity transform on those points, and every other
   feature point a FAP moves (the chin boss, the cheeks) is the ICT face vertex nearest
   the aligned generic point.  Its FAPUs are measured on these points.
2. **Each expression shape's FAP vector** is read off its feature-point displacements
   in the ICT face's FAPUs, as the standard defines the FAPs: a FAP's value is the
   displacement of its feature point along its direction, divided by its FAPU
   (``open_jaw`` is the chin's drop in MNS; unidirectional FAPs are at least 0).  The
   eyeball rotations are the turn of the eyeball's vertices about its centre, in AU (the
   ICT shapes do not turn them: ARKit streams carry the eye rotations apart, and so do
   Live Link Face's CSV files).
3. **The residual** is what the FAPs cannot make: each shape re-synthesised through the
   rig the mapping implies (every FAP moves its feature point along its direction by
   value x FAPU) against the shape's own feature-point motion, over every feature point
   a FAP moves, relative to that motion.
4. **Names.**  ICT's ``_L`` / ``_R`` are the face's own left / right (its ``eyeBlink_L``
   closes the +x eye, MPEG-4's left): ``eyeBlink_L`` becomes ``eyeBlinkLeft``.  ICT splits
   ``browInnerUp`` and ``cheekPuff`` into halves: ARKit's is their sum.  ``tongueOut`` has no
   ICT shape: its row is empty (no FAPs), and the table says so.

Run from the repository root: ``python tools/make_arkit_map.py`` (needs ``../shared``).
"""
from __future__ import annotations

import csv
import json
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(ROOT))
ICT = os.path.join(ROOT, "..", "shared", "assets", "ict_facekit", "ict_face_light.npz")

#: feature point -> Multi-PIE landmark(s) (the mean of two: the face vertex nearest it)
ANCHORS = {
    "2.1": (8,), "9.3": (30,), "9.15": (33,), "9.1": (35,), "9.2": (31,),
    "3.7": (45,), "3.11": (42,), "3.8": (39,), "3.12": (36,),
    "3.1": (43, 44), "3.3": (46, 47), "3.2": (37, 38), "3.4": (40, 41),
    "4.1": (22,), "4.2": (21,), "4.3": (24,), "4.4": (19,), "4.5": (26,), "4.6": (17,),
    "8.3": (54,), "8.4": (48,), "8.1": (51,), "8.2": (57,),
    "8.5": (52, 53), "8.6": (49, 50), "8.7": (55, 56), "8.8": (58, 59),
    "2.4": (64,), "2.5": (60,), "2.2": (62,), "2.3": (66,),
    "2.6": (63,), "2.7": (61,), "2.8": (65,), "2.9": (67,),
}
#: FAPs an ARKit shape can use: all low-level FAPs but the tongue (no ICT shape moves it),
#: the head (ARKit sends the head pose apart), the pupils and the ears
EXCLUDED = set(range(43, 51)) | {29, 30} | set(range(65, 69))
#: FAP values smaller than this (FAP units: 1/512 of a FAPU) are left out of the table
MIN_VALUE = 2.0
#: ARKit's 52 names (Apple's spelling), in Apple's documentation order
ARKIT = ("eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft", "eyeSquintLeft",
         "eyeWideLeft", "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight", "eyeLookOutRight", "eyeLookUpRight",
         "eyeSquintRight", "eyeWideRight", "jawForward", "jawLeft", "jawRight", "jawOpen", "mouthClose",
         "mouthFunnel", "mouthPucker", "mouthLeft", "mouthRight", "mouthSmileLeft", "mouthSmileRight",
         "mouthFrownLeft", "mouthFrownRight", "mouthDimpleLeft", "mouthDimpleRight", "mouthStretchLeft",
         "mouthStretchRight", "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper",
         "mouthPressLeft", "mouthPressRight", "mouthLowerDownLeft", "mouthLowerDownRight", "mouthUpperUpLeft",
         "mouthUpperUpRight", "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft",
         "browOuterUpRight", "cheekPuff", "cheekSquintLeft", "cheekSquintRight", "noseSneerLeft",
         "noseSneerRight", "tongueOut")


def arkit_name(ict: str) -> str:
    return ict.replace("_L", "Left").replace("_R", "Right")


def ict_feature_points(d, generic_fp: dict) -> dict:
    from mpeg4face.decoder.personalise.feature_points import fit_similarity

    neutral = d["neutral"].astype(np.float64)
    lm = d["landmarks68"]
    ranges = json.loads(str(d["ranges"]))
    face = np.arange(ranges["face"][0], ranges["face"][1] + 1)
    vertex = {}
    for label, marks in ANCHORS.items():
        target = neutral[lm[list(marks)]].mean(axis=0)
        vertex[label] = int(face[np.argmin(np.linalg.norm(neutral[face] - target, axis=1))]) if len(marks) > 1 \
            else int(lm[marks[0]])
    for label, key in (("3.5", "eyeball_left"), ("3.6", "eyeball_right")):
        ball = np.arange(ranges[key][0], ranges[key][1] + 1)
        vertex[label] = int(ball[np.argmax(neutral[ball, 2])])
    if neutral[vertex["3.5"], 0] < 0:                       # eyeball_left is the +x eye?
        vertex["3.5"], vertex["3.6"] = vertex["3.6"], vertex["3.5"]
    labels = sorted(vertex)
    # generic -> ICT: the generic head's other points, placed on the ICT face
    sim = fit_similarity(np.asarray([generic_fp[k] for k in labels]), neutral[[vertex[k] for k in labels]])
    for label in ("2.10", "5.1", "5.2", "5.3", "5.4"):
        target = sim.apply(np.asarray(generic_fp[label], float)[None])[0]
        vertex[label] = int(face[np.argmin(np.linalg.norm(neutral[face] - target, axis=1))])
    return vertex


def main() -> int:
    from mpeg4face.decoder.face import tables
    from mpeg4face.decoder.face.fapu import fapu_from_feature_points
    from mpeg4face.decoder.face.rig import generic_rig

    if not os.path.exists(ICT):
        print(f"make_arkit_map: {ICT} is missing", file=sys.stderr)
        return 2
    d = np.load(ICT)
    gfp = generic_rig().head.feature_point_positions()
    vertex = ict_feature_points(d, gfp)
    neutral = d["neutral"].astype(np.float64)
    ict_points = {k: neutral[v] for k, v in vertex.items()}
    ict_fapu = fapu_from_feature_points(ict_points, "ICT neutral")
    faps = [f for f in tables.faps()[2:] if f.number not in EXCLUDED]
    labels = sorted({f.feature_points[0] for f in faps} & set(vertex), key=tables.feature_point_labels().index)
    ranges = json.loads(str(d["ranges"]))
    balls = {"3.5": np.arange(ranges["eyeball_left"][0], ranges["eyeball_left"][1] + 1),
             "3.6": np.arange(ranges["eyeball_right"][0], ranges["eyeball_right"][1] + 1)}
    if neutral[balls["3.5"], 0].mean() < 0:
        balls = {"3.5": balls["3.6"], "3.6": balls["3.5"]}
    names = [str(n) for n in d["expression_names"]]
    expr = d["expression"].astype(np.float64)
    shapes: dict = {}
    for i, n in enumerate(names):
        a = arkit_name(n)
        for half in ("browInnerUp", "cheekPuff"):
            if a.startswith(half):
                a = half
        shapes.setdefault(a, []).append(expr[i])
    rows, fits = [], []
    for name in ARKIT:
        if name not in shapes:
            fits.append((name, "", 0.0))
            continue
        delta = np.sum(shapes[name], axis=0)
        values = {}
        synth = {k: np.zeros(3) for k in labels}
        for f in faps:
            fp = f.feature_points[0]
            if fp in ("3.5", "3.6"):
                if f.number in (27, 28):
                    continue                            # thrust: no shape moves the eyeballs in depth
                ball = balls[fp]
                c = neutral[ball].mean(axis=0)
                before, after = neutral[ball] - c, neutral[ball] + delta[ball] - c
                # the best rotation of the eyeball's vertices (Kabsch), as yaw (+y) and pitch (+x) angles
                u, _, vt = np.linalg.svd(after.T @ before)
                R = u @ np.diag([1, 1, np.sign(np.linalg.det(u @ vt))]) @ vt
                angle = np.arctan2(R[0, 2], R[2, 2]) if f.number in (23, 24) else np.arctan2(-R[1, 2], R[2, 2])
                values[f.number] = float(angle / tables.AU)
                continue
            if fp not in vertex:
                continue
            direction = np.asarray(f.direction_vector, float)
            unit = ict_fapu.unit(f.fapu)
            value = float(delta[vertex[fp]] @ direction / unit)
            if f.unidirectional:
                value = max(value, 0.0)
            values[f.number] = value
            synth[fp] = synth[fp] + value * unit * direction
        target = np.asarray([delta[vertex[k]] for k in labels])
        motion = float(np.linalg.norm(target))
        resid = float(np.linalg.norm(target - np.asarray([synth[k] for k in labels])) / motion) if motion else 0.0
        fits.append((name, f"{resid:.4f}", motion))
        for f in faps:
            v = values.get(f.number, 0.0)
            if abs(v) >= MIN_VALUE:
                rows.append((name, f.name, f"{v:.1f}"))
    out = os.path.join(ROOT, "decoder", "face", "data", "tables")
    with open(os.path.join(out, "arkit_faps.csv"), "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["arkit", "fap", "value"])
        w.writerows(rows)
    with open(os.path.join(out, "arkit_fit.csv"), "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["arkit", "residual", "motion_cm"])
        for name, r, m in fits:
            w.writerow([name, r, f"{m:.3f}"])
    for name, r, m in fits:
        print(f"{name:20s} residual {r or '-':>7s} motion {m:.3f} cm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
