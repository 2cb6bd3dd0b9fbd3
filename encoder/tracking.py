"""Face landmarks -> MPEG-4 FAPs: head pose, feature points, FAPUs, filtering, blinks.

Pure numpy (the landmarks come from :mod:`.tracker`, MediaPipe FaceMesh; this module
never imports it).  Units: landmarks arrive as MediaPipe gives them (x, y normalised to
the image, z on the scale of x) and are turned into *camera points*: pixels, x to the
right (the face's left in a plain, unmirrored video), y up, z towards the camera -- the
MPEG-4 head axes when the face looks into the camera.  FAP values are FAP units: FAPU
fractions for translations, ``AU`` = 1e-5 rad for rotations.

How a frame becomes FAPs (:class:`FapExtractor`):

1. **Head pose.**  A similarity transform (scale, rotation, translation; least squares)
   maps the neutral face's *stable* landmarks (forehead, nose bridge, temples, eye
   corners: points that expressions barely move) onto this frame's.  Its rotation,
   decomposed as the rig composes it (``R = yaw @ pitch @ roll``), gives FAPs 48-50.
   The neutral frames define "straight ahead".
2. **The face in its own frame.**  The inverse transform brings every landmark back into
   the neutral face's frame and scale, so that what remains is expression.  The feature
   points are the landmarks named by ``data/mediapipe_feature_points.csv``; the FAPUs
   are measured on the MPEG-4 points, the landmarks moved by ``data/mediapipe_offsets.csv``.
3. **Translational FAPs** (jaw, lips, brows, cheeks): the feature point's displacement
   from neutral along the FAP's positive direction, divided by its FAPU measured on the
   neutral face -- exactly what the decoder's rig undoes (its skin FAPs move their
   point by ``value * FAPU``; open_jaw moves 2.1).
4. **Eyelids** (19-22) from the lid distance: closure ``c = 1 - gap / neutral gap``,
   stretched so that the tracker's "closed" (``CLOSED_GAP`` of the neutral gap: the
   landmarks never quite meet) is fully closed, is ``c * 1024`` IRISD units (the lids
   meet), shared between the upper and the lower lid as their own displacements are.
5. **Eyeballs** (23-26) from the iris centre's image position against where the neutral
   gaze would put it under this head pose (FaceMesh's iris depth is poor):
   ``asin(offset / r)``, ``r = EYE_RADIUS_ES0 * ES0``; held while the eye is closed.
6. **Filtering**: a One-Euro filter (Casiez, Roussel & Vogel 2012) per FAP, in the FAP's
   quantiser steps, so that still faces are steady and fast motion is not lagged.  The
   eyelids bypass it while the eye is closing or closed, so a blink is never smoothed
   away.
7. **No face**: the last FAPs are held for ``HOLD_S``, then ease to neutral over
   ``RETURN_S``; when the face returns, the filters restart from it.  A frame whose
   landmarks determine no head pose (collapsed, not finite: :func:`has_pose`) is a
   frame without a face.
"""
from __future__ import annotations

import csv
import functools
import os
from dataclasses import dataclass, field

import numpy as np

from ..decoder.errors import InputError
from ..decoder.face import tables
from ..decoder.face.fapu import Fapu, fapu_from_feature_points
from ..decoder.personalise.degenerate import DegenerateFit
from ..decoder.personalise.feature_points import fit_similarity

__all__ = [
    "EYE_RADIUS_ES0",
    "HOLD_S",
    "LANDMARKS",
    "RETURN_S",
    "TRACKED_FAPS",
    "FapExtractor",
    "LandmarkMap",
    "Neutral",
    "OneEuro",
    "calibrate",
    "camera_points",
    "canonical_triangles",
    "euler_angles",
    "fap_units", "has_pose", "head_pose", "landmark_offsets",
    "landmark_map",
]

_DATA = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data")

#: FaceMesh with refine_landmarks: 468 surface points and 2 x 5 iris points
LANDMARKS = 478
SURFACE_LANDMARKS = 468
IRIS_CENTRES = {"left": 473, "right": 468}
#: Landmarks that expressions barely move: forehead, nose bridge, temples, the eye
#: corners.  Not the face's silhouette (its depth drifts as the mouth opens) nor the
#: nose tip (it follows the upper lip).
STABLE_LANDMARKS = (10, 151, 9, 8, 168, 6, 197, 195, 5, 109, 338, 67, 297, 108, 337, 69, 299,
                    104, 333, 71, 301, 54, 284, 21, 251, 33, 263, 133, 362)
_STABLE = np.asarray(STABLE_LANDMARKS)
#: The mandible below the lower lip: its mean vertical displacement is the jaw's (one
#: chin landmark alone is noisy).
JAW_LANDMARKS = (152, 175, 199, 148, 377, 176, 400, 200, 201, 421, 208, 428)

#: The FAPs the tracker measures.  Not measured: depth (14 thrust_jaw, 16-17 push_b_lip
#: and push_t_lip: FaceMesh's z does not follow them), tongue
#: 43-47, eyeball thrust 27-28, pupils 29-30, nose 61-64 and ears 65-68 (unseen or
#: too small for monocular landmarks); visemes and expressions (1, 2) are not sent.
TRACKED_FAPS = (3, *range(4, 14), 15, 19, 20, 21, 22, 23, 24, 25, 26, *range(31, 43), 48, 49, 50,
                *range(51, 61))
EYELID_FAPS = (19, 20, 21, 22)
EYEBALL_FAPS = (23, 24, 25, 26)
HEAD_FAPS = (48, 49, 50)

#: Eyeball centre of rotation to the front of the cornea, in eye separations: 13 mm over
#: the mean adult interpupillary distance (63 mm).
EYE_RADIUS_ES0 = 13.0 / 63.0
#: The tracker's lid gap when the eye is shut, as a fraction of the neutral gap
#: (FaceMesh's lid landmarks stop short of meeting).
CLOSED_GAP = 0.12
#: A closure above this is a blink (or a closed eye): the lids skip the filter.
BLINK_CLOSURE = 0.2
HOLD_S = 0.5
RETURN_S = 0.5
#: A frame's stable landmarks must spread at least this far (RMS, camera pixels) along
#: their main axis, and along the next at least this fraction of it, to give a head pose
#: (a face's spread about as much across as down: far above either bound)
MIN_SPREAD_PX = 0.5
MIN_FLATNESS = 1e-3


@dataclass(frozen=True)
class LandmarkMap:
    """Which landmark stands for each feature point the tracker sees."""

    labels: tuple[str, ...]             # seen feature points, in the standard's order
    landmarks: np.ndarray               # (len(labels),) landmark index of each
    unseen: dict[str, str]              # label -> why the tracker cannot see it
    how: dict[str, str]                 # label -> how its landmark was chosen

    def index(self, label: str) -> int:
        return int(self.landmarks[self.labels.index(label)])


@functools.cache
def landmark_map() -> LandmarkMap:
    """``data/mediapipe_feature_points.csv``, read once."""
    labels, marks, unseen, how = [], [], {}, {}
    with open(os.path.join(_DATA, "mediapipe_feature_points.csv"), newline="") as fh:
        rows = csv.DictReader(line for line in fh if not line.startswith("#"))
        for row in rows:
            label = tables.feature_point(row["feature_point"]).label
            if row["landmarks"].strip():
                labels.append(label)
                marks.append(int(row["landmarks"]))
                how[label] = row["how"]
            else:
                unseen[label] = row["how"].removeprefix("unseen: ")
    return LandmarkMap(tuple(labels), np.asarray(marks, np.int64), unseen, how)


@functools.cache
def landmark_offsets() -> dict[str, np.ndarray]:
    """``data/mediapipe_offsets.csv``, read once: per seen feature point, the offset
    (ES0 of the neutral face's frame) from its landmark to the MPEG-4 point, measured on
    the generic head (``tools/make_landmark_offsets.py``)."""
    with open(os.path.join(_DATA, "mediapipe_offsets.csv"), newline="") as fh:
        return {tables.feature_point(row["feature_point"]).label:
                np.array([float(row["dx"]), float(row["dy"]), float(row["dz"])])
                for row in csv.DictReader(line for line in fh if not line.startswith("#"))}


@functools.cache
def canonical_triangles() -> np.ndarray:
    """``(898, 3)`` triangles of MediaPipe's canonical face mesh over landmarks 0..467,
    wound counter-clockwise seen from the front (+z)."""
    tris, verts = [], []
    with open(os.path.join(_DATA, "mediapipe", "canonical_face_model.obj")) as fh:
        for line in fh:
            if line.startswith("v "):
                verts.append([float(t) for t in line.split()[1:4]])
            elif line.startswith("f "):
                tris.append([int(c.split("/")[0]) - 1 for c in line.split()[1:4]])
    t = np.asarray(tris, np.int64)
    v = np.asarray(verts)
    n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    if np.median(n[:, 2]) < 0:                 # make the front faces point at +z
        t = t[:, ::-1]
    return t


def camera_points(landmarks: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """MediaPipe landmarks ``(..., 478, 3)`` (normalised) -> camera points in pixels:
    x right, y up, z towards the camera."""
    w, h = size
    lm = np.asarray(landmarks, np.float64)
    return np.stack([lm[..., 0] * w, -lm[..., 1] * h, -lm[..., 2] * w], axis=-1)


def euler_angles(R: np.ndarray) -> tuple[float, float, float]:
    """``(pitch, yaw, roll)`` radians of ``R = Ry(yaw) @ Rx(pitch) @ Rz(roll)`` (the
    rig's order and senses: pitch nods down, yaw turns to the face's left, roll tilts
    to the face's right)."""
    pitch = float(np.arcsin(np.clip(-R[1, 2], -1.0, 1.0)))
    yaw = float(np.arctan2(R[0, 2], R[2, 2]))
    roll = float(np.arctan2(R[1, 0], R[1, 1]))
    return pitch, yaw, roll


@dataclass
class Neutral:
    """The neutral face measured on the calibration frames, in its own frame (camera
    axes of the neutral pose, pixels, centred on the stable landmarks)."""

    reference: np.ndarray                   # (478, 3) mean neutral landmarks
    points: dict[str, np.ndarray]           # feature point -> (3,) its landmark's neutral position
    fapu: Fapu                              # measured on fdp_points
    lid_gap: np.ndarray                     # (2,) left, right: 3.1-3.3, 3.2-3.4 gaps
    iris_offset: np.ndarray                 # (2, 3) left, right iris centre - eye centre
    frames: tuple[int, int] = (0, 0)        # the frames it was measured on, [a, b)
    spread: float = 0.0                     # RMS scatter of the frames about the mean / ES0
    #: the MPEG-4 points: the landmarks moved by their offsets (data/mediapipe_offsets.csv)
    fdp_points: dict[str, np.ndarray] = field(default_factory=dict)


def _eye(q: np.ndarray, side: str) -> tuple[np.ndarray, float]:
    """Iris centre offset from the eye corners' midpoint, and the lid gap, of one eye
    (``q``: landmarks in the face frame)."""
    m = landmark_map()
    if side == "left":
        a, b, top, bottom = "3.7", "3.11", "3.1", "3.3"
    else:
        a, b, top, bottom = "3.8", "3.12", "3.2", "3.4"
    centre = (q[m.index(a)] + q[m.index(b)]) / 2
    offset = q[IRIS_CENTRES[side]] - centre
    gap = float(q[m.index(top), 1] - q[m.index(bottom), 1])
    return offset, gap


def head_pose(neutral: "Neutral", points: np.ndarray):
    """The similarity (:class:`~mpeg4face.decoder.personalise.feature_points.Similarity`)
    from the neutral face's frame to these camera points, fitted on the stable landmarks."""
    return _pose(neutral.reference, np.asarray(points, np.float64))


def _pose(reference: np.ndarray, points: np.ndarray):
    return fit_similarity(reference[_STABLE], points[_STABLE], "the stable landmarks")


def has_pose(points: np.ndarray | None) -> bool:
    """Whether camera points ``(478, 3)`` are a face the tracker can use: every landmark
    finite, and the stable landmarks spread enough to determine a head pose -- not all in
    one place (:data:`MIN_SPREAD_PX`) nor on one line (:data:`MIN_FLATNESS`), as
    FaceMesh's landmarks may collapse for a face at the image's border (float32
    landmarks: never exactly, so the bounds are the tracker's, wider than
    :func:`fit_similarity`'s).  A frame without a pose counts as a frame without a face."""
    if points is None:
        return False
    p = np.asarray(points, np.float64)
    if p.shape != (LANDMARKS, 3) or not np.isfinite(p).all():
        return False
    s = p[_STABLE]
    s = s - s.mean(0)
    spread = np.linalg.svd(s, compute_uv=False) / np.sqrt(len(s))       # RMS extent along each axis
    return bool(spread[0] >= MIN_SPREAD_PX and spread[1] >= MIN_FLATNESS * spread[0])


def _to_face_frame(points: np.ndarray, reference: np.ndarray):
    """``points`` in the neutral face's frame, and the fitted pose ``(s, R, t)``."""
    fit = _pose(reference, points)
    return fit.inverse().apply(points), fit.scale, fit.rotation, fit.translation


def calibrate(points: np.ndarray, frames: tuple[int, int] | None = None, source: str = "neutral frames",
              raw: bool = False) -> Neutral:
    """Measure the neutral face on camera points ``(F, 478, 3)`` (the frames of the
    neutral range that have a face).  Frames are aligned on the stable landmarks
    (generalised Procrustes, two rounds) and averaged.  The FAPUs are measured on the
    MPEG-4 points, the landmarks plus their offsets (``raw``: without the offsets, as
    ``tools/make_landmark_offsets.py`` measures them)."""
    pts = np.asarray(points, np.float64)
    if pts.ndim == 3 and pts.shape[1:] == (LANDMARKS, 3):
        pts = pts[[has_pose(p) for p in pts]]          # a frame without a pose has no face
    if pts.ndim != 3 or pts.shape[1:] != (LANDMARKS, 3) or len(pts) == 0:
        raise InputError("no frame with a face to measure the neutral face on", source)
    ref = pts[0] - pts[0][_STABLE].mean(0)
    for _ in range(2):
        aligned = np.stack([_to_face_frame(p, ref)[0] for p in pts])
        ref = aligned.mean(0)
        ref = ref - ref[_STABLE].mean(0)
    # "straight ahead" is the neutral frames' mean orientation, not the first frame's
    rotations = np.stack([_to_face_frame(p, ref)[2] for p in pts])
    u, _, vt = np.linalg.svd(rotations.mean(0))
    mean_r = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt)) or 1.0]) @ vt
    ref = ref @ mean_r.T
    aligned = np.stack([_to_face_frame(p, ref)[0] for p in pts])
    m = landmark_map()
    fp = {label: ref[i] for label, i in zip(m.labels, m.landmarks)}
    es0 = fapu_from_feature_points(fp, source).ES0
    offsets = {} if raw else landmark_offsets()
    fdp_points = {k: v + offsets.get(k, 0.0) * es0 for k, v in fp.items()}
    fapu = fapu_from_feature_points(fdp_points, source)
    left, gl = _eye(ref, "left")
    right, gr = _eye(ref, "right")
    if min(gl, gr) <= 0.05 * fapu.ES0:
        raise InputError("the eyes look closed in the neutral frames (choose open-eyed frames with "
                         "--neutral-frames A:B)", source)
    spread = float(np.sqrt(((aligned - ref) ** 2).sum(-1).mean()) / fapu.ES0)
    a, b = frames if frames is not None else (0, len(pts))
    return Neutral(ref, fp, fapu, np.array([gl, gr]), np.stack([left, right]), (int(a), int(b)), spread,
                   fdp_points)


class OneEuro:
    """One-Euro filter over a vector of channels (Casiez et al. 2012): a low-pass whose
    cut-off rises with speed.  ``min_cutoff`` Hz, ``beta`` Hz per (unit/s), ``x`` in
    the channels' own units."""

    def __init__(self, min_cutoff: np.ndarray, beta: np.ndarray, d_cutoff: float = 1.0):
        self.min_cutoff = np.asarray(min_cutoff, float)
        self.beta = np.asarray(beta, float)
        self.d_cutoff = float(d_cutoff)
        self.x: np.ndarray | None = None
        self.dx: np.ndarray | None = None

    @staticmethod
    def _alpha(cutoff, dt):
        tau = 1.0 / (2 * np.pi * cutoff)
        return 1.0 / (1.0 + tau / dt)

    def reset(self, x: np.ndarray | None = None) -> None:
        self.x = None if x is None else np.asarray(x, float).copy()
        self.dx = None if x is None else np.zeros_like(self.x)

    def __call__(self, x: np.ndarray, dt: float) -> np.ndarray:
        x = np.asarray(x, float)
        if self.x is None:
            self.reset(x)
            return x.copy()
        dt = max(float(dt), 1e-4)
        dx = (x - self.x) / dt
        a_d = self._alpha(self.d_cutoff, dt)
        self.dx = self.dx + a_d * (dx - self.dx)
        cutoff = self.min_cutoff + self.beta * np.abs(self.dx)
        a = self._alpha(cutoff, dt)
        self.x = self.x + a * (x - self.x)
        return self.x.copy()


def _translational(neutral: Neutral):
    """The tracked translational FAPs the tracker sees, as arrays: FAP columns, their
    landmarks, positive directions (rows), FAPU sizes and neutral positions.  The jaw
    (3, 15: the mandible's mean) and the eyelids are measured apart."""
    m = landmark_map()
    units = neutral.fapu.units()
    cols, marks, dirs, size, rest = [], [], [], [], []
    for k in TRACKED_FAPS:
        fap = tables.fap(k)
        if fap.is_rotation or k in EYELID_FAPS or k in (3, 15):
            continue
        label = fap.feature_points[0]
        if label in m.labels and fap.direction_vector is not None:
            cols.append(k - 1)
            marks.append(m.index(label))
            dirs.append(fap.direction_vector)
            size.append(units[fap.fapu])
            rest.append(neutral.points[label])
    return (np.asarray(cols), np.asarray(marks), np.asarray(dirs, float), np.asarray(size, float),
            np.asarray(rest, float))


def fap_units(values: np.ndarray) -> np.ndarray:
    """Measured FAP values -> the integers a stream carries (rounded; NaN as 0; bounded
    far beyond any FAP range, which the decoder clamps)."""
    v = np.rint(np.nan_to_num(np.asarray(values, float), nan=0.0))
    return np.clip(v, -(1 << 20), 1 << 20).astype(np.int32)


def _quant_steps() -> np.ndarray:
    return np.array([max(tables.fap(k).quant_step, 1) for k in range(1, tables.FAP_COUNT + 1)], float)


@dataclass
class FrameMeasure:
    """What one frame measured, before filtering (for tests and the preview)."""

    values: np.ndarray                       # (68,) raw FAP units
    closure: np.ndarray                      # (2,) left, right lid closure 0..1
    face_points: np.ndarray                  # (478, 3) landmarks in the neutral face's frame
    scale: float                             # frame / neutral size


@dataclass
class FapExtractor:
    """Causal FAPs from camera points, one frame at a time (the same for a file and for
    a live camera).  ``step(points or None, dt)`` -> ``(68,)`` FAP units; the FAPs it
    sets are :data:`TRACKED_FAPS` (``mask``)."""

    neutral: Neutral
    smoothing: bool = True
    min_cutoff_hz: float = 2.0
    beta: float = 0.1                # Hz of cut-off per quantiser step/s of speed
    _filter: OneEuro = field(init=False, repr=False)
    _last: np.ndarray = field(init=False, repr=False)
    _missing_s: float = field(init=False, default=0.0)
    _had_face: bool = field(init=False, default=False)

    def __post_init__(self):
        steps = _quant_steps()
        self._steps = steps
        n = tables.FAP_COUNT
        # in quantiser steps: the filter's beta is per step/s
        self._filter = OneEuro(np.full(n, self.min_cutoff_hz), np.full(n, self.beta))
        self._trans = _translational(self.neutral)
        self._last = np.zeros(n)
        self.mask = np.zeros(n, bool)
        self.mask[[k - 1 for k in TRACKED_FAPS]] = True
        self.last_measure: FrameMeasure | None = None
        self.blinking = np.zeros(2, bool)

    # ------------------------------------------------------------------ measure
    def measure(self, points: np.ndarray) -> FrameMeasure:
        """Raw FAPs of one frame of camera points ``(478, 3)``."""
        nt = self.neutral
        q, s, R, _ = _to_face_frame(np.asarray(points, np.float64), nt.reference)
        v = np.zeros(tables.FAP_COUNT)
        units = nt.fapu.units()
        cols, marks, dirs, size, rest = self._trans
        v[cols] = np.einsum("ij,ij->i", q[marks] - rest, dirs) / size
        jaw = list(JAW_LANDMARKS)
        mandible = (q[jaw] - nt.reference[jaw]).mean(0)
        v[2] = float(-mandible[1]) / units["MNS"]           # open_jaw (clipped at 0 after filtering)
        v[14] = float(mandible @ np.asarray(tables.fap(15).direction_vector, float)) / units["MW"]
        pitch, yaw, roll = euler_angles(R)
        v[47], v[48], v[49] = pitch / tables.AU, yaw / tables.AU, roll / tables.AU
        closure = np.zeros(2)
        m = landmark_map()
        radius = EYE_RADIUS_ES0 * nt.fapu.ES0
        p = np.asarray(points, np.float64)
        for e, side in enumerate(("left", "right")):
            _, gap = _eye(q, side)
            # the gaze from the iris's image position (FaceMesh's iris depth is poor): its
            # offset from where the neutral gaze would put it under this head pose
            a, b = ("3.7", "3.11") if side == "left" else ("3.8", "3.12")
            mid = (p[m.index(a)] + p[m.index(b)]) / 2
            seen = p[IRIS_CENTRES[side]] - mid
            expected = s * (R @ nt.iris_offset[e])
            moved = np.r_[(seen - expected)[:2], 0.0]
            offset_face = (R.T @ moved) / s
            c = (1.0 - gap / nt.lid_gap[e]) / (1.0 - CLOSED_GAP)
            closure[e] = float(np.clip(c, 0.0, 1.0))
            top, bottom = ("3.1", "3.3") if side == "left" else ("3.2", "3.4")
            down = nt.points[top][1] - q[m.index(top), 1]
            up = q[m.index(bottom), 1] - nt.points[bottom][1]
            total = max(down, 0.0) + max(up, 0.0)
            upper = max(down, 0.0) / total if total > 0.05 * nt.lid_gap[e] else 0.9
            amount = closure[e] * 1024.0                 # IRISD units: the lids meet at 1024
            v[18 + e] = amount * upper                   # 19 close_t_l, 20 close_t_r
            v[20 + e] = amount * (1.0 - upper)           # 21 close_b_l, 22 close_b_r
            rel = offset_face / radius
            yaw_e = np.arcsin(np.clip(rel[0], -0.9, 0.9))
            pitch_e = np.arcsin(np.clip(-rel[1], -0.9, 0.9))
            v[22 + e] = yaw_e / tables.AU                # 23 yaw_l, 24 yaw_r
            v[24 + e] = pitch_e / tables.AU              # 25 pitch_l, 26 pitch_r
        v[~self.mask] = 0.0
        return FrameMeasure(v, closure, q, s)

    # ------------------------------------------------------------------ step
    def step(self, points: np.ndarray | None, dt: float) -> np.ndarray:
        """The filtered FAPs of the next frame, ``dt`` seconds after the previous one;
        ``points`` None when the frame has no face.  Points that determine no head pose
        (collapsed into one place or onto one line, or not finite: :func:`has_pose`)
        are a frame without a face too: the last FAPs are held, then ease to neutral."""
        meas = None
        if has_pose(points):
            try:
                meas = self.measure(points)
            except DegenerateFit:                   # (has_pose's bounds are wider: not expected)
                meas = None
            if meas is not None and not np.isfinite(meas.values).all():
                meas = None
        if meas is None:
            self._missing_s += dt
            self.last_measure = None
            if self._missing_s <= HOLD_S:
                return self._last.copy()
            u = np.clip((self._missing_s - HOLD_S) / RETURN_S, 0.0, 1.0)
            fade = 1.0 - u * u * (3 - 2 * u)
            self._had_face = False
            return self._last * fade
        self.last_measure = meas
        x = meas.values / self._steps
        if not self._had_face:
            # a new face (the first, or after a gap): start from it, not from neutral
            self._filter.reset(x)
            self._had_face = True
        self._missing_s = 0.0
        out = (self._filter(x, dt) if self.smoothing else x) * self._steps
        out[2] = max(out[2], 0.0)                       # open_jaw is unidirectional
        lids = np.array([18, 20]), np.array([19, 21])
        for e in range(2):
            closing = meas.closure[e] > BLINK_CLOSURE
            if closing or self.blinking[e]:
                # a blink passes through unfiltered, and the filter follows it so that
                # the lid does not lag on reopening
                idx = lids[e]
                out[idx] = meas.values[idx]
                self._filter.x[idx] = x[idx]
                self._filter.dx[idx] = 0.0
                # the iris is hidden: the gaze holds
                eyes = np.array([22 + e, 24 + e])
                out[eyes] = self._last[eyes]
                self._filter.x[eyes] = self._last[eyes] / self._steps[eyes]
            self.blinking[e] = closing
        self._last = out
        return out.copy()
