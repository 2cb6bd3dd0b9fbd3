"""Benchmark rows of the camera tracker (issue 15): tracking speed on 512x512 renders
(FaceMesh + FAP extraction), and closed-loop accuracy on the project's own renders."""
from __future__ import annotations

import statistics
import time

import numpy as np

from .benchrows import row


def track_rows(quick: bool = False) -> list[dict]:
    """The rows, or one row saying the track extra is missing."""
    import importlib.util

    if importlib.util.find_spec("mediapipe") is None:
        return [{"metric": "tracker", "median": "n/a (pip install -e '.[track]')", "unit": "", "target": "",
                 "runs": 0}]
    from .decoder.face import tables
    from .decoder.face.head import load_generic_head
    from .decoder.face.rig import generic_rig
    from .decoder.stream.high_level import resolve_sequence
    from .encoder.espeak import synthesize
    from .encoder.lipsync import lipsync_sequence
    from .encoder.tracker import FaceMesh
    from .encoder.tracking import FapExtractor, calibrate, camera_points
    from .render.offscreen import OffscreenRenderer

    speech = synthesize("We promise to be there, my friend; the boat leaves at noon.")
    seq, _ = lipsync_sequence(speech.phonemes, speech.duration, 25.0)
    src = np.vstack([np.zeros((25, tables.FAP_COUNT)), resolve_sequence(seq, True)])
    head, rig = load_generic_head(), generic_rig()
    r = OffscreenRenderer((512, 512), samples=0, head=head)
    frames = list(r.render_values(src, rig))
    r.release()
    rates, outs = [], None
    for _ in range(1 if quick else 3):
        with FaceMesh() as mesh:
            t0 = time.perf_counter()
            pts = [camera_points(mesh.process(f), (512, 512)) for f in frames]
            ex = FapExtractor(calibrate(np.stack(pts[:25])))
            outs = np.stack([ex.step(p, 0.04) for p in pts])
            rates.append(len(frames) / (time.perf_counter() - t0))
    rows = [row("tracking 512x512 (FaceMesh + FAP extraction), frames/s", statistics.median(rates), "frames/s",
                ">= 25", rates)]
    s, o = src[25:], outs[25:]

    def r_(k):
        a, b = s[:, k - 1], o[:, k - 1]
        return float(np.corrcoef(a, b)[0, 1]) if np.ptp(a) and np.ptp(b) else 0.0

    lips = [r_(k) for k in (*range(4, 14), *range(51, 61)) if np.ptp(s[:, k - 1])]
    rows.append(row("closed loop, say on the generic head: open_jaw r", r_(3), "", ">= 0.95"))
    rows.append(row("closed loop, say on the generic head: lip FAPs median r", float(np.median(lips)), "", ">= 0.85"))
    rows += _latency_rows(frames if not quick else frames[:150], quick)
    return rows


def _latency_rows(frames: list[np.ndarray], quick: bool) -> list[dict]:
    """Camera to pixels: ``send --track`` on a video of the renders (paced as a camera:
    the first second calibrates), through a loopback ``serve``, decoded and drawn here."""
    import os
    import tempfile

    from .bench_call import latency_rows
    from .render.video import VideoWriter

    seconds = 4.0 if quick else 10.0
    want = int((seconds + 5.0) * 25)                 # the calibration second, the run, slack
    loop = (frames * (want // len(frames) + 1))[:want]
    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "camera.mp4")
        with VideoWriter(path, (512, 512), 25.0) as v:
            for f in loop:
                v.write(f)
        return latency_rows(seconds, samples=0, source=["--track", path],
                            label="camera (a video paced as one) through tracking", target="<= 80 ms")
