"""A head and its rig written as a complete FDP: a substitute model with Face Animation
Tables sampled from the rig, so that any MPEG-4 player with FAT support animates this
head as the project does.

The document (VRML / BIFS text)::

    Face {
      fdp FDP {
        featurePointsCoord Coordinate { point [ ... 84 points ... ] }
        faceSceneGraph [ DEF HeadYaw Transform { ... DEF HeadPitchRoll Transform { ...
            Shape { ... DEF Skin IndexedFaceSet { ... } }     # skin, upper teeth
            DEF EyeL Transform { ... }  DEF EyeR Transform { ... }
            DEF Jaw Transform { ... lower teeth, tongue ... } } } ]
        faceDefTables [ FaceDefTables { fapID 3 ... } ... ]
      }
      fit FIT { ... the default interpolation rules ... }
    }

How the rig becomes tables:

* What the rig does rigidly is a ``Transform`` with ``FaceDefTransform`` s, exact for
  every value: the head (yaw in ``HeadYaw`` outside pitch and roll in
  ``HeadPitchRoll``, both about 7.1, so ``R = yaw @ pitch @ roll`` as the rig composes
  it), each eyeball (yaw then pitch about its centre, thrust along z) and the mandible
  (``Jaw``: open_jaw turns about x about the chin 2.1 and, with thrust_jaw and
  shift_jaw, translates it: the rig's jaw transform written about the chin).
* Everything else is a ``FaceDefMesh`` per FAP and face set: the rig is posed with the
  FAP alone at sampled values, each vertex brought back into its face set's frame
  (through the transforms at that value), and the displacement made piecewise linear
  between interval borders chosen per FAP: from the FAP's range ends and 0, each
  interval is split at its middle while the middle's error exceeds ``tolerance``.
  This covers the skin fields (linear: one interval each side), the jaw's pull on the
  skin, the eyelids sliding over the eyeballs, the tongue and the lower neck, which
  turns less than the head (its displacement is what undoes the part of the head
  rotation it does not share).  Beyond the range ends an interval of zero
  displacement holds the motion where the rig clamps it.
* What tables cannot carry: FAPs combine by adding their tables, so the rig's few
  nonlinear interactions (the jaw turning skin that lip FAPs moved, lids that meet,
  the neck under two head rotations at once) are approximated; pupil dilation
  (29, 30) is shading in this project, not geometry; transforms are not clamped to
  the FAP ranges.  Visemes and expressions reach the face through their low-level
  definitions (the built-in tables every decoder has).

Units are the head's model units; ``tolerance`` is in model units.
"""
from __future__ import annotations

import heapq
import itertools
from dataclasses import dataclass, field

import numpy as np

from ..face import tables
from ..face.head import IRIS_COLOR, HeadModel
from ..fdp import fat, vrml
from .colour import linear_to_srgb

__all__ = ["DEFAULT_TOLERANCE", "HOLD_BORDER", "ExportedFdp", "export_fdp"]

#: the default bound on each table's sampling error, as a fraction of the head's height
DEFAULT_TOLERANCE = 2e-4
#: where the zero-displacement intervals that hold a clamped FAP end (FAP units)
HOLD_BORDER = 1e6
#: interval splits per FAP at most
MAX_SPLITS = 64
#: a vertex is in a FAP's table when it moves more than this (model units)
MOVE_EPS = 5e-6

_PARTS = {  # face set DEF name: (head part, transform chain innermost last), in the head's part order
    "Skin": ("skin", ("HeadYaw", "HeadPitchRoll")),
    "EyeLMesh": ("eye_l", ("HeadYaw", "HeadPitchRoll", "EyeL")),
    "EyeRMesh": ("eye_r", ("HeadYaw", "HeadPitchRoll", "EyeR")),
    "TeethUpper": ("teeth_upper", ("HeadYaw", "HeadPitchRoll")),
    "TeethLower": ("teeth_lower", ("HeadYaw", "HeadPitchRoll", "Jaw")),
    "Tongue": ("tongue", ("HeadYaw", "HeadPitchRoll", "Jaw")),
}


@dataclass
class _Xform:
    """A Transform of the export: its centre and, per FAP number, the rotation axis and
    angle per FAP value (radians), or the translation per FAP value (model units)."""

    center: np.ndarray
    rotations: list = field(default_factory=list)      # (fap, axis (3,), radians per FAP unit)
    translations: list = field(default_factory=list)   # (fap, (3,) model units per FAP unit)

    def matrix(self, fap: int, value: float) -> np.ndarray:
        R = np.eye(3)
        for f, axis, rate in sorted(self.rotations, key=lambda r: r[0]):
            if f == fap and value:
                R = R @ vrml.rotation_matrix((*axis, rate * value))
        t = sum((d * value for f, d in self.translations if f == fap), np.zeros(3))
        return vrml.compose_transform(t, self.center, (0, 0, 1, 0), (0, 0, 1, 0), (1, 1, 1), rotation_matrix=R)


@dataclass
class ExportedFdp:
    """The FDP document and the images it names."""

    text: str
    images: dict                 # url -> (H, W, 3) uint8
    n_tables: int
    n_displacements: int
    tolerance: float             # model units
    borders: dict                # FAP number -> its interval borders (FAP units)


def _transforms(head: HeadModel, rig) -> dict[str, _Xform]:
    fp = head.feature_point_positions()
    units = {f.number: (head.fapu.unit(f.fapu) if f.fapu else 1.0) for f in tables.faps()}
    x, y, z = np.eye(3)
    pivot = np.asarray(rig.head_pivot, float)
    out = {"HeadYaw": _Xform(pivot, [(49, y, units[49])]),
           "HeadPitchRoll": _Xform(pivot, [(48, x, units[48]), (50, z, units[50])])}
    for name, k, (yaw, pitch, thrust) in (("EyeL", 0, (23, 25, 27)), ("EyeR", 1, (24, 26, 28))):
        out[name] = _Xform(np.asarray(head.eye_centres[k], float), [(yaw, y, units[yaw]), (pitch, x, units[pitch])],
                           [(thrust, z * units[thrust])])
    # the mandible: R(open) about the chin, then (-shift, -open, +thrust) (FaceRig.jaw_transform)
    R, _ = rig.jaw_transform(units[3], 0.0, 0.0)
    angle = float(np.arctan2(R[2, 1], R[1, 1]))
    out["Jaw"] = _Xform(np.asarray(fp["2.1"], float), [(3, x, angle)],
                        [(3, -y * units[3]), (14, z * units[14]), (15, -x * units[15])])
    return out


def _fap_range(f) -> tuple[float, float]:
    """The FAP's range, where the rig clamps it (FAP units).  A unidirectional FAP is
    sampled on its negative side too, where it does nothing: a Transform it drives
    turns there, and the tables undo that."""
    lo, hi = (f.intra_range if f.intra_range else (0, 0))
    return float(lo), float(hi)


def export_fdp(head: HeadModel, rig, image_name: str = "face.png",
               tolerance: float | None = None) -> ExportedFdp:
    """``head`` and its :class:`~..face.rig.FaceRig` as an FDP document (see the module
    docstring).  ``image_name``: the url the texture atlas is written under (a textured
    head only); ``tolerance``: the sampling error bound per table, model units (default
    :data:`DEFAULT_TOLERANCE` of the head's height)."""
    p0 = np.asarray(head.positions, np.float64)
    height = float(np.ptp(p0[:, 1]))
    tol = DEFAULT_TOLERANCE * height if tolerance is None else float(tolerance)
    xf = _transforms(head, rig)
    parts = {name: head.part(part) for name, (part, _) in _PARTS.items()}
    nodes = {name: vrml.Node("IndexedFaceSet", {}, 0, name) for name in _PARTS}
    xnodes = {name: vrml.Node("Transform", {}, 0, name) for name in xf}

    moved_by = {name: {g for g, *_ in t.rotations + t.translations} for name, t in xf.items()}

    def local_delta(fap: int, value: float) -> np.ndarray:
        """Each vertex's displacement in its face set's frame with FAP ``fap`` alone at
        ``value``: the rig's pose brought back through the transforms at that value."""
        v = np.zeros(tables.FAP_COUNT)
        v[fap - 1] = value
        world = np.asarray(rig.pose(v).positions, np.float64)
        mats = {name: t.matrix(fap, value) for name, t in xf.items() if fap in moved_by[name]}
        if mats:
            for name, (_, chain) in _PARTS.items():
                if any(t in mats for t in chain):
                    M = np.eye(4)
                    for t in chain:
                        if t in mats:
                            M = M @ mats[t]
                    sl = parts[name]
                    world[sl] = (world[sl] - M[:3, 3]) @ M[:3, :3]
        return world - p0

    face_tables, n_disp, borders_of = [], 0, {}
    for f in tables.faps()[2:]:
        lo, hi = _fap_range(f)
        if lo == hi:
            continue
        unit = head.fapu.unit(f.fapu) if f.fapu else 1.0
        samples = _sample(lambda value, fap=f.number: local_delta(fap, value), lo, hi, tol, np.zeros_like(p0))
        keys = sorted(samples)
        deltas = np.stack([samples[k] for k in keys], axis=1)            # (N, B, 3)
        steps = np.diff(deltas, axis=1)
        steps[np.abs(steps) < MOVE_EPS] = 0.0            # the rig's float32 rounding, not motion
        slopes = steps / np.diff(keys)[None, :, None] / unit
        borders = list(keys)
        pad_lo, pad_hi = keys[0] > -HOLD_BORDER, keys[-1] < HOLD_BORDER
        if pad_lo:
            borders.insert(0, -HOLD_BORDER)
        if pad_hi:
            borders.append(HOLD_BORDER)
        slopes = np.pad(slopes, ((0, 0), (int(pad_lo), int(pad_hi)), (0, 0)))
        moves = np.abs(steps).max(axis=(1, 2)) > 0
        meshes = []
        for name, sl in parts.items():
            idx = np.flatnonzero(moves[sl])
            if len(idx):
                meshes.append(fat.MeshTable(nodes[name], np.asarray(borders), idx, slopes[sl][idx]))
                n_disp += len(idx) * (len(borders) - 1)
        transforms = []
        for tname, t in xf.items():
            for g, axis, rate in t.rotations:
                if g == f.number:
                    transforms.append(fat.TransformTable(xnodes[tname], "rotation", np.r_[axis, rate / unit],
                                                         np.zeros(3), np.zeros(3)))
            for g, d in t.translations:
                if g == f.number:
                    transforms.append(fat.TransformTable(xnodes[tname], "translation", np.array([0, 0, 1, 0.0]),
                                                         np.zeros(3), d / unit))
        if meshes or transforms:
            face_tables.append(fat.AnimationTable(f.number, 0, tuple(meshes), tuple(transforms)))
            borders_of[f.number] = tuple(borders)
    scene, images = _scene_graph(head, xf, image_name)
    fps = head.feature_point_positions()
    points = ",\n      ".join(" ".join(f"{c:.9g}" for c in fps[k]) for k in tables.feature_point_labels())
    text = ("#VRML V2.0 utf8\n"
            "# An MPEG-4 FDP written by mpeg4face: a substitute model (the head as faceSceneGraph) with\n"
            "# Face Animation Tables sampled from its rig, and a FIT of the default interpolation rules.\n"
            "Face {\n fdp FDP {\n"
            f"  featurePointsCoord Coordinate {{ point [\n      {points} ] }}\n"
            f"  faceSceneGraph [\n{scene}\n  ]\n"
            f"  faceDefTables {fat.format_tables(face_tables, digits=6, per_line=12)}\n"
            " }\n"
            f" fit {fat.format_fit(fat.default_fit())}\n"
            "}\n")
    return ExportedFdp(text, images, len(face_tables), n_disp, tol, borders_of)


def _eye_uv(head: HeadModel, sl: slice, rect, theta_max: float, pic_iris: float, pic_pupil: float) -> np.ndarray:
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


def _vertex_colors(head: HeadModel) -> np.ndarray:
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


def _sample(delta, lo: float, hi: float, tol: float, zero: np.ndarray) -> dict:
    """``value -> delta(value)`` at interval borders over ``lo .. hi`` (FAP units, with 0):
    the interval whose middle is worst is split until every middle is within ``tol`` of
    the straight line between its ends, or :data:`MAX_SPLITS` splits are spent (the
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
    while heap and -heap[0][0] > tol and splits < MAX_SPLITS:
        _, a, b = heapq.heappop(heap)
        m = 0.5 * (a + b)
        consider(a, m)
        consider(m, b)
        splits += 1
    for err, a, b in heap:
        if -err <= tol:                      # a straight line is good enough there
            samples.pop(0.5 * (a + b))
    return samples


def _scene_graph(head: HeadModel, xf: dict, image_name: str) -> tuple[str, dict]:
    tex = head.texture
    images = {}
    colors = None if tex is not None else _vertex_colors(head)
    shapes = {}
    for name, (part, _) in _PARTS.items():
        a, b = head.part_ranges[part]
        tri = head.part_triangles(part)
        geo = [f"coord Coordinate {{ point [\n        {fat.format_numbers(head.positions[a:b], 12, 7)} ] }}",
               f"coordIndex [ {' '.join(f'{i} {j} {k} -1' for i, j, k in (tri - a).tolist())} ]"]
        appearance = "Appearance { material Material { diffuseColor 1 1 1 } }"
        if tex is not None:
            rt = tex.triangles[np.flatnonzero((head.triangles[:, 0] >= a) & (head.triangles[:, 0] < b))]
            used = np.unique(rt)
            remap = np.full(len(tex.uv), -1, np.int64)
            remap[used] = np.arange(len(used))
            uv = np.asarray(tex.uv[used], np.float64)
            if part in ("eye_l", "eye_r"):
                theta_max = float(tex.eye_theta_max)
                uv = _eye_uv(head, slice(0, len(head.positions)), tex.eye_rect, theta_max, float(tex.eye_iris_angle),
                             float(tex.eye_pupil_angle))[tex.vertex[used]]
            st = np.c_[uv[:, 0], 1.0 - uv[:, 1]]            # VRML: (0, 0) bottom-left
            geo += [f"texCoord TextureCoordinate {{ point [\n        {fat.format_numbers(st, 12, 6)} ] }}",
                    f"texCoordIndex [ {' '.join(f'{i} {j} {k} -1' for i, j, k in remap[rt].tolist())} ]"]
            appearance = (f"Appearance {{ material Material {{ diffuseColor 1 1 1 }} "
                          f"texture ImageTexture {{ url \"{image_name}\" }} }}")
        else:
            geo.append(f"color Color {{ color [\n        {fat.format_numbers(colors[a:b], 12, 4)} ] }}")
        shapes[name] = (f"Shape {{\n      appearance {appearance}\n      geometry DEF {name} IndexedFaceSet {{\n"
                        "        solid FALSE creaseAngle 1.2\n        " + "\n        ".join(geo) + "\n      } }")
    if tex is not None:
        images[image_name] = np.asarray(tex.atlas, np.uint8)

    def transform(name, children):
        c = " ".join(f"{v:.9g}" for v in xf[name].center)
        return f"DEF {name} Transform {{ center {c} children [\n" + "\n".join(children) + "\n] }"

    eyes = [transform("EyeL", [shapes["EyeLMesh"]]), transform("EyeR", [shapes["EyeRMesh"]])]
    jaw = transform("Jaw", [shapes["TeethLower"], shapes["Tongue"]])
    # the face sets in the head's part order, so that the model's vertices are the head's
    inner = transform("HeadPitchRoll", [shapes["Skin"], *eyes, shapes["TeethUpper"], jaw])
    return transform("HeadYaw", [inner]), images
