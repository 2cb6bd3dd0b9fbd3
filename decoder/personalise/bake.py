"""A head baked for other players: its rig sampled into rigid transforms and
piecewise-linear displacement fields, and its look into vertex colours or atlas
coordinates.  What the FDP export (:mod:`.fdp_export`, Face Animation Tables) and the
glTF export (morph targets and joints) both write.

How the rig is sampled (:func:`sample_rig`):

* What the rig does rigidly is a transform (:data:`PARTS` says which parts hang from
  which), exact for every value: the head (yaw in ``HeadYaw`` outside pitch and roll in
  ``HeadPitchRoll``, both about 7.1, so ``R = yaw @ pitch @ roll`` as the rig composes
  it), each eyeball (yaw then pitch about its centre, thrust along z) and the mandible
  (``Jaw``: open_jaw turns about x about the chin 2.1 and, with thrust_jaw and
  shift_jaw, translates it: the rig's jaw transform written about the chin).
* Everything else is a displacement per FAP: the rig is posed with the FAP alone at
  sampled values, each vertex brought back into its part's frame (through the
  transforms at that value), and the displacement made piecewise linear between
  interval borders chosen per FAP: from the FAP's range ends and 0, the interval whose
  middle is worst is split while that error exceeds ``tolerance``.  This covers the
  skin fields (linear: one interval each side), the jaw's pull on the skin, the eyelids
  sliding over the eyeballs, the tongue and the lower neck, which turns less than the
  head (its displacement is what undoes the part of the head rotation it does not
  share).

Units are the head's model units; ``tolerance`` is in model units.
"""
from __future__ import annotations

import heapq
import itertools
from dataclasses import dataclass, field

import numpy as np

from ..face import tables
from ..face.head import IRIS_COLOR, HeadModel
from ..fdp import vrml
from .colour import linear_to_srgb

__all__ = ["DEFAULT_TOLERANCE", "MOVE_EPS", "PARTS", "FapSamples", "RigTransform", "SampledRig", "eye_uv",
           "fap_range", "rig_transforms", "sample_rig", "vertex_colors"]

#: the default bound on each table's sampling error, as a fraction of the head's height
DEFAULT_TOLERANCE = 2e-4
#: a vertex is in a FAP's table when it moves more than this (model units)
MOVE_EPS = 5e-6

#: face set name -> (head part, its transform chain, innermost last), in the head's part order
PARTS = {
    "Skin": ("skin", ("HeadYaw", "HeadPitchRoll")),
    "EyeLMesh": ("eye_l", ("HeadYaw", "HeadPitchRoll", "EyeL")),
    "EyeRMesh": ("eye_r", ("HeadYaw", "HeadPitchRoll", "EyeR")),
    "TeethUpper": ("teeth_upper", ("HeadYaw", "HeadPitchRoll")),
    "TeethLower": ("teeth_lower", ("HeadYaw", "HeadPitchRoll", "Jaw")),
    "Tongue": ("tongue", ("HeadYaw", "HeadPitchRoll", "Jaw")),
}


@dataclass
class RigTransform:
    """A rigid transform of the baked rig: its centre and, per FAP number, the rotation
    axis and angle per FAP value (radians), or the translation per FAP value (model
    units).  :meth:`matrix` is VRML's ``T * C * R * -C`` for one FAP at one value."""

    center: np.ndarray
    rotations: list = field(default_factory=list)      # (fap, axis (3,), radians per FAP unit)
    translations: list = field(default_factory=list)   # (fap, (3,) model units per FAP unit)

    def motion(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(R (3, 3), t (3,))`` for a FAP vector ``values`` (68,): the rotations composed
        in FAP order, the translations added."""
        R = np.eye(3)
        for f, axis, rate in sorted(self.rotations, key=lambda r: r[0]):
            if values[f - 1]:
                R = R @ vrml.rotation_matrix((*axis, rate * values[f - 1]))
        t = sum((d * values[f - 1] for f, d in self.translations), np.zeros(3))
        return R, t

    def matrix(self, fap: int, value: float) -> np.ndarray:
        v = np.zeros(tables.FAP_COUNT)
        v[fap - 1] = value
        R, t = self.motion(v)
        return vrml.compose_transform(t, self.center, (0, 0, 1, 0), (0, 0, 1, 0), (1, 1, 1), rotation_matrix=R)


@dataclass
class FapSamples:
    """One FAP's displacement field, piecewise linear: ``slopes[v, i]`` is vertex ``v``'s
    displacement per FAP unit between ``borders[i]`` and ``borders[i + 1]`` (FAP units,
    one of them 0), in its part's frame; ``moves``: the vertices it moves."""

    fap: int
    borders: np.ndarray          # (B,)
    slopes: np.ndarray           # (N, B - 1, 3) model units per FAP unit
    moves: np.ndarray            # (N,) bool


@dataclass
class SampledRig:
    """A rig as transforms and per-FAP displacement fields (:func:`sample_rig`)."""

    transforms: dict             # name -> RigTransform
    faps: dict                   # FAP number -> FapSamples (FAPs that move a vertex)
    tolerance: float             # model units


def sample_rig(head: HeadModel, rig, tolerance: float | None = None, max_splits: int = 64,
               ranges: dict | None = None) -> SampledRig:
    """The rig of ``head`` sampled (see the module docstring); ``tolerance`` model units
    (default :data:`DEFAULT_TOLERANCE` of the head's height), ``max_splits`` interval
    splits per FAP at most; ``ranges``: FAP number -> (lo, hi) FAP units to sample
    instead of the FAP's whole range."""
    p0 = np.asarray(head.positions, np.float64)
    height = float(np.ptp(p0[:, 1]))
    tol = DEFAULT_TOLERANCE * height if tolerance is None else float(tolerance)
    xf = rig_transforms(head, rig)
    slices = {name: head.part(part) for name, (part, _) in PARTS.items()}
    moved_by = {name: {g for g, *_ in t.rotations + t.translations} for name, t in xf.items()}

    def local_delta(fap: int, value: float) -> np.ndarray:
        """Each vertex's displacement in its part's frame with FAP ``fap`` alone at
        ``value``: the rig's pose brought back through the transforms at that value."""
        v = np.zeros(tables.FAP_COUNT)
        v[fap - 1] = value
        world = np.asarray(rig.pose(v).positions, np.float64)
        mats = {name: t.matrix(fap, value) for name, t in xf.items() if fap in moved_by[name]}
        if mats:
            for name, (_, chain) in PARTS.items():
                if any(t in mats for t in chain):
                    M = np.eye(4)
                    for t in chain:
                        if t in mats:
                            M = M @ mats[t]
                    sl = slices[name]
                    world[sl] = (world[sl] - M[:3, 3]) @ M[:3, :3]
        return world - p0

    out = {}
    for f in tables.faps()[2:]:
        lo, hi = (ranges or {}).get(f.number, fap_range(f))
        if lo == hi:
            continue
        samples = _sample(lambda value, fap=f.number: local_delta(fap, value), lo, hi, tol, np.zeros_like(p0),
                          max_splits)
        keys = sorted(samples)
        deltas = np.stack([samples[k] for k in keys], axis=1)            # (N, B, 3)
        steps = np.diff(deltas, axis=1)
        steps[np.abs(steps) < MOVE_EPS] = 0.0            # the rig's float32 rounding, not motion
        moves = np.abs(steps).max(axis=(1, 2)) > 0
        if moves.any():
            out[f.number] = FapSamples(f.number, np.asarray(keys), steps / np.diff(keys)[None, :, None], moves)
    return SampledRig(xf, out, tol)


def rig_transforms(head: HeadModel, rig) -> dict[str, RigTransform]:
    """The rig's rigid motions as :class:`RigTransform` s, by name (:data:`PARTS`)."""
    fp = head.feature_point_positions()
    units = {f.number: (head.fapu.unit(f.fapu) if f.fapu else 1.0) for f in tables.faps()}
    x, y, z = np.eye(3)
    pivot = np.asarray(rig.head_pivot, float)
    out = {"HeadYaw": RigTransform(pivot, [(49, y, units[49])]),
           "HeadPitchRoll": RigTransform(pivot, [(48, x, units[48]), (50, z, units[50])])}
    for name, k, (yaw, pitch, thrust) in (("EyeL", 0, (23, 25, 27)), ("EyeR", 1, (24, 26, 28))):
        out[name] = RigTransform(np.asarray(head.eye_centres[k], float), [(yaw, y, units[yaw]), (pitch, x, units[pitch])],
                           [(thrust, z * units[thrust])])
    # the mandible: R(open) about the chin, then (-shift, -open, +thrust) (FaceRig.jaw_transform)
    R, _ = rig.jaw_transform(units[3], 0.0, 0.0)
    angle = float(np.arctan2(R[2, 1], R[1, 1]))
    out["Jaw"] = RigTransform(np.asarray(fp["2.1"], float), [(3, x, angle)],
                        [(3, -y * units[3]), (14, z * units[14]), (15, -x * units[15])])
    return out


def fap_range(f) -> tuple[float, float]:
    """The FAP's range, where the rig clamps it (FAP units).  A unidirectional FAP is
    sampled on its negative side too, where it does nothing: a Transform it drives
    turns there, and the tables undo that."""
    lo, hi = (f.intra_range if f.intra_range else (0, 0))
    return float(lo), float(hi)


def _sample(delta, lo: float, hi: float, tol: float, zero: np.ndarray, max_splits: int) -> dict:
    """``value -> delta(value)`` at interval borders over ``lo .. hi`` (FAP units, with 0):
    the interval whose middle is worst is split until every middle is within ``tol`` of
    the straight line between its ends, or ``max_splits`` splits are spent (the
    middles already computed then become borders too)."""
    samples = {0.0: zero}
    for b in (lo, hi):
        if b != 0:
            samples[b] = delta(b)
    heap: list = []

    def consider(a: float, b: float) -> None:
        if b - a > 2.0:
            m = 0.5 * (a + b)
            samples[m] = delta(m)
            err = float(np.linalg.norm(samples[m] - 0.5 * (samples[a] + samples[b]), axis=1).max())
            heapq.heappush(heap, (-err, a, b))

    keys = sorted(samples)
    for a, b in itertools.pairwise(keys):
        consider(a, b)
    splits = 0
    while heap and -heap[0][0] > tol and splits < max_splits:
        _, a, b = heapq.heappop(heap)
        m = 0.5 * (a + b)
        consider(a, m)
        consider(m, b)
        splits += 1
    for err, a, b in heap:
        if -err <= tol:                      # a straight line is good enough there
            samples.pop(0.5 * (a + b))
    return samples


def eye_uv(head: HeadModel, sl: slice, rect, theta_max: float, pic_iris: float, pic_pupil: float) -> np.ndarray:
    """Atlas coordinates (0, 0 top-left) of the eye vertices in an eye picture laid out
    as the eye shader reads it (polar about the gaze axis, radius by angle)."""
    d = np.asarray(head.eye_dir[sl], np.float64)
    side = d[:, 3]
    xyz = d[:, :3] / np.maximum(np.linalg.norm(d[:, :3], axis=1, keepdims=True), 1e-12)
    theta = np.arccos(np.clip(xyz[:, 2], -1, 1))
    th_iris = float(np.arcsin(min(head.iris_radius / head.eye_radius, 1.0)))
    th_pupil = float(np.arcsin(min(head.pupil_radius / head.eye_radius, 1.0)))
    r = np.where(theta < th_pupil, theta / max(th_pupil, 1e-4) * pic_pupil,
                 np.where(theta < th_iris,
                          pic_pupil + (pic_iris - pic_pupil) * (theta - th_pupil) / max(th_iris - th_pupil, 1e-4),
                          pic_iris + (theta_max - pic_iris) * np.clip((theta - th_iris) / max(theta_max - th_iris, 1e-4),
                                                                      0, 1)))
    phi = np.arctan2(xyz[:, 1], xyz[:, 0] * side)
    q = 0.5 + 0.5 * (r / theta_max)[:, None] * np.c_[np.cos(phi), -np.sin(phi)]
    u0, v0, u1, v1 = rect
    return np.c_[u0 + q[:, 0] * (u1 - u0), v0 + q[:, 1] * (v1 - v0)]


def vertex_colors(head: HeadModel) -> np.ndarray:
    """sRGB per vertex of an untextured head: its albedo with the lips painted in, the
    baked occlusion folded in, and on the eyeballs a sclera, iris and pupil."""
    a = np.asarray(head.albedo, np.float64).copy()
    lip = np.clip((np.asarray(head.lip, np.float64) - 0.35) / 0.3, 0, 1)[:, None]
    a = a * (1 - lip) + np.asarray(head.lip_color, np.float64)[None] * lip
    a *= (0.35 + 0.65 * np.asarray(head.ao, np.float64))[:, None]
    for part in ("eye_l", "eye_r"):
        sl = head.part(part)
        d = np.asarray(head.eye_dir[sl, :3], np.float64)
        c = d[:, 2] / np.maximum(np.linalg.norm(d, axis=1), 1e-12)
        iris_cos = np.cos(np.arcsin(min(head.iris_radius / head.eye_radius, 1.0)))
        pupil_cos = np.cos(np.arcsin(min(head.pupil_radius / head.eye_radius, 1.0)))
        w_iris = np.clip((c - iris_cos) / 0.02 + 0.5, 0, 1)[:, None]
        w_pupil = np.clip((c - pupil_cos) / 0.01 + 0.5, 0, 1)[:, None]
        # as the eye shader paints them: a sclera that darkens away from the gaze, an
        # iris darker at the limbus (the skin shading this model gets is brighter)
        t = np.clip((c - iris_cos) / max(pupil_cos - iris_cos, 1e-4), 0, 1)[:, None]
        sclera = np.array([0.66, 0.62, 0.58]) * (1 - 0.25 * _smoothstep(0.7, 0.1, c))[:, None] * 0.8
        iris = np.asarray(IRIS_COLOR) * (0.45 + 0.55 * _smoothstep(0.0, 0.25, t)) * 0.75
        col = sclera * (1 - w_iris) + iris * w_iris
        a[sl] = col * (1 - w_pupil) + 0.012 * w_pupil
    return linear_to_srgb(np.clip(a, 0, 1))


def _smoothstep(e0: float, e1: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3 - 2 * t)
