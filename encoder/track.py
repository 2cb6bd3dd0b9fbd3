"""Video -> FAP stream + FDP: the tracker's pipeline, offline (``track``) and live
(``send --track`` / ``--camera``).

* :func:`track_video` reads a whole video: landmarks for every frame (FaceMesh, video
  mode), the neutral face measured on ``neutral_frames`` (default: the first second of
  frames with a face), then FAPs frame by frame (:class:`.tracking.FapExtractor`, causal,
  the same as live).
* :class:`LiveTracker` does it frame by frame as a camera delivers them: the first
  second with a face calibrates (neutral FAPs meanwhile), then every frame gives FAPs at
  once.
* :func:`camera_fdp` makes the sender's FDP from the neutral frames (:mod:`.camera_fdp`).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..decoder.errors import InputError
from ..decoder.face import tables
from ..decoder.stream.fap_file import FapSequence
from .tracking import (
    LANDMARKS,
    TRACKED_FAPS,
    FapExtractor,
    Neutral,
    calibrate,
    camera_points,
    fap_units,
    has_pose,
)

__all__ = [
    "MAX_NEUTRAL_FRAMES",
    "NEUTRAL_S",
    "LiveTracker",
    "TrackResult",
    "parse_neutral_frames",
    "camera_fdp_paths",
    "sharpness",
    "stage_camera_fdp",
    "track_video",
]

#: the default neutral calibration: the first second of frames with a face
NEUTRAL_S = 1.0
#: frames kept as texture candidates (the sharpest one becomes the FDP's photo)
MAX_NEUTRAL_FRAMES = 120


def parse_neutral_frames(text: str | None) -> tuple[int, int] | None:
    """``"A:B"`` -> ``(A, B)`` (frames A..B-1); None for None."""
    if text is None:
        return None
    a, sep, b = text.partition(":")
    try:
        lo, hi = int(a), int(b)
    except ValueError:
        raise InputError(f"{text!r} is not A:B (frame numbers, B excluded)", "--neutral-frames") from None
    if not sep or lo < 0 or hi <= lo or hi - lo > 100_000:
        raise InputError(f"{text!r}: need 0 <= A < B (B excluded, at most 100000 frames)", "--neutral-frames")
    return lo, hi


def sharpness(rgb: np.ndarray, box: tuple[int, int, int, int] | None = None) -> float:
    """Variance of the Laplacian of the grey image inside ``box`` (x0, y0, x1, y1):
    higher is sharper."""
    g = rgb[..., :3].astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)
    if box is not None:
        x0, y0, x1, y1 = box
        g = g[max(y0, 0):max(y1, 1), max(x0, 0):max(x1, 1)]
    if g.shape[0] < 3 or g.shape[1] < 3:
        return 0.0
    lap = g[1:-1, 1:-1] * 4 - g[:-2, 1:-1] - g[2:, 1:-1] - g[1:-1, :-2] - g[1:-1, 2:]
    return float(lap.var())


def _face_box(landmarks: np.ndarray, size: tuple[int, int]) -> tuple[int, int, int, int]:
    w, h = size
    x, y = landmarks[:, 0] * w, landmarks[:, 1] * h
    return int(x.min()), int(y.min()), int(np.ceil(x.max())), int(np.ceil(y.max()))


@dataclass
class NeutralPick:
    """The texture candidates among the neutral frames: the sharpest so far."""

    score: float = -1.0
    frame: int = -1
    image: np.ndarray | None = None
    landmarks: np.ndarray | None = None

    def offer(self, index: int, rgb: np.ndarray, landmarks: np.ndarray, size) -> None:
        s = sharpness(rgb, _face_box(landmarks, size))
        if s > self.score:
            self.score, self.frame, self.image, self.landmarks = s, index, rgb.copy(), landmarks.copy()


@dataclass
class TrackResult:
    sequence: FapSequence                  # the FAP stream (FAPs :data:`TRACKED_FAPS` on every frame)
    neutral: Neutral
    fps: float
    size: tuple[int, int]                  # video width, height
    landmarks: np.ndarray                  # (F, 478, 3) float32 normalised landmarks (NaN: no face)
    found: np.ndarray                      # (F,) bool
    texture: NeutralPick
    events: list[str] = field(default_factory=list)
    seconds: dict = field(default_factory=dict)


def _sequence(values: np.ndarray, fps: float, name: str) -> FapSequence:
    n = len(values)
    masks = np.zeros((n, tables.FAP_COUNT), bool)
    masks[:, [k - 1 for k in TRACKED_FAPS]] = True
    v = fap_units(values)
    v[:, :2] = 0
    v[~masks] = 0
    return FapSequence("2.1", name, float(fps), masks, v, np.zeros((n, 4), np.int16),
                       np.zeros((n, 6), np.int16), np.arange(n, dtype=np.int64))


def _events(found: np.ndarray, fps: float) -> list[str]:
    out = []
    prev = True
    for i, f in enumerate(found):
        if prev and not f:
            out.append(f"no face from frame {i} ({i / fps:.2f} s)")
        elif f and not prev and i:
            out.append(f"the face is back at frame {i} ({i / fps:.2f} s)")
        prev = bool(f)
    return out


def track_video(path: str, neutral_frames: tuple[int, int] | None = None, smoothing: bool = True,
                on_progress=None) -> TrackResult:
    """Track the face in the video at ``path`` (see the module docstring)."""
    from .tracker import FaceMesh, VideoSource

    t0 = time.perf_counter()
    with VideoSource(path) as video, FaceMesh() as mesh:
        fps, size = video.info.fps, video.info.size
        marks: list[np.ndarray | None] = []
        pick = NeutralPick()
        lo, hi = neutral_frames if neutral_frames is not None else (0, None)
        neutral_count = 0
        default_len = max(1, int(round(NEUTRAL_S * fps)))
        for i, rgb in enumerate(video.frames()):
            lm = mesh.process(rgb)
            if lm is not None and not has_pose(camera_points(lm, size)):
                lm = None                      # landmarks that determine no pose: no face here
            marks.append(lm)
            if lm is not None:
                in_range = (lo <= i < hi) if hi is not None else neutral_count < default_len
                if in_range:
                    neutral_count += 1
                    if neutral_count <= MAX_NEUTRAL_FRAMES:
                        pick.offer(i, rgb, lm, size)
            if on_progress is not None:
                on_progress(i + 1, video.info.frames)
        announced = video.info.frames
    t1 = time.perf_counter()
    if not marks:
        raise InputError("the video has no frames (or none could be decoded)", path)
    found = np.array([m is not None for m in marks])
    events = _events(found, fps)
    if announced and len(marks) < announced - 1:       # (containers round the count)
        events.append(f"the video ends at frame {len(marks)} of the {announced} its header announces "
                      "(damaged or cut short)")
    if not found.any():
        raise InputError(f"no face was found in any of the {len(marks)} frames", path)
    lms = np.full((len(marks), LANDMARKS, 3), np.nan, np.float32)
    for i, m in enumerate(marks):
        if m is not None:
            lms[i] = m
    pts = camera_points(lms, size)
    if neutral_frames is not None:
        a, b = neutral_frames
        if a >= len(marks):
            raise InputError(f"the neutral frames {a}:{b} are past the video's end (it has {len(marks)} "
                             "frames)", "--neutral-frames")
        chosen = np.flatnonzero(found[a:b]) + a
        if not len(chosen):
            raise InputError(f"no face in the neutral frames {a}:{b}", "--neutral-frames")
    else:
        chosen = np.flatnonzero(found)[:default_len]
    neutral = calibrate(pts[chosen], (int(chosen[0]), int(chosen[-1]) + 1), path)
    extractor = FapExtractor(neutral, smoothing=smoothing)
    dt = 1.0 / fps
    values = np.stack([extractor.step(pts[i] if found[i] else None, dt) for i in range(len(marks))])
    t2 = time.perf_counter()
    name = "mpeg4face track"
    seq = _sequence(values, fps, name)
    seq.source = path
    return TrackResult(seq, neutral, fps, size, lms, found, pick, events,
                       {"landmarks": t1 - t0, "faps": t2 - t1, "frames": len(marks)})


def camera_fdp_paths(path: str) -> list[str]:
    """The files :func:`.camera_fdp.write_camera_fdp` writes for ``path``: the JSON, its
    photo and its calibration mesh beside it."""
    import os

    stem = os.path.splitext(path)[0]
    return [path, f"{stem}_photo.png", f"{stem}_calibration.obj"]


def stage_camera_fdp(fdp, path: str, out) -> list[str]:
    """Write the camera FDP ``fdp`` as ``path`` (with its photo and mesh beside it, as
    :func:`.camera_fdp.write_camera_fdp` names them) into the
    :class:`~mpeg4face.decoder.atomic.OutputSet` ``out``: nothing appears under those
    names until ``out`` commits.  Returns the three paths."""
    import os
    import shutil
    import tempfile

    from ..decoder.errors import OutputError
    from .camera_fdp import write_camera_fdp

    names = camera_fdp_paths(path)
    with tempfile.TemporaryDirectory(prefix="mpeg4face-fdp-") as folder:
        written = write_camera_fdp(fdp, os.path.join(folder, os.path.basename(path)))
        for src, name in zip(written, names):
            try:
                shutil.copyfile(src, out.path(name))
            except OSError as exc:
                if isinstance(exc, OutputError):
                    raise
                raise OutputError(f"{name}: cannot write ({exc.strerror or exc})") from None
    return names


class LiveTracker:
    """Frame-by-frame tracking for a live sender: ``feed(rgb)`` -> ``(68,)`` FAP units
    once calibrated, None while the neutral face is measured (the first
    ``NEUTRAL_S`` seconds with a face: the sender should look at the camera, neutral)."""

    def __init__(self, fps: float, size: tuple[int, int], smoothing: bool = True, mesh=None):
        from .tracker import FaceMesh

        self.fps = float(fps)
        self.size = size
        self.mesh = mesh or FaceMesh()
        self.smoothing = smoothing
        self.pick = NeutralPick()
        self._neutral_pts: list[np.ndarray] = []
        self.neutral: Neutral | None = None
        self.extractor: FapExtractor | None = None
        self.frames = 0
        self.last_landmarks: np.ndarray | None = None
        self.seconds = {"landmarks": 0.0, "faps": 0.0}

    @property
    def calibrated(self) -> bool:
        return self.extractor is not None

    def feed(self, rgb: np.ndarray, dt: float | None = None) -> np.ndarray | None:
        """The FAPs of the next frame, ``dt`` seconds after the previous one (default one
        frame period; more when frames were dropped)."""
        t0 = time.perf_counter()
        lm = self.mesh.process(rgb)
        t1 = time.perf_counter()
        pts = None if lm is None else camera_points(lm, self.size)
        if pts is not None and not has_pose(pts):
            lm = pts = None                    # landmarks that determine no pose: no face in this frame
        self.last_landmarks = lm
        index = self.frames
        self.frames += 1
        out = None
        if self.extractor is None:
            if pts is not None:
                self._neutral_pts.append(pts)
                if len(self._neutral_pts) <= MAX_NEUTRAL_FRAMES:
                    self.pick.offer(index, rgb, lm, self.size)
                if len(self._neutral_pts) >= max(1, int(round(NEUTRAL_S * self.fps))):
                    self.neutral = calibrate(np.stack(self._neutral_pts), (0, index + 1), "the camera")
                    self.extractor = FapExtractor(self.neutral, smoothing=self.smoothing)
                    self._neutral_pts = []
        else:
            out = self.extractor.step(pts, dt if dt is not None else 1.0 / self.fps)
        self.seconds["landmarks"] += t1 - t0
        self.seconds["faps"] += time.perf_counter() - t1
        return out

    def close(self) -> None:
        self.mesh.close()
