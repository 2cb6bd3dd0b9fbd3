"""Benchmark rows of the glTF export and the ARKit conversion (issue 18)."""
from __future__ import annotations

import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def gltf_rows(repeat: int = 3) -> list[dict]:
    from .benchrows import median_time, row
    from .decoder.face.rig import generic_rig
    from .decoder.stream.fap_file import read_fap
    from .decoder.stream.high_level import resolve_sequence
    from .encoder.arkit import read_arkit_csv
    from .gltf_export import build_gltf, gltf_bytes

    rig = generic_rig()
    speech = os.path.join(ROOT, "samples", "speech.fap")
    values = resolve_sequence(read_fap(speech)) if os.path.exists(speech) else None
    out = {}

    def export():
        out["bytes"] = gltf_bytes(build_gltf(rig.head, rig, values, 25.0))

    med, s = median_time(export, max(1, min(repeat, 3)))
    n = 0 if values is None else len(values)
    rows = [row(f"glTF export of the generic head with a {n}-frame animation (speech.fap)", med, "s", "", s),
            row("glTF export: .glb size", len(out["bytes"]) / 1e6, "MB", "", None)]
    sample = os.path.join(ROOT, "samples", "arkit_sample.csv")
    if os.path.exists(sample):
        med, s = median_time(lambda: read_arkit_csv(sample), repeat)
        rows.append(row("convert --from arkit: the 180-frame Live Link Face sample", med * 1e3, "ms", "",
                        [x * 1e3 for x in s]))
    return rows
