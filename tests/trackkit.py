"""Helpers of the tracker's tests: FAP streams that start neutral, rendered into video."""
from __future__ import annotations

import numpy as np
from mpeg4face.decoder.face import tables
from mpeg4face.decoder.stream.fap_file import FapSequence


def padded(seq: FapSequence, seconds: float = 1.0) -> FapSequence:
    """``seq`` after ``seconds`` of the neutral face (every FAP 0), the tracker's
    calibration; frames renumbered from 0."""
    n = int(round(seconds * seq.fps))
    F = len(seq)
    masks = np.zeros((n + F, tables.FAP_COUNT), bool)
    values = np.zeros((n + F, tables.FAP_COUNT), np.int32)
    masks[:n, 2:] = True
    masks[n:] = seq.masks
    values[n:] = seq.values
    vis = np.zeros((n + F, 4), np.int16)
    vis[n:] = seq.visemes
    ex = np.zeros((n + F, 6), np.int16)
    ex[n:] = seq.expressions
    return FapSequence(seq.version, seq.name, seq.fps, masks, values, vis, ex, np.arange(n + F, dtype=np.int64))


def render_frames(values: np.ndarray, head=None, size=(512, 512)):
    """Render ``(F, 68)`` resolved FAP values on ``head`` (default generic): a list of
    RGB frames, front view, no multisampling (what the tracker sees)."""
    from mpeg4face.decoder.face.head import load_generic_head
    from mpeg4face.decoder.face.rig import FaceRig, generic_rig
    from mpeg4face.render.offscreen import OffscreenRenderer

    head = head or load_generic_head()
    rig = generic_rig() if head is load_generic_head() else FaceRig(head, template=generic_rig())
    r = OffscreenRenderer(size, samples=0, head=head)
    out = list(r.render_values(values, rig))
    r.release()
    return out


def track_frames(frames, fps: float, neutral: int):
    """Landmarks of every frame (FaceMesh, video mode) -> camera points, found, and the
    causal FAPs with the first ``neutral`` frames as the neutral calibration."""
    from mpeg4face.encoder.tracker import FaceMesh
    from mpeg4face.encoder.tracking import FapExtractor, calibrate, camera_points

    h, w = frames[0].shape[:2]
    with FaceMesh() as mesh:
        marks = [mesh.process(f) for f in frames]
    found = np.array([m is not None for m in marks])
    pts = [None if m is None else camera_points(m, (w, h)) for m in marks]
    nt = calibrate(np.stack([p for p in pts[:neutral] if p is not None]))
    ex = FapExtractor(nt)
    values = np.stack([ex.step(p, 1.0 / fps) for p in pts])
    return values, found, nt, marks


def blinks(closure: np.ndarray, threshold: float = 0.5) -> list[int]:
    """Frames where ``closure`` (0 open .. 1 shut) rises through ``threshold``."""
    c = np.asarray(closure) > threshold
    return [int(i) for i in np.flatnonzero(c[1:] & ~c[:-1]) + 1]


def correlation(a: np.ndarray, b: np.ndarray) -> float:
    if np.ptp(a) == 0 or np.ptp(b) == 0:
        return 0.0
    return float(np.corrcoef(a, b)[0, 1])
