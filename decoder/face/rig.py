"""FAP animation: a head x a FAP frame -> a pose (vertex positions, pupil sizes).

:class:`FaceRig` holds the deformation data of one head, computed once; :meth:`pose`
evaluates one frame with a few vectorised numpy operations (no per-vertex Python loop).
Units: FAP values are in FAP units; ``value * FAPU`` is model units (translations) or
``value * 1e-5`` radians (AU, rotations).

How each FAP group moves the head (ISO/IEC 14496-2 semantics, with the choices this
project made where the standard is silent; see ``docs/animation.md``):

* **Skin FAPs** (lips 4-13, 16-18, 51-60, brows 31-38, cheeks 39-42, nose 61-64, ears
  65-68): each moves its feature point by exactly ``value * FAPU`` along the FAP's
  positive direction; the skin around it follows a biharmonic field on the mesh that is
  1 at that point and 0 at every other FAP-driven point, every fixed feature point and
  far away (:mod:`.fap_fields`).  Upper and lower lips are separate surfaces, so they
  move independently.
* **Jaw** (3 open_jaw, 14 thrust_jaw, 15 shift_jaw): the mandible turns about the jaw
  joint and translates so that 2.1 moves by exactly ``value * FAPU``; the lower teeth
  and the tongue follow rigidly, the skin by weights (1 on the chin, 0 on the lips and
  the upper face).  As the standard says open_jaw "does not affect mouth opening": the
  lip contours are placed by the lip FAPs alone, relative to the neutral face, so an
  open jaw with no lip FAPs keeps the lips together and stretches the skin between lip
  and chin; real streams send the lower-lip FAPs with it (e.g. open_jaw 315 with
  raise_b_midlip -368 in Xface's files).
* **Eyelids** (19-22): the lids turn about the eyeball's horizontal axis, so they slide
  over the eyeball and the cornea and never cut into it; the vertical displacement of
  3.1-3.4 is ``value * IRISD``, tapering to zero at the eye corners so that the lids
  close along the whole slit when the two displacements add up to IRISD0.
* **Eyeballs** (23-28) turn rigidly about their centres (yaw about +y, positive = the
  face's left; pitch about +x, positive = down) and move in depth; **pupils** (29-30)
  change diameter by ``value * IRISD``.
* **Tongue** (43-47): biharmonic fields on the tongue for the tip (6.1) and body (6.2);
  tongue_roll turns the borders 6.3/6.4 up about the tongue's long axis.
* **Head** (48-50): pitch (+x, positive = down), yaw (+y, positive = left) and roll (+z,
  positive = right), composed as ``R = yaw @ pitch @ roll``, about 7.1.  Everything
  turns with the head except the lower neck, which blends smoothly to the fixed neck cut.

Values outside the default FAP ranges are clamped, unidirectional FAPs (3, 14, 41, 42,
47) ignore negative values, and the eyelids cannot close past each other: the mesh stays
finite and sane for any input.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..limits import MAX_POSE_COORDINATE
from . import tables
from .fap_fields import BiharmonicSystem, geodesic_distance
from .head import MATERIALS, HeadModel, load_generic_head
from .mesh import edges_of

__all__ = ["FaceRig", "Pose", "generic_rig", "fap_vector", "check_pose", "reach_error", "JAW_FAPS", "EYELID_FAPS",
           "MAX_POSE_COORDINATE"]

#: the largest magnitude a vertex coordinate of a pose may reach (model units), for every
#: head and every rig (also a substitute model's).  A million times the largest
#: (``limits.MAX_POSE_COORDINATE``) a rig whose largest reachable displacement (FAP
#: values within the rig's clamps) goes beyond it is refused when it is built; a pose
#: beyond it is never returned.

JAW_FAPS = (3, 14, 15)
EYELID_FAPS = (19, 20, 21, 22)
EYEBALL_FAPS = (23, 24, 25, 26, 27, 28, 29, 30)
TONGUE_FAPS = (43, 44, 45, 46, 47)
HEAD_FAPS = (48, 49, 50)
#: Non-FAP feature points that ride on a FAP-driven region instead of staying fixed:
#: the high points of Cupid's bow follow the upper outer lip.
COUPLED_FREE_POINTS = ("8.9", "8.10")

#: push_t_lip / push_b_lip move the whole middle of their lip forward, inner and outer
#: contours (the lip protrudes as a body), not the inner point alone: weights per handle.
LIP_PUSH = {17: {"2.2": 1.0, "8.1": 1.0, "2.6": 0.7, "2.7": 0.7, "8.5": 0.7, "8.6": 0.7},
            16: {"2.3": 1.0, "8.2": 1.0, "2.8": 0.7, "2.9": 0.7, "8.7": 0.7, "8.8": 0.7}}
#: a lip corner stretched in or out carries the lip midpoints of its side half way, so
#: a narrowed mouth rounds instead of boxing in (the midpoints have no horizontal FAP)
LIP_STRETCH = {6: {"2.4": 1.0, "2.6": 0.5, "2.8": 0.5}, 7: {"2.5": 1.0, "2.7": 0.5, "2.9": 0.5},
               53: {"8.3": 1.0, "8.5": 0.5, "8.7": 0.5}, 54: {"8.4": 1.0, "8.6": 0.5, "8.8": 0.5}}
LIP_SPREAD = {**LIP_PUSH, **LIP_STRETCH}
FAR_RADIUS = 0.30          # model units: skin further than this from every handle stays put
LID_REACH = 1.25           # lid weights reach this multiple of the margin-to-outer-lid distance
LID_OVERLAP = 1.04         # closing lids may overlap by 4 % of IRISD0 so that no sclera shows between them


def _smoothstep(e0, e1, x):
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def fap_vector(values: dict[int | str, float] | None = None) -> np.ndarray:
    """A length-68 float array of FAP values (index k-1 is FAP k) from a dict keyed by
    FAP number or name."""
    out = np.zeros(tables.FAP_COUNT)
    for key, v in (values or {}).items():
        out[tables.fap(key).number - 1] = v
    return out


def check_pose(positions: np.ndarray, source: str) -> None:
    """An :class:`InputError` naming ``source`` unless every coordinate of ``positions`` is
    finite and within :data:`MAX_POSE_COORDINATE` (a pose is never returned otherwise)."""
    p = np.asarray(positions)
    if p.size and not float(np.abs(p).max()) <= MAX_POSE_COORDINATE:    # (NaN fails too)
        bad = np.flatnonzero(~(np.abs(p).reshape(len(p), -1).max(axis=1) <= MAX_POSE_COORDINATE))
        raise InputError(f"this frame moves {len(bad):,} vertices (the first: {int(bad[0])}) beyond "
                         f"{MAX_POSE_COORDINATE:g} model units or to a value that is not finite: the face's "
                         "coordinates or animation are out of scale", source)


def reach_error(bound: float, what: str, source: str) -> None:
    """An :class:`InputError` naming ``source`` unless ``bound`` (the largest coordinate a
    rig can reach) is finite and within :data:`MAX_POSE_COORDINATE`."""
    if not (np.isfinite(bound) and bound <= MAX_POSE_COORDINATE):
        raise InputError(f"{what} can move a vertex as far as {bound:.3g} model units from the origin, beyond "
                         f"{MAX_POSE_COORDINATE:g}: its coordinates or animation are out of scale", source)


@dataclass
class Pose:
    """One animated frame: what the renderer draws."""

    positions: np.ndarray                 # (N, 3) float32, model units
    pupil_scale: tuple[float, float] = (1.0, 1.0)   # pupil radius / neutral, left and right


def _axis_rotation(axis: str, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _rotvec_batch(points, pivot, axis, angles):
    """Rotate each point about ``pivot`` and the unit ``axis`` by its own angle."""
    p = points - pivot
    c, s = np.cos(angles)[:, None], np.sin(angles)[:, None]
    k = axis[None, :]
    return pivot + p * c + np.cross(k, p) * s + k * (p @ axis)[:, None] * (1 - c)


class FaceRig:
    """Deformation data of one head, built once (a fraction of a second for the
    generic head); :meth:`pose` turns a FAP frame into vertex positions."""

    #: the FDP's Face Interpolation Table (``fdp.fat.InterpolationTable``), which replaces
    #: the built-in FAP interpolation rules for streams played on this face
    interpolation = None

    def __init__(self, head: HeadModel, template: "FaceRig | None" = None, source: str = "the head"):
        """``template``: a rig of a head with the same mesh (the generic head's, for a
        personalised head).  Its fields are unitless weights per vertex and carry over
        unchanged: only the geometric parts (pivots, lids, neck) are measured again.
        ``source`` names the head in errors (its FDP): a head that the FAPs, within their
        ranges, could move beyond :data:`MAX_POSE_COORDINATE` is refused here."""
        self.head = head
        self.source = source
        if not np.all(np.isfinite(head.positions)) or \
                float(np.abs(head.positions).max(initial=0.0)) > MAX_POSE_COORDINATE:
            reach_error(float(np.abs(np.nan_to_num(head.positions, nan=np.inf)).max(initial=0.0)),
                        "the head (neutral)", source)
        self.fapu = head.fapu
        p = head.positions
        n = head.n_vertices
        fp = head.feature_point_positions()
        self._fp0 = fp
        fps = head.feature_points
        skin_lo, skin_hi = head.part_ranges["skin"]
        self.skin = slice(skin_lo, skin_hi)
        ns = skin_hi - skin_lo
        skin_tri = head.part_triangles("skin") - skin_lo
        # the edge graph depends on topology only: a personalised head shares its template's
        self._skin_edges = template._skin_edges if template is not None else edges_of(skin_tri)
        skin_edges = self._skin_edges
        ps = p[self.skin]
        self._units = np.array([self.fapu.unit(f.fapu) if f.fapu else 0.0 for f in tables.faps()])
        lo_q = np.array([f.intra_range[0] if f.intra_range else 0 for f in tables.faps()], float)
        hi_q = np.array([f.intra_range[1] if f.intra_range else 0 for f in tables.faps()], float)
        uni = np.array([f.unidirectional for f in tables.faps()])
        lo_q[uni] = 0.0
        self._lo, self._hi = lo_q, hi_q

        def fp_vertices(label):
            i = fps.index(label)
            v = fps.vertices[i][fps.weights[i] != 0]
            return v - skin_lo

        # ---- skin handle fields ------------------------------------------------------
        if template is not None:
            for name in ("handles", "_phi", "_field_rows", "_skin_fields", "_skin_fap_index"):
                setattr(self, name, getattr(template, name))
        else:
            special = set(JAW_FAPS + EYELID_FAPS + EYEBALL_FAPS + TONGUE_FAPS + HEAD_FAPS)
            skin_faps = [f for f in tables.faps()[2:] if f.number not in special]
            handles = sorted({f.feature_points[0] for f in skin_faps}, key=tables.feature_point_labels().index)
            self.handles = tuple(handles)
            anchors = [lab for lab, part in zip(fps.labels, fps.parts)
                       if part == "skin" and lab not in handles and lab not in COUPLED_FREE_POINTS]
            handle_vertices = {h: fp_vertices(h) for h in handles}
            fixed = [fp_vertices(a) for a in anchors]
            for key in ("lid_upper_l", "lid_lower_l", "lid_upper_r", "lid_lower_r"):
                fixed.append(head.contours[key] - skin_lo)
            fixed.append(np.flatnonzero(head.material[self.skin] == MATERIALS["socket"]))
            dist = geodesic_distance(ps, skin_tri, ns, edges=skin_edges, sources=np.concatenate(list(handle_vertices.values())),
                                     limit=FAR_RADIUS * 1.01)
            fixed.append(np.flatnonzero(~(dist < FAR_RADIUS)))
            fixed = np.unique(np.concatenate(fixed))
            # The lips are solved separately from each other: a handle of one lip sees the
            # whole contour of the other lip as fixed, so that no ripple of a smooth field
            # crosses over at the corners (the corners themselves move both lips).
            contour = {k: head.contours[k] - skin_lo for k in head.contours}
            upper = np.r_[contour["lip_inner_upper"][1:-1], contour["lip_outer_upper"][1:-1]]
            lower = np.r_[contour["lip_inner_lower"][1:-1], contour["lip_outer_lower"][1:-1]]
            classes = {"upper lip": ({"2.2", "2.6", "2.7", "8.1", "8.5", "8.6"}, lower),
                       "lower lip": ({"2.3", "2.8", "2.9", "8.2", "8.7", "8.8"}, upper)}
            in_class = set().union(*(c[0] for c in classes.values()))
            classes["rest"] = ({h for h in handles if h not in in_class}, np.zeros(0, np.int64))
            phi = np.zeros((ns, len(handles)))
            for members, extra in classes.values():
                cols = [k for k, h in enumerate(handles) if h in members]
                known_vals: dict[int, np.ndarray] = {}
                for k, h in enumerate(handles):
                    for v in handle_vertices[h]:
                        row = np.zeros(len(cols))
                        if k in cols:
                            row[cols.index(k)] = 1.0
                        if int(v) in known_vals and not np.array_equal(known_vals[int(v)], row):
                            raise ValueError(f"feature points share vertex {v}")
                        known_vals[int(v)] = row
                zero = np.zeros(len(cols))
                for v in np.r_[fixed, extra]:
                    known_vals.setdefault(int(v), zero)
                known = np.fromiter(known_vals.keys(), np.int64)
                solved = BiharmonicSystem.build(ps, skin_tri, ns, known).solve(
                    np.stack([known_vals[int(v)] for v in known]))
                phi[:, cols] = solved
            self._phi = phi
            # per-FAP displacement field per model unit: (ns*3, K)
            cols, numbers = [], []
            hindex = {h: k for k, h in enumerate(handles)}
            for f in skin_faps:
                d = np.asarray(f.direction_vector, float)
                spread = LIP_SPREAD.get(f.number, {f.feature_points[0]: 1.0})
                weight = sum(w * phi[:, hindex[h]] for h, w in spread.items())
                cols.append((weight[:, None] * d[None, :]).ravel())
                numbers.append(f.number)
            fields = np.stack(cols, axis=1).reshape(ns, 3, -1)
            rows = np.flatnonzero(np.abs(fields).max(axis=(1, 2)) > 1e-7)      # vertices that can move
            self._field_rows = rows + skin_lo
            self._skin_fields = np.ascontiguousarray(fields[rows].reshape(len(rows) * 3, -1), np.float32)
            self._skin_fap_index = np.asarray(numbers) - 1

        # ---- jaw ----------------------------------------------------------------------
        canal = (fp["10.9"] + fp["10.7"]) / 2
        self.jaw_pivot = np.array([0.0, canal[1] - 0.12, canal[2] + 0.12])
        self._chin = fp["2.1"]
        one = [fp_vertices(k) for k in ("2.1", "2.10", "2.11", "2.12")]
        mouth = head.material[self.skin] == MATERIALS["mouth"]
        occlusal = (fp["9.10"][1] + fp["9.11"][1]) / 2
        one.append(np.flatnonzero(mouth & (ps[:, 1] < occlusal - 0.04)))
        zeros = [np.flatnonzero(mouth & (ps[:, 1] > occlusal + 0.02))]
        for key in ("lip_inner_upper", "lip_inner_lower", "lip_outer_upper", "lip_outer_lower"):
            zeros.append(head.contours[key] - skin_lo)
        for lab in fps.labels:
            g = tables.feature_point(lab).group
            if fps.parts[fps.index(lab)] == "skin" and g in (3, 4, 5, 9, 10, 11):
                zeros.append(fp_vertices(lab))
        zeros.append(np.flatnonzero(ps[:, 1] < 6.0))          # the lower neck
        dist_chin = geodesic_distance(ps, skin_tri, ns, edges=skin_edges, sources=fp_vertices("2.1"), limit=0.9)
        zeros.append(np.flatnonzero(~(dist_chin < 0.85)))
        jaw_known = {}
        for vs in zeros:
            for v in vs:
                jaw_known[int(v)] = 0.0
        for vs in one:
            for v in vs:
                jaw_known[int(v)] = 1.0
        if template is not None:
            self.jaw_weight = template.jaw_weight
        else:
            keys = np.fromiter(jaw_known.keys(), np.int64)
            jw = BiharmonicSystem.build(ps, skin_tri, ns, keys).solve(np.array([jaw_known[int(k)] for k in keys]))
            self.jaw_weight = np.clip(jw[:, 0], 0.0, 1.0)
        active = np.flatnonzero(self.jaw_weight > 1e-4)
        self._jaw_active_global = active + skin_lo
        self._jaw_w_active = self.jaw_weight[active, None].astype(np.float32)
        self._teeth_lower = head.part("teeth_lower")

        # ---- eyelids -----------------------------------------------------------------
        self._lids = [self._build_lid(side, part, ps, skin_tri, ns, skin_lo, fp)
                      for side, part in (("l", 0), ("r", 1))]
        self._pack_lids()

        # ---- eyeballs ------------------------------------------------------------------
        self._eyes = [head.part("eye_l"), head.part("eye_r")]
        self._eye_centres = np.asarray(head.eye_centres, float)

        # ---- tongue ----------------------------------------------------------------------
        t_lo, t_hi = head.part_ranges["tongue"]
        self.tongue = slice(t_lo, t_hi)
        pt = p[self.tongue]
        nt = t_hi - t_lo
        ttri = head.part_triangles("tongue") - t_lo
        zmin, zmax = pt[:, 2].min(), pt[:, 2].max()
        root = np.flatnonzero(pt[:, 2] < zmin + 0.2 * (zmax - zmin))
        tip = fps.vertices[fps.index("6.1")][fps.weights[fps.index("6.1")] != 0] - t_lo
        body = fps.vertices[fps.index("6.2")][fps.weights[fps.index("6.2")] != 0] - t_lo
        tk = {int(v): (0.0, 0.0) for v in root}
        for v in tip:
            tk[int(v)] = (1.0, 0.0)
        for v in body:
            tk[int(v)] = (0.0, 1.0)
        if template is not None:
            self._tongue_fields = template._tongue_fields
        else:
            tkeys = np.fromiter(tk.keys(), np.int64)
            tphi = BiharmonicSystem.build(pt, ttri, nt, tkeys).solve(np.array([tk[int(k)] for k in tkeys]))
            tcols = []
            for num, which in ((43, 0), (44, 0), (45, 0), (46, 1)):
                d = np.asarray(tables.fap(num).direction_vector, float)
                tcols.append((tphi[:, which, None] * d[None, :]).ravel())
            self._tongue_fields = np.stack(tcols, axis=1)
        self._tongue_fap_index = np.array([42, 43, 44, 45])
        b = fp["6.3"]
        self._roll_axis_point = np.array([0.0, b[1], 0.0])
        border = fps.vertices[fps.index("6.3")][fps.weights[fps.index("6.3")] != 0] - t_lo
        xr = np.clip(pt[:, 0] / np.abs(pt[border, 0]).min(), -1.0, 1.0)   # exactly 1 on 6.3 / 6.4
        along = _smoothstep(zmin + 0.15 * (zmax - zmin), b[2], pt[:, 2])
        self._roll_weight = xr * along            # signed: left half turns +, right half -

        # ---- head and neck ---------------------------------------------------------------
        self.head_pivot = fp["7.1"]
        w = np.ones(n)
        w[self.skin] = np.maximum(_smoothstep(5.95, 6.5, ps[:, 1]), _smoothstep(0.9, 1.3, ps[:, 2]))
        self.neck_weight = w
        self._neck_partial = np.flatnonzero(w < 1.0 - 1e-6)
        self._neutral32 = np.ascontiguousarray(p, np.float32)
        reach_error(self.reach(), "the FAPs on this head", source)

    def reach(self) -> float:
        """A bound on the largest coordinate magnitude any pose of this rig can have (FAP
        values clamped to their ranges): the neutral head, plus every field's largest
        displacement, plus what the rotations about their pivots and the translations can
        add."""
        with np.errstate(all="ignore"):
            vmax = np.maximum(np.abs(self._lo), np.abs(self._hi)) * np.abs(self._units)
            bound = float(np.abs(self.head.positions).max(initial=0.0))
            if self._skin_fields.size:
                bound += float((np.abs(self._skin_fields).astype(np.float64) @ vmax[self._skin_fap_index]).max())
            if self._tongue_fields.size:
                bound += float((np.abs(self._tongue_fields) @ vmax[self._tongue_fap_index]).max())
            jaw = vmax[list(np.asarray(JAW_FAPS) - 1)].sum()
            bound += 2 * float(np.linalg.norm(self._chin - self.jaw_pivot)) + float(jaw)
            thrust = float(vmax[[26, 27]].max())
            eyes = float(np.abs(self._eye_centres).max(initial=0.0)) * np.sqrt(3)
            # each rotation about a pivot c moves a point by at most 2 |c| further out
            for c in (self.jaw_pivot, self.head_pivot, self._roll_axis_point):
                bound += 2 * float(np.linalg.norm(c))
            bound += 2 * 2 * eyes + thrust + 2 * float(self.head.eye_radius)      # eyeballs and lids
        return bound if np.isfinite(bound) else float("inf")

    # ------------------------------------------------------------------ eyelid building
    def _build_lid(self, side, k, ps, skin_tri, ns, skin_lo, fp):
        head = self.head
        up = head.contours[f"lid_upper_{side}"] - skin_lo
        lo = head.contours[f"lid_lower_{side}"] - skin_lo
        c = head.eye_centres[k]
        upper_fp, lower_fp, up_outer, lo_outer = (("3.1", "3.3", "3.13", "3.9") if side == "l"
                                                  else ("3.2", "3.4", "3.14", "3.10"))
        skin_edges = self._skin_edges
        d_up = geodesic_distance(ps, skin_tri, ns, edges=skin_edges, sources=up)
        d_lo = geodesic_distance(ps, skin_tri, ns, edges=skin_edges, sources=lo)
        reach_u = LID_REACH * abs(fp[up_outer][1] - fp[upper_fp][1])
        reach_l = LID_REACH * abs(fp[lower_fp][1] - fp[lo_outer][1])
        corners_x = np.sort([ps[up[0], 0], ps[up[-1], 0]])
        xs_u = ps[up, 0]
        xs_l = ps[lo, 0]
        ou, ol = np.argsort(xs_u), np.argsort(xs_l)

        def opening(x):
            yu = np.interp(x, xs_u[ou], ps[up, 1][ou])
            yl = np.interp(x, xs_l[ol], ps[lo, 1][ol])
            inside = (x > corners_x[0]) & (x < corners_x[1])
            return np.where(inside, np.maximum(yu - yl, 0.0), 0.0)

        irisd0 = fp[upper_fp][1] - fp[lower_fp][1]
        out = {}
        for which, d_own, d_other, reach in (("upper", d_up, d_lo, reach_u), ("lower", d_lo, d_up, reach_l)):
            # ties (the corners) go to the upper lid: a vertex follows one lid only, so the
            # two lids' motions add (as a Face Animation Table written from this rig adds them)
            nearer = (d_own <= d_other) if which == "upper" else (d_own < d_other)
            region = np.flatnonzero(nearer & (d_own < reach))
            # lid skin only: the own side of the eye (above / below the opening)
            w = 1.0 - _smoothstep(0.0, reach, d_own[region])
            s = opening(ps[region, 0]) / irisd0
            keep = (w * s) > 1e-4
            region, w, s = region[keep], w[keep], s[keep]
            rel = ps[region] - c
            out[which] = dict(vertices=region + skin_lo, scale=w * s,
                              outside=np.linalg.norm(rel, axis=1) >= head.eye_radius)
        out["centre"] = c
        out["irisd0"] = irisd0
        return out

    # ------------------------------------------------------------------ evaluation
    def clamp(self, values: np.ndarray) -> np.ndarray:
        """FAP values clamped to the default ranges; negative unidirectional ones -> 0."""
        v = np.nan_to_num(np.asarray(values, float), nan=0.0, posinf=0.0, neginf=0.0)
        v = np.clip(v, self._lo, self._hi)
        v[:2] = values[:2] if np.all(np.isfinite(values[:2])) else 0.0
        return v

    def pose(self, values: np.ndarray) -> Pose:
        """Vertex positions for FAP ``values`` (length 68, FAP units; entries 0 and 1,
        the high-level FAPs, are ignored here, as is anything after the 68th: another
        face's viseme / expression weights)."""
        v = self.clamp(np.asarray(values, float)[:tables.FAP_COUNT])
        a = v * self._units                      # model units or radians
        head = self.head
        pos = self._neutral32.copy()
        # 1. skin fields
        ks = self._skin_fap_index
        if np.any(a[ks]):
            pos[self._field_rows] += (self._skin_fields @ a[ks].astype(np.float32)).reshape(-1, 3)
        # 2. eyelids
        lids = a[[18, 20, 19, 21]]
        if np.any(lids):
            self._move_lids(pos, lids)
        # 3. tongue (local), then the jaw carries tongue, lower teeth and chin
        if np.any(a[self._tongue_fap_index]):
            pos[self.tongue] += (self._tongue_fields @ a[self._tongue_fap_index]).reshape(-1, 3)
        if a[46] > 0:
            pt = pos[self.tongue]
            pos[self.tongue] = _rotvec_batch(pt, self._roll_axis_point,
                                             np.array([0.0, 0.0, 1.0]), a[46] * self._roll_weight)
        if a[2] or a[13] or a[14]:
            R, t = self.jaw_transform(a[2], a[13], a[14])
            J = self.jaw_pivot
            R32, off = R.T.astype(np.float32), (J - J @ R.T + t).astype(np.float32)
            for part in (self._teeth_lower, self.tongue):
                pos[part] = pos[part] @ R32 + off
            idx = self._jaw_active_global
            q = pos[idx]
            pos[idx] = q + self._jaw_w_active * (q @ R32 + off - q)
        # 4. eyeballs
        for k, (sl, yaw_i, pitch_i, thrust_i) in enumerate(zip(self._eyes, (22, 23), (24, 25), (26, 27))):
            if a[yaw_i] or a[pitch_i] or a[thrust_i]:
                R = _axis_rotation("y", a[yaw_i]) @ _axis_rotation("x", a[pitch_i])
                c = self._eye_centres[k]
                pos[sl] = ((pos[sl] - c) @ R.T + c + (0.0, 0.0, a[thrust_i])).astype(np.float32)
        # 5. head
        if a[47] or a[48] or a[49]:
            R = self.head_rotation(a[47], a[48], a[49])
            c = self.head_pivot.astype(np.float32)
            part = self._neck_partial
            before = pos[part]
            pos -= c
            pos = pos @ R.T.astype(np.float32)
            pos += c
            if len(part):
                angle, axis = _rotation_angle_axis(R)
                pos[part] = _rotvec_batch(before, c, axis, angle * self.neck_weight[part])
        irisd = self.fapu.IRISD
        pupil0 = head.pupil_radius * 2
        scales = tuple(float(np.clip(np.nan_to_num((pupil0 + v[k] * irisd) / pupil0, nan=1.0), 0.1, 2.8))
                       for k in (28, 29))
        check_pose(pos, self.source)
        return Pose(pos, scales)

    def jaw_transform(self, open_m: float, thrust_m: float, shift_m: float):
        """Rotation and translation of the mandible (model units in): 2.1 moves by
        exactly (-shift, -open, +thrust)."""
        J = self.jaw_pivot
        r = self._chin - J
        angle = open_m / np.hypot(r[1], r[2])
        R = _axis_rotation("x", angle)
        swung = R @ r + J
        target = self._chin + np.array([-shift_m, -open_m, thrust_m])
        return R, target - swung

    @staticmethod
    def head_rotation(pitch: float, yaw: float, roll: float) -> np.ndarray:
        """``R = yaw @ pitch @ roll`` (radians): pitch about +x (positive nods down), yaw
        about +y (positive turns to the face's left), roll about +z (positive tilts to the
        face's right)."""
        return _axis_rotation("y", yaw) @ _axis_rotation("x", pitch) @ _axis_rotation("z", roll)

    def _pack_lids(self):
        """All four lid regions as one batch: vertex, scale, which of the 4 lid amounts
        (upper l, lower l, upper r, lower r) and which eye centre applies."""
        vs, sc, which, eye, out = [], [], [], [], []
        for k, lid in enumerate(self._lids):
            for j, name in enumerate(("upper", "lower")):
                d = lid[name]
                vs.append(d["vertices"])
                sc.append(d["scale"] * (-1.0 if name == "upper" else 1.0))
                which.append(np.full(len(d["vertices"]), 2 * k + j))
                eye.append(np.full(len(d["vertices"]), k))
                out.append(d["outside"])
        self._lid_v = np.concatenate(vs)
        self._lid_scale = np.concatenate(sc)
        self._lid_which = np.concatenate(which)
        self._lid_centre = np.asarray([lid["centre"] for lid in self._lids])[np.concatenate(eye)]
        self._lid_outside = np.concatenate(out)
        self._lid_irisd0 = np.asarray([lid["irisd0"] for lid in self._lids])
        q0 = self.head.positions[self._lid_v] - self._lid_centre
        r0 = np.linalg.norm(q0, axis=1)
        self._lid_need0 = self._cornea_bulge(q0[:, 2] / r0)

    def _move_lids(self, pos, amounts):
        """``amounts``: closing of (upper l, lower l, upper r, lower r), model units."""
        amounts = np.asarray(amounts, float).copy()
        for k in range(2):                       # the lids meet (with a slight overlap
            total = amounts[2 * k] + amounts[2 * k + 1]     # that hides the seam), no further
            limit = self._lid_irisd0[k] * LID_OVERLAP
            if total > limit:
                amounts[2 * k:2 * k + 2] *= limit / total
        moving = amounts[self._lid_which] != 0
        idx = self._lid_v[moving]
        c = self._lid_centre[moving]
        q = pos[idx] - c
        rho = np.hypot(q[:, 1], q[:, 2])
        target_y = q[:, 1] + amounts[self._lid_which[moving]] * self._lid_scale[moving]
        phi = np.arcsin(np.clip(target_y / np.maximum(rho, 1e-9), -1.0, 1.0))
        new = np.c_[q[:, 0], rho * np.sin(phi), rho * np.cos(phi)]
        # keep the lid off the eyeball: where the lid passes over the cornea bulge it is
        # lifted by as much as the bulge rises above the height under its rest position
        r = np.linalg.norm(new, axis=1)
        lift = self._cornea_bulge(new[:, 2] / np.maximum(r, 1e-9)) - self._lid_need0[moving]
        grow = np.where(self._lid_outside[moving] & (lift > 0), (r + lift) / np.maximum(r, 1e-9), 1.0)
        pos[idx] = new * grow[:, None] + c

    def _cornea_bulge(self, cos_gaze):
        return self.head.eye_surface_radius(cos_gaze) - self.head.eye_radius

    def feature_points(self, pose: Pose) -> dict[str, np.ndarray]:
        """Feature points on a pose (7.1 stays the head's pivot)."""
        fps = self.head.feature_points.as_dict(pose.positions)
        return fps


def _rotation_angle_axis(R: np.ndarray) -> tuple[float, np.ndarray]:
    angle = float(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)))
    if angle < 1e-12:
        return 0.0, np.array([0.0, 0.0, 1.0])
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / (2 * np.sin(angle))
    return angle, axis / np.linalg.norm(axis)


@functools.cache
def generic_rig() -> FaceRig:
    """The rig of the generic head (built on first use, then shared)."""
    return FaceRig(load_generic_head())
