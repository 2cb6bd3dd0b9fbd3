"""Substitute models: a face that arrives with its own meshes and Face Animation Tables.

An FDP whose ``faceSceneGraph`` comes with ``faceDefTables`` (:mod:`..fdp.fat`) is not
a calibration of the generic head: it *is* the face.  :func:`substitute_model` turns it
into the two objects every presentation already takes - a :class:`~..face.head.HeadModel`
(all face sets as one vertex array in the scene's root frame, their colours or one
texture atlas of their ``ImageTexture`` s) and a rig with ``pose(values)`` -
:class:`TableRig`, which plays FAPs through the tables only.

Semantics (ISO/IEC 14496-1 FaceDefMesh / FaceDefTransform; the normative text was not
available, the choices are in ``docs/substitute_models.md``):

* **FaceDefMesh**: for a FAP value ``f`` (FAP units) and borders ``b_0 < ... < b_n``
  (one of them 0), interval ``i`` contributes ``c_i = clip(f, b_i, b_i+1) -
  clip(0, b_i, b_i+1)`` times its displacement ``D_i``, and the vertex moves by
  ``FAPU * sum_i c_i D_i`` in its face set's own coordinates: piecewise linear in
  ``f``, exact at the borders, and (choice) extended linearly beyond the first and last
  border.  Every table's coefficients for one frame are one vector, and all the vertex
  offsets one sparse product.
* **FaceDefTransform** changes one field of a ``Transform``, per FAP unit times the
  FAPU: ``rotation`` turns by ``angle * FAPU * f`` about the axis, after the node's own
  rotation; ``translation`` adds ``translationDef * FAPU * f``; ``scale`` multiplies the
  node's scale by ``1 + scaleDef * FAPU * f``.  Several FAPs on one field combine in
  FAP order (rotations composed, translations and scales added).
* **Visemes and expressions** (``fapID`` 1 / 2 with ``highLevelSelect``): the table is
  played with the selection's weight in the frame, on the 0..63 scale of
  ``viseme_blend`` / ``expression_intensity`` (``select1`` at ``blend``, ``select2`` at
  ``63 - blend``; expressions at their intensities), FAPU 1.  A viseme or expression
  without a table reaches the face through its low-level FAPs (the built-in
  definitions) and their tables.

The FAPUs are measured on the FDP's feature points (in the scene's frame); feature
points the FDP does not give are completed as for the generic head (cylindrical
interpolation of the generic points' displacements) and each rides on its nearest
vertex, so they follow the animation.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..errors import InputError
from ..face import tables
from ..face.fapu import fapu_from_feature_points
from ..face.head import MATERIALS, PART_NAMES, FeaturePointSet, HeadModel, HeadTexture
from ..face.rig import Pose, check_pose, reach_error
from ..fdp import vrml
from ..fdp.definition import FaceDefinition
from ..limits import MAX_POSE_COORDINATE
from .colour import srgb_to_linear
from .cylindrical import head_cylinder
from .degenerate import DegenerateFit
from .feature_points import check_outlying_points, fit_similarity, interpolate_missing

__all__ = ["DEFAULT_COLOR", "TableRig", "substitute_model", "table_coefficients"]

#: the colour of a face set without Material or texture (sRGB)
DEFAULT_COLOR = (0.80, 0.62, 0.52)
_EYE4 = np.eye(4)
#: FAP 1 / 2 weights run 0..63 (viseme_blend, expression_intensity)
_HIGH_MAX = 63.0
#: FAP values played through the tables are kept within this (FAP units): beyond every range
#: (head rotations reach 3e5 AU) and within the tables' borders
_VALUE_LIMIT = 1e7


def table_coefficients(values: np.ndarray, fap_of: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Per interval, ``clip(f, lo, hi) - clip(0, lo, hi)`` with ``f`` the value of its FAP:
    the amount of ``f`` inside the interval, signed (``lo``/``hi`` may be -inf/+inf for the
    outermost intervals, which extend the table linearly)."""
    f = np.asarray(values, np.float64)[fap_of]
    return np.clip(f, lo, hi) - np.clip(0.0, lo, hi)


@dataclass
class _Transform:
    node: vrml.Node
    fields: dict                       # the neutral fields (vrml.transform_fields)
    matrix: np.ndarray                 # (4, 4) neutral
    rotations: list                    # (channel, axis (3,), angle per FAP unit x FAPU)
    translations: list                 # (channel, (3,) per FAP unit x FAPU)
    scales: list                       # (channel, (3,) per FAP unit x FAPU)


class TableRig:
    """Plays FAP frames on a substitute model through its Face Animation Tables.

    ``pose(values, high=None)``: ``values`` (68,) FAP units (low-level; entries 0 and 1
    ignored), ``high`` (15 + 7,) the viseme and expression weights on the 0..63 scale
    (:meth:`high_level_weights`) for the selections that have tables."""

    #: the FDP's Face Interpolation Table (``fdp.fat.InterpolationTable``), which replaces
    #: the built-in FAP interpolation rules for streams played on this face
    interpolation = None

    def __init__(self, head: HeadModel, instances, face_tables, fapu, source: str = "<fdp>"):
        self.head = head
        self.fapu = fapu
        self.source = source
        self.tables = tuple(face_tables)
        # channels: 0..67 the FAPs (their values), 68.. the tabled visemes / expressions
        self.high_channels = {}
        for t in self.tables:
            if t.fap <= 2 and (t.fap, t.select) not in self.high_channels:
                self.high_channels[(t.fap, t.select)] = tables.FAP_COUNT + len(self.high_channels)
        units = np.ones(tables.FAP_COUNT + len(self.high_channels))
        for k, fap in enumerate(tables.faps()):
            if k >= 2:
                units[k] = fapu.unit(fap.fapu) if fap.fapu else 1.0
        self._channel_units = units
        # local vertices: each face set once, however often it is instanced
        face_sets: dict[int, int] = {}
        local = []
        n_local = 0
        for inst in instances:
            if id(inst.node) not in face_sets:
                face_sets[id(inst.node)] = n_local
                local.append(inst.mesh.positions)
                n_local += len(inst.mesh.positions)
        self._local0 = np.concatenate(local).astype(np.float64) if local else np.zeros((0, 3))
        self._local0_flat = self._local0.ravel()
        # instances: world vertex range <- local range, through a chain of transforms
        self._transforms: list[_Transform] = []
        index: dict[int, int] = {}
        self._instances = []
        at = 0
        for inst in instances:
            chain = []
            for t in inst.transforms:
                if id(t) not in index:
                    f = vrml.transform_fields(t, source)
                    index[id(t)] = len(self._transforms)
                    self._transforms.append(_Transform(t, f, vrml.transform_matrix(t, source), [], [], []))
                chain.append(index[id(t)])
            n = len(inst.mesh.positions)
            self._instances.append((at, at + n, face_sets[id(inst.node)], tuple(chain)))
            at += n
        # the tables: one sparse matrix (3 x local vertices, intervals) and interval bounds
        rows, cols, vals = [], [], []
        fap_of, lo, hi = [], [], []
        col = 0
        for t in self.tables:
            channel = t.fap - 1 if t.fap > 2 else self.high_channels[(t.fap, t.select)]
            unit = units[channel]
            for m in t.meshes:
                base = face_sets.get(id(m.node))
                if base is None:                    # a face set that is never drawn
                    continue
                b = np.asarray(m.borders, np.float64)
                nint = len(b) - 1
                lo_i, hi_i = b[:-1].copy(), b[1:].copy()
                lo_i[0], hi_i[-1] = -np.inf, np.inf
                fap_of += [channel] * nint
                lo.append(lo_i)
                hi.append(hi_i)
                v = (base + np.asarray(m.coord_index, np.int64))
                d = np.asarray(m.displacements, np.float64) * unit          # (V, nint, 3)
                r = (3 * v[:, None, None] + np.arange(3)[None, None, :])    # (V, 1, 3)
                c = col + np.arange(nint)[None, :, None]
                rr, cc = np.broadcast_arrays(r, c)
                rows.append(rr.ravel())
                cols.append(cc.ravel())
                vals.append(d.ravel())
                col += nint
            for d in t.transforms:
                k = index.get(id(d.node))
                if k is None:
                    continue
                tr = self._transforms[k]
                if d.field == "rotation":
                    axis = np.asarray(d.rotation[:3], np.float64)
                    norm = float(np.linalg.norm(axis))
                    if norm > 1e-12 and d.rotation[3] != 0:
                        tr.rotations.append((channel, axis / norm, float(d.rotation[3]) * unit))
                elif d.field == "translation":
                    tr.translations.append((channel, np.asarray(d.translation, np.float64) * unit))
                else:
                    tr.scales.append((channel, np.asarray(d.scale, np.float64) * unit))
        self._fap_of = np.asarray(fap_of, np.int64)
        self._lo = np.concatenate(lo) if lo else np.zeros(0)
        self._hi = np.concatenate(hi) if hi else np.zeros(0)
        self._matrix = sp.csr_matrix(
            (np.concatenate(vals) if vals else np.zeros(0),
             (np.concatenate(rows) if rows else np.zeros(0, np.int64),
              np.concatenate(cols) if cols else np.zeros(0, np.int64))),
            shape=(3 * n_local, col)) if n_local else sp.csr_matrix((0, col))
        self._matrix.eliminate_zeros()          # held intervals and unmoved axes cost nothing a frame
        self._animated = [k for k, t in enumerate(self._transforms) if t.rotations or t.translations or t.scales]
        for t in self._transforms:
            t.rotations.sort(key=lambda r: r[0])
        self.tabled = frozenset(t.fap for t in self.tables if t.fap > 2)
        reach_error(self.reach(), "its Face Animation Tables", source)

    def reach(self) -> float:
        """A bound on the largest coordinate magnitude any pose can have: FAP values within
        the rig's clamp (+-_VALUE_LIMIT FAP units), viseme and expression weights within
        0..63; every table interval at its largest share, every transform at its largest
        scale and translation (rotations keep lengths)."""
        with np.errstate(all="ignore"):
            high = self._fap_of >= tables.FAP_COUNT
            top = np.where(high, _HIGH_MAX, _VALUE_LIMIT)
            bottom = np.where(high, 0.0, -_VALUE_LIMIT)
            zero = np.clip(0.0, self._lo, self._hi)
            share = np.maximum(np.abs(np.clip(top, self._lo, self._hi) - zero),
                               np.abs(np.clip(bottom, self._lo, self._hi) - zero))
            comp = np.abs(self._local0_flat)
            if self._matrix.shape[1] and self._matrix.nnz:
                comp = comp + abs(self._matrix) @ share
            local = np.sqrt((comp.reshape(-1, 3) ** 2).sum(axis=1)) if len(comp) else np.zeros(0)
            # per transform: |M p| <= gain |p| + shift
            limits = np.full(self.n_channels, _VALUE_LIMIT)
            limits[tables.FAP_COUNT:] = _HIGH_MAX
            affine = []
            for t in self._transforms:
                if not (t.rotations or t.translations or t.scales):
                    m = t.matrix
                    affine.append((float(np.linalg.norm(m[:3, :3], 2)), float(np.linalg.norm(m[:3, 3]))))
                    continue
                f = t.fields
                s = np.abs(np.asarray(f["scale"], np.float64)) * (
                    1.0 + sum((np.abs(d) * limits[c] for c, d in t.scales), np.zeros(3)))
                move = float(np.linalg.norm(f["translation"])) + sum(
                    float(np.linalg.norm(d)) * limits[c] for c, d in t.translations)
                centre = float(np.linalg.norm(f["center"]))
                gain = float(s.max())
                affine.append((gain, move + centre + gain * centre))
            bound = 0.0
            for a, b, base, chain in self._instances:
                x = float(local[base:base + (b - a)].max(initial=0.0))
                for k in reversed(chain):          # the innermost transform first
                    g, sh = affine[k]
                    x = g * x + sh
                bound = max(bound, x)
        return bound if np.isfinite(bound) else float("inf")

    # ---------------------------------------------------------------- frames
    @property
    def n_stored(self) -> int:
        """Displacement components its tables store (the sparse matrix's entries)."""
        return int(self._matrix.nnz)

    @property
    def n_channels(self) -> int:
        return len(self._channel_units)

    def high_level_weights(self, viseme, expression) -> np.ndarray:
        """``(len(high_channels),)`` weights (0..63) of the tabled visemes and expressions
        for a frame's viseme fields (select1, select2, blend, ...) and expression fields
        (select1, intensity1, select2, intensity2, ...)."""
        out = np.zeros(len(self.high_channels))
        if viseme is not None:
            blend = float(np.clip(viseme[2], 0, _HIGH_MAX))
            for sel, w in ((int(viseme[0]), blend), (int(viseme[1]), _HIGH_MAX - blend)):
                ch = self.high_channels.get((1, sel))
                if ch is not None:
                    out[ch - tables.FAP_COUNT] += w
        if expression is not None:
            for sel, w in ((int(expression[0]), expression[1]), (int(expression[2]), expression[3])):
                ch = self.high_channels.get((2, sel))
                if ch is not None:
                    out[ch - tables.FAP_COUNT] += float(np.clip(w, 0, _HIGH_MAX))
        return out

    def clamp(self, values: np.ndarray) -> np.ndarray:
        v = np.nan_to_num(np.asarray(values, float), nan=0.0, posinf=0.0, neginf=0.0)
        return np.clip(v, -_VALUE_LIMIT, _VALUE_LIMIT)

    def pose(self, values: np.ndarray, high: np.ndarray | None = None) -> Pose:
        """Vertex positions (model units) for FAP ``values`` (68,) and tabled viseme /
        expression weights ``high`` (or ``values`` (68 + H,) holding both, as
        :func:`~..stream.high_level.resolve_for_rig` gives them)."""
        values = np.asarray(values, np.float64)
        if high is None and len(values) > tables.FAP_COUNT:
            high = values[tables.FAP_COUNT:]
        ch = np.zeros(self.n_channels)
        ch[:tables.FAP_COUNT] = self.clamp(values[:tables.FAP_COUNT])
        ch[:2] = 0.0
        if high is not None and len(self.high_channels):
            # (weights decoded for another face of the same participant may be shorter or longer)
            h = np.clip(np.nan_to_num(np.asarray(high, float)), 0, _HIGH_MAX)[:len(self.high_channels)]
            ch[tables.FAP_COUNT:tables.FAP_COUNT + len(h)] = h
        local = self._local0
        if self._matrix.shape[1]:
            c = table_coefficients(ch, self._fap_of, self._lo, self._hi)
            if np.any(c):
                local = self._matrix @ c
                local += self._local0_flat
                local = local.reshape(-1, 3)
        mats = [t.matrix for t in self._transforms]
        for k in self._animated:
            mats[k] = self._animated_matrix(self._transforms[k], ch)
        out = np.empty((self.head.n_vertices, 3), np.float32)
        for a, b, base, chain in self._instances:
            M = np.eye(4)
            for k in chain:
                M = M @ mats[k]
            p = local[base:base + (b - a)]
            if np.array_equal(M, _EYE4):
                out[a:b] = p
            else:
                # in float32, the output's precision (numpy's float64 (N, 3) x (3, 3) is slow);
                # an overflow is found by check_pose below
                with np.errstate(over="ignore", invalid="ignore"):
                    np.matmul(p.astype(np.float32), M[:3, :3].T.astype(np.float32), out=out[a:b])
                    out[a:b] += M[:3, 3].astype(np.float32)
        check_pose(out, self.source)
        return Pose(out)

    @staticmethod
    def _animated_matrix(t: _Transform, ch: np.ndarray) -> np.ndarray:
        f = t.fields
        R = vrml.rotation_matrix(f["rotation"])
        for channel, axis, per in t.rotations:
            if ch[channel]:
                R = R @ vrml.rotation_matrix((*axis, per * ch[channel]))
        trans = f["translation"].copy()
        for c, d in t.translations:
            trans += ch[c] * d
        if not t.scales and f["scaleOrientation"][3] == 0 and np.all(f["scale"] == 1):
            # T * C * R * -C, without the five 4x4 products (the common case: a turn, a shift)
            M = np.eye(4)
            M[:3, :3] = R
            M[:3, 3] = trans + f["center"] - R @ f["center"]
            return M
        scale = f["scale"] * (1.0 + sum((ch[c] * d for c, d in t.scales), np.zeros(3)))
        return vrml.compose_transform(trans, f["center"], f["rotation"], f["scaleOrientation"], scale,
                                      rotation_matrix=R)

    def feature_points(self, pose: Pose) -> dict[str, np.ndarray]:
        return self.head.feature_points.as_dict(pose.positions)


def substitute_model(fdp: FaceDefinition, generic: HeadModel) -> tuple[HeadModel, TableRig]:
    """The FDP's own face as a head and its table rig (no file is opened: the FDP's
    images were read with it)."""
    source = fdp.source
    instances = [i for i in vrml.face_set_instances(fdp.scene_nodes, source) if len(i.mesh.triangles)]
    if not instances:
        raise InputError("the FDP has Face Animation Tables but its faceSceneGraph draws no IndexedFaceSet", source)
    # world positions at neutral, triangles, appearance
    pos, tri, uv_corners, images, albedo = [], [], [], [], []
    at = 0
    for inst in instances:
        M = np.eye(4)
        for t in inst.transforms:
            M = M @ vrml.transform_matrix(t, source)
        p = inst.mesh.positions
        pos.append(p @ M[:3, :3].T + M[:3, 3])
        tri.append(inst.mesh.triangles + at)
        uv_corners.append(inst.mesh.corner_uv)
        images.append(inst.mesh.image if inst.mesh.corner_uv is not None else None)
        if inst.mesh.colors is not None:
            albedo.append(srgb_to_linear(inst.mesh.colors))
        else:
            col = srgb_to_linear(np.asarray(inst.color if inst.color is not None else DEFAULT_COLOR, np.float64))
            albedo.append(np.broadcast_to(col, (len(p), 3)))
        at += len(p)
    positions = np.concatenate(pos)
    triangles = np.concatenate(tri).astype(np.int32)
    if not np.all(np.isfinite(positions)):
        raise InputError("the face scene graph's vertices are not finite after its transforms", source)
    if float(np.abs(positions).max(initial=0.0)) > MAX_POSE_COORDINATE:
        far = int(np.argmax(np.abs(positions).max(axis=1)))
        raise InputError(f"the face scene graph's vertex {far} lies at {float(np.abs(positions[far]).max()):.3g} "
                         f"after its transforms, beyond {MAX_POSE_COORDINATE:g}: its coordinates are out of scale",
                         source)
    n = len(positions)
    albedo = np.concatenate(albedo).astype(np.float32)
    try:
        points, fapu = _feature_points(fdp, positions, generic)
    except DegenerateFit as exc:
        raise InputError(exc.message, source) from None
    labels = tables.feature_point_labels()
    fp_array = np.asarray([points[k] for k in labels])
    near = _nearest_vertices(positions, fp_array)
    fps = FeaturePointSet(labels, ["skin"] * len(labels), near[:, None], np.ones((len(labels), 1)),
                          fp_array - positions[near])
    eyes = np.asarray([points["3.5"], points["3.6"]], np.float64)
    irisd0 = fapu.IRISD0
    head = HeadModel(
        positions=positions.astype(np.float64), triangles=triangles,
        part_ranges={k: (0, n) if k == "skin" else (n, n) for k in PART_NAMES},
        material=np.full(n, MATERIALS["skin"], np.uint8), albedo=albedo, ao=np.ones(n, np.float32),
        lip=np.zeros(n, np.float32), lip_color=np.asarray(srgb_to_linear(np.array([0.62, 0.36, 0.36])), np.float32),
        lip_pairs=np.zeros((0, 2), np.int64), contours={}, eye_dir=np.zeros((n, 4), np.float32), eye_centres=eyes,
        eye_radius=float(irisd0), iris_radius=float(irisd0 / 2), pupil_radius=float(irisd0 / 6),
        feature_points=fps, units="the substitute model's own units", look=fdp.look)
    head._cache["fapu"] = fapu
    if any(img is not None for img in images):
        head.texture = _atlas(fdp, instances, uv_corners, images)
    rig = TableRig(head, instances, fdp.face_tables, fapu, source)
    rig.interpolation = fdp.fit
    return head, rig


def _nearest_vertices(positions: np.ndarray, points: np.ndarray) -> np.ndarray:
    from scipy.spatial import cKDTree

    return cKDTree(positions).query(points)[1].astype(np.int64)


def _feature_points(fdp: FaceDefinition, positions: np.ndarray, generic: HeadModel):
    """All 84 feature points in the scene's frame (the FDP's, the rest completed) and
    the FAPUs measured on them."""
    labels = tables.feature_point_labels()
    given = {labels.index(k): np.asarray(v, np.float64) for k, v in fdp.points.items()}
    g = np.asarray([generic.feature_point_positions()[k] for k in labels])
    idx = sorted(given)
    check_outlying_points([labels[i] for i in idx], np.asarray([given[i] for i in idx]).reshape(-1, 3), fdp.source)
    sim = fit_similarity(np.asarray([given[i] for i in idx]).reshape(-1, 3), g[idx], "the feature points")
    aligned = {i: sim.apply(given[i][None])[0] for i in idx}
    cyl = head_cylinder(generic.positions)
    done, _ = interpolate_missing(g, aligned, cyl.axis_xz, cyl.radius)
    back = sim.inverse().apply(done)
    for i in idx:
        back[i] = given[i]
    points = dict(zip(labels, back))
    fapu = fapu_from_feature_points(points, source=fdp.source)
    for name, v in fapu.reference().items():
        if not (np.isfinite(v) and v > 0):
            raise InputError(f"the substitute model's FAPU {name} measures {v:g}: check its feature points",
                             fdp.source)
    return points, fapu


def _atlas(fdp: FaceDefinition, instances, uv_corners, images) -> HeadTexture:
    """One atlas of the face sets' images side by side (an 8x8 patch of each untextured
    face set's colour after them), render vertices split where texture coordinates
    differ."""
    urls = [u for u in dict.fromkeys(i for i in images if i is not None)]
    pics = []
    for u in urls:
        img = fdp.scene_images.get(u)
        if img is None:
            raise InputError(f"the ImageTexture {u!r} of the substitute model has not been read", fdp.source)
        pics.append(np.asarray(img, np.uint8))
    h = max(p.shape[0] for p in pics)
    swatch = 8
    flat = [k for k, img in enumerate(images) if img is None]
    width = sum(p.shape[1] for p in pics) + (swatch * len(flat))
    atlas = np.zeros((h, width, 3), np.uint8)
    boxes = {}
    x = 0
    for u, p in zip(urls, pics):
        atlas[:p.shape[0], x:x + p.shape[1]] = p
        boxes[u] = (x / width, 0.0, (x + p.shape[1]) / width, p.shape[0] / h)
        x += p.shape[1]
    for k in flat:
        col = instances[k].color if instances[k].color is not None else DEFAULT_COLOR
        atlas[:swatch, x:x + swatch] = np.clip(np.round(np.asarray(col) * 255), 0, 255).astype(np.uint8)
        boxes[("flat", k)] = ((x + swatch / 2) / width, (swatch / 2) / h)
        x += swatch
    corner_v, corner_uv = [], []
    at = 0
    for k, inst in enumerate(instances):
        t = inst.mesh.triangles + at
        if images[k] is None:
            u, v = boxes[("flat", k)]
            uv = np.broadcast_to(np.array([u, v]), (len(t), 3, 2))
        else:
            u0, v0, u1, v1 = boxes[images[k]]
            c = np.asarray(uv_corners[k], np.float64)
            # VRML texture coordinates: (0, 0) bottom-left, repeating; the atlas: top-left
            s = np.clip(c[..., 0], 0.0, 1.0)
            tt = np.clip(1.0 - c[..., 1], 0.0, 1.0)
            uv = np.stack([u0 + s * (u1 - u0), v0 + tt * (v1 - v0)], axis=-1)
        corner_v.append(t.reshape(-1))
        corner_uv.append(np.asarray(uv).reshape(-1, 2))
        at += len(inst.mesh.positions)
    cv = np.concatenate(corner_v)
    cuv = np.concatenate(corner_uv).astype(np.float32)
    key = np.c_[cv.astype(np.float64), np.round(cuv.astype(np.float64) * 2**20)]
    uniq, inverse = np.unique(key, axis=0, return_inverse=True)
    inverse = np.asarray(inverse).ravel()
    vertex = uniq[:, 0].astype(np.int64)
    uv_r = np.zeros((len(uniq), 2), np.float32)
    uv_r[inverse] = cuv
    return HeadTexture(atlas=atlas, vertex=vertex, uv=uv_r, triangles=inverse.reshape(-1, 3).astype(np.int32),
                       eye_rect=(0.0, 0.0, 0.0, 0.0), eye_theta_max=0.5, eye_iris_angle=0.3, eye_pupil_angle=0.1,
                       iris_color=np.array([0.16, 0.22, 0.30], np.float32),
                       skin_color=np.asarray(srgb_to_linear(np.asarray(DEFAULT_COLOR)), np.float32),
                       source=", ".join(urls), notes=("substitute model",))

