"""Benchmark rows of substitute models (issue 17): animating a 10,000-vertex model
through its Face Animation Tables, and writing the project's head as such an FDP."""
from __future__ import annotations

import os
import statistics
import time

import numpy as np


def synthetic_substitute(side: int = 100, per_fap: float = 0.15, seed: int = 3) -> str:
    """An FDP (VRML text) whose face is a ``side`` x ``side`` vertex grid in a Transform,
    with a table for every FAP 3..68 (a random ``per_fap`` share of the vertices over
    three intervals; the head rotations turn the Transform), every viseme and every
    expression: the per-frame work of a dense substitute model."""
    from .decoder.face import tables
    from .decoder.fdp.fat import format_numbers

    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.linspace(-1, 1, side), np.linspace(-1.3, 1.3, side))
    z = 0.5 * np.cos(x * 1.4) * np.cos(y)
    pts = np.c_[x.ravel(), y.ravel(), z.ravel()]
    k = np.arange(side * side).reshape(side, side)
    quads = np.c_[k[:-1, :-1].ravel(), k[:-1, 1:].ravel(), k[1:, 1:].ravel(), k[1:, :-1].ravel(),
                  np.full((side - 1) ** 2, -1)]
    # feature points: the generic layout squeezed onto the grid (only FAPUs depend on them)
    from .decoder.face.head import load_generic_head

    g = load_generic_head()
    fp = g.feature_point_positions()
    lo, hi = g.positions.min(axis=0), g.positions.max(axis=0)
    fps = [(np.asarray(fp[lab]) - (lo + hi) / 2) / (hi - lo) * (2, 2.6, 1) for lab in tables.feature_point_labels()]
    out = ["#VRML V2.0 utf8\nFDP {\n featurePointsCoord Coordinate { point [ " + format_numbers(np.asarray(fps), 3, 6)
           + " ] }\n faceSceneGraph [ DEF Head Transform { children [ Shape { geometry DEF Face IndexedFaceSet {\n"
           f"  coord Coordinate {{ point [ {format_numbers(pts, 3, 6)} ] }}\n"
           f"  coordIndex [ {' '.join(map(str, quads.ravel().tolist()))} ] }} }} ] }} ]\n faceDefTables ["]
    n = side * side
    for fap, select in [(f, 0) for f in range(3, 69)] + [(1, s) for s in range(1, 15)] + [(2, s) for s in range(1, 7)]:
        if fap in (48, 49, 50):
            axis = {48: "1 0 0", 49: "0 1 0", 50: "0 0 1"}[fap]
            out.append(f"  FaceDefTables {{ fapID {fap} faceDefTransform [ FaceDefTransform {{ faceSceneGraphNode "
                       f"USE Head fieldId 1 rotationDef {axis} 1 }} ] }}")
            continue
        idx = np.sort(rng.choice(n, int(per_fap * n), replace=False))
        borders = "0 63" if fap <= 2 else "-1000 0 500 1000"
        nint = 1 if fap <= 2 else 3
        d = rng.normal(0, 1e-3, (len(idx), nint, 3))
        out.append(f"  FaceDefTables {{ fapID {fap} highLevelSelect {select} faceDefMesh [ FaceDefMesh {{ "
                   f"faceSceneGraphNode USE Face intervalBorders [ {borders} ] coordIndex [ "
                   f"{' '.join(map(str, idx.tolist()))} ] displacements [ {format_numbers(d, 3, 4)} ] }} ] }}")
    out.append(" ]\n}\n")
    return "\n".join(out)


def substitute_rows(repeat: int = 3, frames: int = 120) -> list[dict]:
    from .benchrows import median_time, row, synthetic_fap_stream
    from .decoder.face.rig import generic_rig
    from .decoder.fdp.definition import parse_fdp
    from .decoder.personalise.fdp_export import export_fdp
    from .decoder.personalise.substitute import substitute_model
    from .decoder.stream.fap_file import read_fap
    from .decoder.stream.high_level import resolve_sequence

    rows = []
    rig = generic_rig()
    fdp = parse_fdp(synthetic_substitute(), "synthetic substitute")
    t0 = time.perf_counter()
    model, table_rig = substitute_model(fdp, rig.head)
    build = time.perf_counter() - t0
    nnz = table_rig.n_stored
    stream = [np.r_[v, np.random.default_rng(k).uniform(0, 63, len(table_rig.high_channels))]
              for k, v in enumerate(synthetic_fap_stream(frames))]
    med, s = median_time(lambda: [table_rig.pose(v) for v in stream], repeat)
    rows.append(row(f"substitute model, {model.n_vertices:,} vertices, tables for all 68 FAPs ({nnz:,} stored "
                     "displacement components): pose per frame", med / len(stream) * 1e3, "ms", "<= 1 ms",
                     [x / len(stream) * 1e3 for x in s]))
    rows.append(row("substitute model: build its rig (once per FDP)", build * 1e3, "ms", "", None))
    # the project's head written as such an FDP, and played back
    out = None
    times = []
    for _ in range(max(1, min(repeat, 3))):
        t0 = time.perf_counter()
        out = export_fdp(rig.head, rig)
        times.append(time.perf_counter() - t0)
    rows.append(row(f"export --fdp-out of the generic head ({out.n_tables} tables, {out.n_displacements:,} "
                     "displacements; writing the file not counted)", statistics.median(times), "s", "<= 2 s", times))
    rows.append(row("export --fdp-out: file size", len(out.text.encode()) / 1e6, "MB", "", None))
    t0 = time.perf_counter()
    back, back_rig = substitute_model(parse_fdp(out.text, "face.wrl"), rig.head)
    rows.append(row("export --fdp-out: read back and build its rig", time.perf_counter() - t0, "s", "", None))
    low = [v[:68] for v in stream]
    med, s = median_time(lambda: [back_rig.pose(v) for v in low], repeat)
    rows.append(row(f"export --fdp-out read back: the generic head played through its tables ({back_rig.n_stored:,} "
                    "stored components): pose per frame", med / len(low) * 1e3, "ms", "<= 1 ms",
                    [x / len(low) * 1e3 for x in s]))
    med, s = median_time(lambda: [rig.pose(v) for v in low], repeat)
    rows.append(row("the same frames on the project's own rig", med / len(low) * 1e3, "ms", "",
                    [x / len(low) * 1e3 for x in s]))
    h = float(np.ptp(rig.head.positions[:, 1]))
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    worst, means = 0.0, []
    for name in ("speech.fap", "head_turn.fap", "blink.fap"):
        path = os.path.join(root, "samples", name)
        if not os.path.exists(path):
            continue
        for v in resolve_sequence(read_fap(path)):
            e = np.linalg.norm(rig.pose(v).positions - back_rig.pose(v).positions, axis=1)
            worst = max(worst, float(e.max()))
            means.append(float(e.mean()))
    if means:
        rows.append(row("export --fdp-out round trip on speech, head_turn, blink: max vertex error (% of head "
                         "height)", worst / h * 100, "%", "<= 0.5 %", None))
        rows.append(row("export --fdp-out round trip: mean vertex error (% of head height)",
                         statistics.mean(means) / h * 100, "%", "<= 0.1 %", None))
    del back
    return rows
