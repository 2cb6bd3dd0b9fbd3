"""The head model: neutral mesh per part, feature points, FAPUs, shading data.

A :class:`HeadModel` is plain data (numpy arrays) that the animation deforms and the
renderer draws.  :func:`load_generic_head` returns the generic head shipped with the
package (built from the CC0 MakeHuman head by ``tools/build_generic_head.py``); FDP
personalisation produces the same type.

Axes follow MPEG-4: +y up, +z out of the face (the gaze), +x to the face's own left.
Model units are MakeHuman decimetres: the head is about 2.7 units tall and the eye
separation ES0 about 0.62.
"""
from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field
from importlib import resources
from typing import Mapping

import numpy as np

from . import tables
from .fapu import Fapu, fapu_from_feature_points
from .mesh import VertexNormals

__all__ = ["PART_NAMES", "MATERIALS", "MOUTH_MATERIALS", "MOUTH_SOLID_MATERIALS", "UNITS", "HeadModel", "HeadTexture",
           "FeaturePointSet", "load_generic_head"]

#: The parts of every head, in vertex order.
PART_NAMES = ("skin", "eye_l", "eye_r", "teeth_upper", "teeth_lower", "tongue")
#: Per-vertex material ids (the shader chooses its shading from them).
MATERIALS = {"skin": 0, "mouth": 1, "eye": 2, "cornea": 3, "teeth": 4, "gum": 5, "tongue": 6, "socket": 7}
#: Materials inside the mouth.
MOUTH_MATERIALS = (MATERIALS["mouth"], MATERIALS["teeth"], MATERIALS["gum"], MATERIALS["tongue"])
#: The solid parts in the mouth, which the renderer may skip while the lips are sealed.
MOUTH_SOLID_MATERIALS = (MATERIALS["teeth"], MATERIALS["gum"], MATERIALS["tongue"])
#: The iris colour of an untextured head (linear RGB, blue-grey; a photo texture brings its own).
IRIS_COLOR = (0.16, 0.22, 0.30)
#: What one model unit is.
UNITS = "decimetre (MakeHuman model unit; the generic head is about 2.7 units tall)"


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


class FeaturePointSet:
    """The 84 feature points as anchors on a mesh.

    Each point is ``sum_k weights[k] * positions[vertices[k]] + offset``: a vertex (one
    weight), a point on an edge or triangle (two or three weights), or a free point (no
    vertex, only the offset, e.g. 7.1 inside the neck).  Evaluating all 84 for a new pose
    is one gather and one weighted sum.
    """

    def __init__(self, labels, parts, vertices, weights, offsets, normal_points=()):
        self.labels: tuple[str, ...] = tuple(labels)
        self.parts: tuple[str | None, ...] = tuple(parts)
        self.vertices = _readonly(np.asarray(vertices, dtype=np.int64))     # (84, K)
        self.weights = _readonly(np.asarray(weights, dtype=np.float64))     # (84, K)
        self.offsets = _readonly(np.asarray(offsets, dtype=np.float64))     # (84, 3)
        #: points offset along the surface normal: (index, triangles (M, 3), distance)
        self.normal_points = tuple((int(i), _readonly(np.asarray(t, np.int64)), float(d))
                                   for i, t, d in normal_points)
        self._index = {lab: k for k, lab in enumerate(self.labels)}

    @classmethod
    def from_json(cls, doc: Mapping) -> "FeaturePointSet":
        pts = doc["points"]
        labels = tables.feature_point_labels()
        K = max(1, max(len(pts[lab]["vertices"]) for lab in labels))
        V = np.zeros((len(labels), K), np.int64)
        W = np.zeros((len(labels), K))
        O = np.zeros((len(labels), 3))
        parts, normal = [], []
        for i, lab in enumerate(labels):
            p = pts[lab]
            n = len(p["vertices"])
            V[i, :n] = p["vertices"]
            W[i, :n] = p["weights"]
            O[i] = p.get("offset", (0.0, 0.0, 0.0))
            parts.append(p["part"])
            if p.get("normal_offset"):
                normal.append((i, p["normal_triangles"], p["normal_offset"]))
        return cls(labels, parts, V, W, O, normal)

    def index(self, label: str) -> int:
        return self._index[label]

    def positions(self, vertex_positions: np.ndarray) -> np.ndarray:
        """``(84, 3)`` positions (model units) in the standard's order."""
        v = np.asarray(vertex_positions)
        out = np.einsum("pk,pkc->pc", self.weights, v[self.vertices]) + self.offsets
        for i, t, d in self.normal_points:
            n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]]).sum(axis=0)
            out[i] += d * n / np.linalg.norm(n)
        return out

    def as_dict(self, vertex_positions: np.ndarray) -> dict[str, np.ndarray]:
        return dict(zip(self.labels, self.positions(vertex_positions)))


@dataclass(eq=False)
class HeadTexture:
    """A textured head's texture: one atlas image and texture coordinates per *render
    vertex*.  Render vertices are head vertices split where the texture has a seam (the
    back of the head, the borders between the photo and the eye or mouth pictures):
    ``vertex[k]`` is the head vertex that render vertex ``k`` copies, and ``triangles``
    are :attr:`HeadModel.triangles` re-indexed onto render vertices (same order)."""

    atlas: np.ndarray              # (H, W, 3) uint8 sRGB, row 0 at the top
    vertex: np.ndarray             # (M,) int64 head vertex of each render vertex
    uv: np.ndarray                 # (M, 2) float32 atlas coordinates in [0, 1], (0, 0) = top-left
    triangles: np.ndarray          # (T, 3) int32 render-vertex triangles
    eye_rect: tuple[float, float, float, float]   # (u0, v0, u1, v1) of the eye picture in the atlas
    eye_theta_max: float           # radians from the gaze axis at the eye picture's inscribed circle
    eye_iris_angle: float          # radians: the iris edge in the eye picture
    eye_pupil_angle: float         # radians: the pupil edge in the eye picture
    iris_color: np.ndarray         # (3,) linear RGB the eye picture was recoloured to
    skin_color: np.ndarray         # (3,) linear RGB that fills what the photo does not show
    source: str = ""               # where the texture came from (image path)
    notes: tuple[str, ...] = ()    # what the fit decided (which eye gave the iris colour, ...)
    chart: np.ndarray | None = None   # (M,) uint8 atlas region of each render vertex (texture_fit.CHARTS)
    hair_color: np.ndarray | None = None    # (3,) linear RGB of the hair in the photo, when it shows
    brow_color: np.ndarray | None = None    # (3,) linear RGB of the eyebrows in the photo


@dataclass(eq=False)
class HeadModel:
    """A head: one vertex array for all parts, with per-part ranges."""

    positions: np.ndarray          # (N, 3) float64, neutral, model units
    triangles: np.ndarray          # (T, 3) int32
    part_ranges: dict[str, tuple[int, int]]   # vertex index ranges [start, stop)
    material: np.ndarray           # (N,) uint8, values of MATERIALS
    albedo: np.ndarray             # (N, 3) float32, linear RGB
    ao: np.ndarray                 # (N,) float32, baked ambient occlusion (1 = open)
    lip: np.ndarray                # (N,) float32, lip (vermilion) weight; the shader's 0.5 iso-line is the border
    lip_color: np.ndarray          # (3,) float32, linear RGB of the lips
    lip_pairs: np.ndarray          # (K, 2) upper/lower vertex pairs along the lip contact line
    contours: dict[str, np.ndarray]  # named vertex loops (lip_inner_upper, lid_upper_l, ...), +x end first
    eye_dir: np.ndarray            # (N, 4) float32: unit direction from the eye centre in
                                   # the eye's own frame (xyz), +1 left / -1 right eye (w), 0 elsewhere
    eye_centres: np.ndarray        # (2, 3) left, right eyeball centres
    eye_radius: float              # eyeball radius (model units)
    iris_radius: float             # iris radius on the eyeball (model units) = IRISD0 / 2
    pupil_radius: float            # neutral pupil radius = iris_radius / 3
    feature_points: FeaturePointSet
    units: str = UNITS
    texture: HeadTexture | None = None     # set for heads textured from a photo or a textured scan
    look: object = None                    # proxies.Look the FDP chose (hair, brows, lashes), or None
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def n_vertices(self) -> int:
        return len(self.positions)

    def part(self, name: str) -> slice:
        a, b = self.part_ranges[name]
        return slice(a, b)

    def part_triangles(self, name: str) -> np.ndarray:
        a, b = self.part_ranges[name]
        t = self.triangles
        return t[(t[:, 0] >= a) & (t[:, 0] < b)]

    def feature_point_positions(self, positions: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Feature points (label -> xyz, model units) on ``positions`` (default: neutral)."""
        return self.feature_points.as_dict(self.positions if positions is None else positions)

    @property
    def fapu(self) -> Fapu:
        """FAPUs measured on this head's neutral feature points (cached)."""
        if "fapu" not in self._cache:
            self._cache["fapu"] = fapu_from_feature_points(self.feature_point_positions(), "generic head")
        return self._cache["fapu"]

    @property
    def mouth_opening(self) -> np.ndarray:
        """The inner lip contour as one loop of vertex indices (the upper lip's inner
        edge from the +x corner, then the lower one's back): what bounds the mouth's
        opening (empty if the head has no such contours)."""
        if "mouth_opening" not in self._cache:
            up = self.contours.get("lip_inner_upper", np.zeros(0, np.int64))
            low = self.contours.get("lip_inner_lower", np.zeros(0, np.int64))
            loop = [int(v) for v in up] + [int(v) for v in low[::-1]]
            out = [v for i, v in enumerate(loop) if v != loop[i - 1]] if len(loop) > 2 else []
            self._cache["mouth_opening"] = np.asarray(out, np.int64)
        return self._cache["mouth_opening"]

    def lips_sealed(self, positions: np.ndarray, tolerance: float = 2e-4) -> bool:
        """True when no pair along the lip contact line is further apart than in the
        neutral face (plus ``tolerance``, model units): nothing inside the mouth shows."""
        p = self.lip_pairs
        if "lip_gap0" not in self._cache:
            n = self.positions
            self._cache["lip_gap0"] = np.linalg.norm(n[p[:, 0]] - n[p[:, 1]], axis=1)
        gap = np.linalg.norm(positions[p[:, 0]] - positions[p[:, 1]], axis=1)
        return bool(np.all(gap <= self._cache["lip_gap0"] + tolerance))

    def eye_surface_radius(self, cos_gaze: np.ndarray) -> np.ndarray:
        """Radius of the eye's outer surface (eyeball, and the cornea's bulge near the gaze
        axis) as a function of the cosine of the angle from the gaze (model units)."""
        if "cornea_profile" not in self._cache:
            sl = self.part("eye_l")
            cornea = self.material[sl] == MATERIALS["cornea"]
            d = self.positions[sl][cornea] - self.eye_centres[0]
            r = np.linalg.norm(d, axis=1)
            cosg = d[:, 2] / r
            bins = np.linspace(0.5, 1.0, 26)
            idx = np.digitize(cosg, bins)
            prof = np.array([r[idx == i].max() if np.any(idx == i) else 0.0 for i in range(len(bins) + 1)])
            prof = np.maximum.accumulate(np.maximum(prof - self.eye_radius, 0.0))
            self._cache["cornea_profile"] = (bins, prof)
        bins, prof = self._cache["cornea_profile"]
        return self.eye_radius + prof[np.digitize(np.asarray(cos_gaze), bins)]

    @property
    def normals(self) -> VertexNormals:
        """Vertex-normal computer for this topology (cached): ``head.normals(positions)``."""
        if "normals" not in self._cache:
            self._cache["normals"] = VertexNormals(self.triangles, self.n_vertices)
        return self._cache["normals"]


@functools.cache
def load_generic_head() -> HeadModel:
    """The package's generic head (loaded once; arrays are read-only)."""
    folder = resources.files(__package__).joinpath("data", "head")
    with folder.joinpath("generic_head.npz").open("rb") as fh:
        z = np.load(fh)
        data = {k: z[k] for k in z.files}
    doc = json.loads(folder.joinpath("feature_points.json").read_text("utf-8"))
    names = [str(s) for s in data["part_names"]]
    ranges = {n: (int(a), int(b)) for n, (a, b) in zip(names, data["part_ranges"])}
    return HeadModel(
        positions=_readonly(data["positions"].astype(np.float64)),
        triangles=_readonly(data["triangles"].astype(np.int32)),
        part_ranges=ranges,
        material=_readonly(data["material"]),
        albedo=_readonly(data["albedo"]),
        ao=_readonly(data["ao"]),
        lip=_readonly(data["lip"]),
        lip_color=_readonly(data["lip_color"]),
        lip_pairs=_readonly(data["lip_pairs"].astype(np.int64)),
        contours={k[len("contour_"):]: _readonly(v.astype(np.int64)) for k, v in data.items() if k.startswith("contour_")},
        eye_dir=_readonly(data["eye_dir"]),
        eye_centres=_readonly(data["eye_centres"]),
        eye_radius=float(data["eye_radius"]),
        iris_radius=float(data["iris_radius"]),
        pupil_radius=float(data["pupil_radius"]),
        feature_points=FeaturePointSet.from_json(doc),
    )
