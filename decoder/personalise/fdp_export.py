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

How the rig becomes tables (:func:`.bake.sample_rig` samples it):

* Its rigid motions are ``Transform`` s with ``FaceDefTransform`` s, exact for every
  value (the head, the eyeballs, the mandible).
* Everything else is a ``FaceDefMesh`` per FAP and face set, piecewise linear between
  the sampled borders.  Beyond the range ends an interval of zero displacement holds
  the motion where the rig clamps it.
* What tables cannot carry: FAPs combine by adding their tables, so the rig's few
  nonlinear interactions (the jaw turning skin that lip FAPs moved, the neck under two
  head rotations at once) are approximated; pupil dilation (29, 30) is shading in this
  project, not geometry; transforms are not clamped to the FAP ranges.  Visemes and
  expressions reach the face through their low-level definitions (the built-in tables
  every decoder has).

Units are the head's model units; ``tolerance`` is in model units.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..face import tables
from ..face.head import HeadModel
from ..fdp import fat, vrml
from .bake import PARTS, eye_uv, sample_rig, vertex_colors

__all__ = ["HOLD_BORDER", "ExportedFdp", "export_fdp"]

#: where the zero-displacement intervals that hold a clamped FAP end (FAP units)
HOLD_BORDER = 1e6


@dataclass
class ExportedFdp:
    """The FDP document and the images it names."""

    text: str
    images: dict                 # url -> (H, W, 3) uint8
    n_tables: int
    n_displacements: int
    tolerance: float             # model units
    borders: dict                # FAP number -> its interval borders (FAP units)


def export_fdp(head: HeadModel, rig, image_name: str = "face.png",
               tolerance: float | None = None) -> ExportedFdp:
    """``head`` and its :class:`~..face.rig.FaceRig` as an FDP document (see the module
    docstring).  ``image_name``: the url the texture atlas is written under (a textured
    head only); ``tolerance``: the sampling error bound per table, model units (default
    :data:`.bake.DEFAULT_TOLERANCE` of the head's height)."""
    sampled = sample_rig(head, rig, tolerance)
    xf = sampled.transforms
    parts = {name: head.part(part) for name, (part, _) in PARTS.items()}
    nodes = {name: vrml.Node("IndexedFaceSet", {}, 0, name) for name in PARTS}
    xnodes = {name: vrml.Node("Transform", {}, 0, name) for name in xf}

    face_tables, n_disp, borders_of = [], 0, {}
    for f in tables.faps()[2:]:
        fs = sampled.faps.get(f.number)
        unit = head.fapu.unit(f.fapu) if f.fapu else 1.0
        meshes = []
        if fs is not None:
            borders, slopes = list(fs.borders), fs.slopes
            pad_lo, pad_hi = borders[0] > -HOLD_BORDER, borders[-1] < HOLD_BORDER
            if pad_lo:
                borders.insert(0, -HOLD_BORDER)
            if pad_hi:
                borders.append(HOLD_BORDER)
            slopes = np.pad(slopes, ((0, 0), (int(pad_lo), int(pad_hi)), (0, 0))) / unit     # per FAPU
            for name, sl in parts.items():
                idx = np.flatnonzero(fs.moves[sl])
                if len(idx):
                    meshes.append(fat.MeshTable(nodes[name], np.asarray(borders), idx, slopes[sl][idx]))
                    n_disp += len(idx) * (len(borders) - 1)
            borders_of[f.number] = tuple(borders)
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
    return ExportedFdp(text, images, len(face_tables), n_disp, sampled.tolerance, borders_of)


def _scene_graph(head: HeadModel, xf: dict, image_name: str) -> tuple[str, dict]:
    tex = head.texture
    images = {}
    colors = None if tex is not None else vertex_colors(head)
    shapes = {}
    for name, (part, _) in PARTS.items():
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
                uv = eye_uv(head, slice(0, len(head.positions)), tex.eye_rect, theta_max, float(tex.eye_iris_angle),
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
