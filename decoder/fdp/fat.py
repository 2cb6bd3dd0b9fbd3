"""Face Animation Tables and the Face Interpolation Table, read into plain data.

A sender that supplies its own face (a *substitute model*: any meshes in the FDP's
``faceSceneGraph``) says how each FAP moves it with ``FaceDefTables`` nodes in the FDP
(ISO/IEC 14496-1 BIFS)::

    FaceDefTables {
      fapID 3                       # the FAP (1: a viseme, 2: an expression)
      highLevelSelect 0             # with fapID 1 / 2: the viseme / expression number
      faceDefMesh [ FaceDefMesh {
        faceSceneGraphNode USE Skin         # an IndexedFaceSet of faceSceneGraph
        intervalBorders [ -1000 0 500 1000 ]  # FAP values, increasing, one of them 0
        coordIndex [ 50 51 ]                # vertices of that face set
        displacements [ 1 0 0, 0.9 0 0, 1.5 0 4,  0.8 0 0, 0.7 0 0, 2 0 0 ]
      } ]
      faceDefTransform [ FaceDefTransform {
        faceSceneGraphNode USE Jaw          # a Transform of faceSceneGraph
        fieldId 1                           # 1 rotation, 2 scale, 3 translation
        rotationDef 1 0 0 0.001  scaleDef 0 0 0  translationDef 0 0 0
      } ]
    }

``displacements`` holds, vertex by vertex (the order of ``coordIndex``), one vector per
interval between consecutive borders.  What the vectors and definitions mean when a
FAP is played is :mod:`..face.substitute`'s business; here they are read and checked.

The Face Interpolation Table (``FIT``, a field of the ``Face`` node next to ``fdp``)
says how the decoder derives FAPs the stream does not send from those it does: a graph
whose nodes are sets of FAPs and whose links carry, for every FAP of the child node, a
rational polynomial in the FAPs of the parent node (:mod:`..stream.fap_interpolation`
evaluates them)::

    FIT {
      FAPs [ 4 -1 51 -1 ]             # node 0 = {4}, node 1 = {51} (-1 ends a node)
      Graph [ 0 1 ]                   # links (parent node, child node); earlier = preferred
      numeratorTerms [ 1 ]            # per link and child FAP: terms of N ...
      denominatorTerms [ 0 ]          # ... and of D (no term: D = 1)
      numeratorExp [ 1 ]              # per term of N: one exponent per parent FAP
      denominatorExp [ ]
      numeratorImpulse [ 0 ]          # per term of N: 0, or k: counts only where parent k is 0
      numeratorCoefs [ 1 ]
      denominatorCoefs [ ]
    }

Field ranges follow the node's BIFS quantisation (exponents 0..15, at most 10 terms a
polynomial).  JSON FDPs carry the same as ``"face_def_tables"`` and ``"fit"`` (see
``docs/substitute_models.md``).  Every problem is an :class:`InputError` naming the
file and the line of the node.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..face import tables
from ..limits import (
    MAX_FAT_DISPLACEMENTS,
    MAX_FAT_INTERVALS,
    MAX_FAT_TABLES,
    MAX_FIT_TERMS,
)
from .vrml import Node, walk_nodes

__all__ = [
    "MAX_BORDER",
    "TRANSFORM_FIELDS",
    "AnimationTable",
    "InterpolationRule",
    "InterpolationTable",
    "MeshTable",
    "TransformTable",
    "default_fit",
    "fit_from_json",
    "fit_to_json",
    "format_fit",
    "format_numbers",
    "format_tables",
    "read_fit",
    "read_tables",
    "tables_from_json",
]

#: ``FaceDefTransform.fieldId``: the field of the Transform that the FAP changes
TRANSFORM_FIELDS = {1: "rotation", 2: "scale", 3: "translation"}
_FIELD_IDS = {v: k for k, v in TRANSFORM_FIELDS.items()}
#: the largest interval border (FAP units): beyond every FAP's range
MAX_BORDER = 1e7
#: the largest displacement or definition component (model units per FAP unit)
MAX_COMPONENT = 1e9


@dataclass(frozen=True, eq=False)
class MeshTable:
    """How one FAP moves vertices of one face set: ``displacements[v, i]`` is vertex
    ``coord_index[v]``'s displacement per FAP unit inside the interval
    ``borders[i] .. borders[i + 1]`` (the face set's own coordinates)."""

    node: Node                   # the IndexedFaceSet (a node of faceSceneGraph)
    borders: np.ndarray          # (B,) float64, increasing, one of them 0
    coord_index: np.ndarray      # (V,) int64 vertices of the face set
    displacements: np.ndarray    # (V, B - 1, 3) float64
    line: int = 0


@dataclass(frozen=True, eq=False)
class TransformTable:
    """How one FAP changes one field of a Transform, per FAP unit."""

    node: Node                   # the Transform (a node of faceSceneGraph)
    field: str                   # "rotation", "scale" or "translation"
    rotation: np.ndarray         # (4,) axis x y z, angle (radians per FAP unit)
    scale: np.ndarray            # (3,) per FAP unit
    translation: np.ndarray      # (3,) per FAP unit
    line: int = 0


@dataclass(frozen=True, eq=False)
class AnimationTable:
    """One ``FaceDefTables`` node: FAP ``fap`` (1..68); for FAP 1 / 2, ``select`` is the
    viseme (1..14) / expression (1..6) it defines."""

    fap: int
    select: int
    meshes: tuple[MeshTable, ...]
    transforms: tuple[TransformTable, ...]
    line: int = 0


@dataclass(frozen=True)
class InterpolationRule:
    """One rational polynomial of the FIT: FAP ``target`` from the FAPs of a parent
    node, ``N / D`` with ``N = sum_t numerator_coefs[t] * prod_j F_j ** numerator_exp[t, j]``
    over the parents ``F_j`` (a term with ``numerator_impulse[t] = k >= 1`` counts only
    where parent ``k`` is 0: the impulse ``delta(F_k)``), and ``D`` likewise (1 when it
    has no term)."""

    parents: tuple[int, ...]           # FAP numbers of the parent node
    target: int                        # the FAP it derives
    numerator_exp: np.ndarray          # (Tn, P) int64
    numerator_impulse: np.ndarray      # (Tn,) int64: 0, or the parent (1..P) whose zero the term needs
    numerator_coefs: np.ndarray        # (Tn,) float64
    denominator_exp: np.ndarray        # (Td, P) int64
    denominator_coefs: np.ndarray      # (Td,) float64


@dataclass(frozen=True)
class InterpolationTable:
    """A Face Interpolation Table: the graph's nodes (sets of FAPs), its links (parent
    node, child node; earlier links are a child's preferred parents) and one rule per
    link and child FAP, in that order."""

    nodes: tuple[tuple[int, ...], ...]
    links: tuple[tuple[int, int], ...]
    rules: tuple[InterpolationRule, ...]
    line: int = 0

    @property
    def targets(self) -> tuple[int, ...]:
        """The FAPs it derives."""
        return tuple(dict.fromkeys(r.target for r in self.rules))


# ----------------------------------------------------------------------------- fields

def _numbers(node: Node, key: str, source: str, default=None) -> np.ndarray:
    v = node.get(key, default)
    if v is None:
        return np.zeros(0)
    v = [v] if isinstance(v, float) else v
    if not isinstance(v, list) or not all(isinstance(x, float) for x in v):
        raise InputError(f"{node.type}.{key} must hold numbers", source, node.line)
    return np.asarray(v, np.float64)


def _integers(node: Node, key: str, source: str, default=None) -> np.ndarray:
    a = _numbers(node, key, source, default)
    if not np.all(a == np.round(a)) or (len(a) and np.abs(a).max() > 2**31):
        raise InputError(f"{node.type}.{key} must hold integers", source, node.line)
    return a.astype(np.int64)


def _integer(node: Node, key: str, source: str, default: int) -> int:
    a = _integers(node, key, source, [float(default)])
    if len(a) != 1:
        raise InputError(f"{node.type}.{key} must be one integer", source, node.line)
    return int(a[0])


def _vector(node: Node, key: str, n: int, default, source: str) -> np.ndarray:
    a = _numbers(node, key, source, [float(x) for x in default])
    if len(a) != n:
        raise InputError(f"{node.type}.{key} must be {n} numbers", source, node.line)
    if np.any(np.abs(a) > MAX_COMPONENT):
        raise InputError(f"{node.type}.{key} {a.tolist()} is beyond +-{MAX_COMPONENT:g}", source, node.line)
    return a


def _nodes(value, what: str, source: str, line: int) -> list[Node]:
    if value is None:
        return []
    items = value if isinstance(value, list) else [value]
    if not all(isinstance(n, Node) for n in items):
        raise InputError(f"{what} must hold nodes", source, line)
    return items


def _target(node: Node, want: tuple[str, ...], in_scene: set[int], source: str) -> Node:
    ref = node.get("faceSceneGraphNode")
    if not isinstance(ref, Node):
        raise InputError(f"{node.type} needs faceSceneGraphNode USE <a {' or '.join(want)} of faceSceneGraph>",
                         source, node.line)
    if id(ref) not in in_scene:
        raise InputError(f"{node.type}.faceSceneGraphNode is not a node of faceSceneGraph (write USE <name>)",
                         source, node.line)
    if ref.type == "Shape" and "IndexedFaceSet" in want and isinstance(ref.get("geometry"), Node):
        ref = ref.get("geometry")
    if ref.type not in want:
        raise InputError(f"{node.type}.faceSceneGraphNode must be a {' or '.join(want)}, not a {ref.type}"
                         + (f" ({ref.name})" if ref.name else ""), source, node.line)
    return ref


def _face_set_size(face_set: Node) -> int:
    coord = face_set.get("coord")
    points = coord.get("point") if isinstance(coord, Node) else None
    points = [points] if isinstance(points, float) else points
    return len(points) // 3 if isinstance(points, list) else 0


# ----------------------------------------------------------------------------- tables

def read_tables(nodes, scene_nodes: list, source: str) -> tuple[AnimationTable, ...]:
    """The ``faceDefTables`` field's nodes as :class:`AnimationTable` s, every reference
    into ``scene_nodes`` (the parsed ``faceSceneGraph``) checked."""
    items = _nodes(nodes, "FDP.faceDefTables", source, 0)
    if len(items) > MAX_FAT_TABLES:
        raise InputError(f"{len(items):,} FaceDefTables; at most {MAX_FAT_TABLES:,} are accepted", source,
                         items[MAX_FAT_TABLES].line)
    in_scene = {id(n) for n in walk_nodes(scene_nodes)}
    out, seen = [], {}
    budget = [MAX_FAT_DISPLACEMENTS, MAX_FAT_INTERVALS]
    for t in items:
        if t.type != "FaceDefTables":
            raise InputError(f"FDP.faceDefTables holds a {t.type} node; only FaceDefTables belong there", source,
                             t.line)
        fap = _integer(t, "fapID", source, 0)
        if not 1 <= fap <= tables.FAP_COUNT:
            raise InputError(f"FaceDefTables.fapID {fap}: FAPs are numbered 1 to {tables.FAP_COUNT}", source, t.line)
        select = _integer(t, "highLevelSelect", source, 0)
        if fap == 1 and not 1 <= select < len(tables.visemes()):
            raise InputError(f"FaceDefTables for FAP 1 (viseme) needs highLevelSelect 1..{len(tables.visemes()) - 1}, "
                             f"got {select}", source, t.line)
        if fap == 2 and not 1 <= select < len(tables.expressions()):
            raise InputError(f"FaceDefTables for FAP 2 (expression) needs highLevelSelect "
                             f"1..{len(tables.expressions()) - 1}, got {select}", source, t.line)
        if fap > 2:
            select = 0
        key = (fap, select)
        if key in seen:
            raise InputError(f"FAP {fap}{f' selection {select}' if fap < 3 else ''} has two FaceDefTables "
                             f"(lines {seen[key]} and {t.line})", source, t.line)
        seen[key] = t.line
        meshes = tuple(_mesh_table(m, in_scene, source, budget)
                       for m in _nodes(t.get("faceDefMesh"), "FaceDefTables.faceDefMesh", source, t.line))
        transforms = tuple(_transform_table(d, in_scene, source)
                           for d in _nodes(t.get("faceDefTransform"), "FaceDefTables.faceDefTransform", source,
                                           t.line))
        out.append(AnimationTable(fap, select, meshes, transforms, t.line))
    return tuple(out)


def _mesh_table(m: Node, in_scene: set[int], source: str, budget: list) -> MeshTable:
    if m.type != "FaceDefMesh":
        raise InputError(f"FaceDefTables.faceDefMesh holds a {m.type} node", source, m.line)
    face_set = _target(m, ("IndexedFaceSet",), in_scene, source)
    borders = _numbers(m, "intervalBorders", source)
    if len(borders) < 2:
        raise InputError("FaceDefMesh.intervalBorders needs at least two borders (one interval)", source, m.line)
    if np.any(np.abs(borders) > MAX_BORDER):
        raise InputError(f"FaceDefMesh.intervalBorders go beyond +-{MAX_BORDER:g} FAP units", source, m.line)
    if np.any(np.diff(borders) <= 0):
        k = int(np.argmax(np.diff(borders) <= 0))
        raise InputError(f"FaceDefMesh.intervalBorders must increase: {borders[k]:g} is followed by "
                         f"{borders[k + 1]:g}", source, m.line)
    if not np.any(borders == 0):
        raise InputError(f"FaceDefMesh.intervalBorders {borders[:8].tolist()}{'...' if len(borders) > 8 else ''} "
                         "must include the border 0 (the neutral face)", source, m.line)
    index = _integers(m, "coordIndex", source)
    n = _face_set_size(face_set)
    bad = np.flatnonzero((index < 0) | (index >= n))
    if len(bad):
        raise InputError(f"FaceDefMesh.coordIndex refers to vertex {int(index[bad[0]])} of a face set of {n} "
                         "vertices", source, m.line)
    if len(np.unique(index)) != len(index):
        raise InputError("FaceDefMesh.coordIndex lists a vertex twice", source, m.line)
    d = _numbers(m, "displacements", source)
    intervals = len(borders) - 1
    if len(d) != 3 * len(index) * intervals:
        raise InputError(f"FaceDefMesh.displacements holds {len(d) // 3 if len(d) % 3 == 0 else len(d) / 3:g} "
                         f"vectors; {len(index)} vertices x {intervals} intervals need {len(index) * intervals}",
                         source, m.line)
    if len(d) and np.abs(d).max() > MAX_COMPONENT:
        raise InputError(f"FaceDefMesh.displacements go beyond +-{MAX_COMPONENT:g}", source, m.line)
    budget[0] -= len(d) // 3
    budget[1] -= intervals
    if budget[0] < 0 or budget[1] < 0:
        raise InputError(f"the Face Animation Tables hold more than {MAX_FAT_DISPLACEMENTS:,} displacements or "
                         f"{MAX_FAT_INTERVALS:,} intervals", source, m.line)
    return MeshTable(face_set, borders, index, d.reshape(len(index), intervals, 3), m.line)


def _transform_table(d: Node, in_scene: set[int], source: str) -> TransformTable:
    if d.type != "FaceDefTransform":
        raise InputError(f"FaceDefTables.faceDefTransform holds a {d.type} node", source, d.line)
    node = _target(d, ("Transform",), in_scene, source)
    field_id = _integer(d, "fieldId", source, 1)
    if field_id not in TRANSFORM_FIELDS:
        raise InputError(f"FaceDefTransform.fieldId {field_id}: "
                         + ", ".join(f"{k} {v}" for k, v in TRANSFORM_FIELDS.items()), source, d.line)
    return TransformTable(node, TRANSFORM_FIELDS[field_id],
                          _vector(d, "rotationDef", 4, (0, 0, 1, 0), source),
                          _vector(d, "scaleDef", 3, (1, 1, 1), source),
                          _vector(d, "translationDef", 3, (0, 0, 0), source), d.line)


# ----------------------------------------------------------------------------- FIT

#: the exponent and term bounds of the FIT node (its BIFS quantisation: 4 bits each)
MAX_FIT_EXPONENT = 15
MAX_FIT_TERMS_PER_POLYNOMIAL = 10


def read_fit(node: Node, source: str) -> InterpolationTable:
    """A ``FIT`` node as an :class:`InterpolationTable` (every count checked)."""
    if node.type != "FIT":
        raise InputError(f"expected a FIT node, got {node.type}", source, node.line)
    ints = {k: _integers(node, k, source) for k in ("FAPs", "Graph", "numeratorTerms", "denominatorTerms",
                                                   "numeratorExp", "denominatorExp", "numeratorImpulse")}
    coefs = {k: _numbers(node, k, source) for k in ("numeratorCoefs", "denominatorCoefs")}
    return _fit(ints, coefs, source, node.line)


def _fit(ints: dict, coefs: dict, source: str, line: int) -> InterpolationTable:
    def err(msg):
        raise InputError(f"FIT: {msg}", source, line)

    faps, graph = ints["FAPs"], ints["Graph"]
    if np.any((faps < -1) | (faps == 0) | (faps > tables.FAP_COUNT)):
        err(f"FAPs holds FAP numbers 1..{tables.FAP_COUNT}, each node's list ended by -1")
    nodes, cur = [], []
    for f in faps.tolist():
        if f == -1:
            if not cur:
                err("FAPs has an empty node (two -1 in a row)")
            nodes.append(tuple(cur))
            cur = []
        else:
            if f in cur:
                err(f"FAPs lists FAP {f} twice in one node")
            if f < 3:
                err("FAPs 1 and 2 (viseme, expression) have no place in a FIT")
            cur.append(f)
    if cur:
        nodes.append(tuple(cur))
    if len(nodes) > 2 * tables.FAP_COUNT:
        err(f"{len(nodes)} nodes; at most {2 * tables.FAP_COUNT}")
    if len(graph) % 2:
        err(f"Graph holds {len(graph)} numbers: pairs (parent node, child node)")
    links = [tuple(x) for x in graph.reshape(-1, 2).tolist()]
    for a, b in links:
        if not (0 <= a < len(nodes) and 0 <= b < len(nodes)):
            err(f"Graph link {a} -> {b} names a node that FAPs does not define ({len(nodes)} nodes)")
        if a == b:
            err(f"Graph link {a} -> {b} derives a node from itself")
    if len(set(links)) != len(links):
        err("Graph lists a link twice")
    n_rules = sum(len(nodes[b]) for _, b in links)
    nt, dt = ints["numeratorTerms"], ints["denominatorTerms"]
    if len(nt) != n_rules or len(dt) != n_rules:
        err(f"numeratorTerms and denominatorTerms need one count per link and child FAP ({n_rules}), got "
            f"{len(nt)} and {len(dt)}")
    if np.any((nt < 0) | (nt > MAX_FIT_TERMS_PER_POLYNOMIAL) | (dt < 0) | (dt > MAX_FIT_TERMS_PER_POLYNOMIAL)):
        err(f"a polynomial has 0..{MAX_FIT_TERMS_PER_POLYNOMIAL} terms")
    sizes = [len(nodes[a]) for a, b in links for _ in nodes[b]]
    n_num, n_den = int(nt.sum()), int(dt.sum())
    if n_num + n_den > MAX_FIT_TERMS:
        err(f"more than {MAX_FIT_TERMS:,} polynomial terms")
    want = {"numeratorExp": int(np.dot(nt, sizes)) if sizes else 0,
            "denominatorExp": int(np.dot(dt, sizes)) if sizes else 0, "numeratorImpulse": n_num}
    for name, n in want.items():
        if len(ints[name]) != n:
            err(f"{name} holds {len(ints[name])} numbers; the terms need {n}")
    for name, n in (("numeratorCoefs", n_num), ("denominatorCoefs", n_den)):
        if len(coefs[name]) != n:
            err(f"{name} holds {len(coefs[name])} numbers; the terms need {n}")
        if n and np.abs(coefs[name]).max() > MAX_COMPONENT:
            err(f"{name} go beyond +-{MAX_COMPONENT:g}")
    for name in ("numeratorExp", "denominatorExp"):
        if np.any((ints[name] < 0) | (ints[name] > MAX_FIT_EXPONENT)):
            err(f"{name}: exponents run 0..{MAX_FIT_EXPONENT}")
    rules = []
    r = 0
    at = {"ne": 0, "de": 0, "nc": 0, "dc": 0}
    for a, b in links:
        parents = nodes[a]
        p = len(parents)
        for target in nodes[b]:
            tn, td = int(nt[r]), int(dt[r])
            r += 1
            ne = ints["numeratorExp"][at["ne"]:at["ne"] + tn * p].reshape(tn, p)
            de = ints["denominatorExp"][at["de"]:at["de"] + td * p].reshape(td, p)
            imp = ints["numeratorImpulse"][at["nc"]:at["nc"] + tn]
            nc = coefs["numeratorCoefs"][at["nc"]:at["nc"] + tn]
            dc = coefs["denominatorCoefs"][at["dc"]:at["dc"] + td]
            at["ne"] += tn * p
            at["de"] += td * p
            at["nc"] += tn
            at["dc"] += td
            if np.any((imp < 0) | (imp > p)):
                err(f"numeratorImpulse of the rule for FAP {target}: 0 (none) or a parent 1..{p}")
            if target in parents:
                err(f"FAP {target} is derived from a node that holds it")
            if tn == 0 and td == 0:
                continue                     # this link does not define this FAP
            rules.append(InterpolationRule(parents, target, ne, imp, nc, de, dc))
    return InterpolationTable(tuple(nodes), tuple(links), tuple(rules), line)


def default_fit() -> InterpolationTable:
    """The decoder's built-in interpolation rules (``fap_interpolation.csv``) as a Face
    Interpolation Table: one single-FAP node per FAP they name, one link per rule in
    their priority order, each ``N = factor * F`` over ``D = 1``.  A decoder given it
    interpolates exactly as the built-in rules do; :func:`format_fit` writes it for
    players that have no such rules of their own."""
    rules = tables.interpolation_rules()
    order = list(dict.fromkeys(f for t, s, _f, _k in rules for f in (s, t)))
    node = {f: k for k, f in enumerate(order)}
    links = tuple((node[s], node[t]) for t, s, _f, _k in rules)
    out = tuple(InterpolationRule((s,), t, np.ones((1, 1), np.int64), np.zeros(1, np.int64),
                                  np.array([float(f)]), np.zeros((0, 1), np.int64), np.zeros(0))
                for t, s, f, _k in rules)
    return InterpolationTable(tuple((f,) for f in order), links, out)


# ----------------------------------------------------------------------------- JSON

def _json_numbers(doc, key: str, where: str, source: str, integer: bool = False) -> np.ndarray:
    v = doc.get(key, [])
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        v = [v]
    if not isinstance(v, list):
        raise InputError(f"{where}.{key} must be a list of numbers", source)
    flat = []
    for x in v:
        if isinstance(x, list):
            flat.extend(x)
        else:
            flat.append(x)
    if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in flat):
        raise InputError(f"{where}.{key} must hold numbers", source)
    a = np.asarray(flat, np.float64)
    if not np.all(np.isfinite(a)):
        raise InputError(f"{where}.{key} holds a number that is not finite", source)
    if integer:
        if not np.all(a == np.round(a)) or (len(a) and np.abs(a).max() > 2**31):
            raise InputError(f"{where}.{key} must hold integers", source)
        return a.astype(np.int64)
    return a


def tables_from_json(doc, scene_defs: dict, scene_nodes: list, source: str) -> tuple[AnimationTable, ...]:
    """``"face_def_tables"`` of a JSON FDP: a list of ``{"fap": 3 or "open_jaw",
    "select": 0, "meshes": [{"node": DEF name, "interval_borders": [...],
    "coord_index": [...], "displacements": [[x, y, z], ...]}], "transforms": [{"node":
    DEF name, "field": "rotation"|"scale"|"translation", "rotation": [x, y, z, angle],
    "scale": [...], "translation": [...]}]}``, turned into the nodes the VRML form has and
    read by the same checks.  ``scene_defs``: the scene graph's DEF names."""
    if not isinstance(doc, list):
        raise InputError('"face_def_tables" must be a list of tables', source)
    nodes = []
    for k, t in enumerate(doc):
        where = f"face_def_tables[{k}]"
        if not isinstance(t, dict):
            raise InputError(f"{where} must be an object", source)
        fap = t.get("fap")
        try:
            number = tables.fap(fap).number if isinstance(fap, str) else fap
        except KeyError:
            raise InputError(f"{where}.fap: unknown FAP {str(fap)[:40]!r}", source) from None
        if not isinstance(number, (int, float)) or isinstance(number, bool) or number != int(number):
            raise InputError(f"{where}.fap must be a FAP number or name", source)
        select = t.get("select", 0)
        if not isinstance(select, (int, float)) or isinstance(select, bool) or select != int(select):
            raise InputError(f"{where}.select must be a viseme or expression number", source)
        fields = {"fapID": float(number), "highLevelSelect": float(select)}
        meshes, transforms = [], []
        for j, m in enumerate(t.get("meshes", [])):
            w = f"{where}.meshes[{j}]"
            if not isinstance(m, dict):
                raise InputError(f"{w} must be an object", source)
            mf = {"faceSceneGraphNode": _json_ref(m, w, scene_defs, source),
                  "intervalBorders": _json_numbers(m, "interval_borders", w, source).tolist(),
                  "coordIndex": _json_numbers(m, "coord_index", w, source, True).astype(float).tolist(),
                  "displacements": _json_numbers(m, "displacements", w, source).tolist()}
            meshes.append(Node("FaceDefMesh", mf, 0))
        for j, d in enumerate(t.get("transforms", [])):
            w = f"{where}.transforms[{j}]"
            if not isinstance(d, dict):
                raise InputError(f"{w} must be an object", source)
            if d.get("field") not in _FIELD_IDS:
                raise InputError(f'{w}.field must be "rotation", "scale" or "translation"', source)
            df = {"faceSceneGraphNode": _json_ref(d, w, scene_defs, source), "fieldId": float(_FIELD_IDS[d["field"]])}
            for key, name in (("rotation", "rotationDef"), ("scale", "scaleDef"), ("translation", "translationDef")):
                if key in d:
                    df[name] = _json_numbers(d, key, w, source).tolist()
            transforms.append(Node("FaceDefTransform", df, 0))
        fields["faceDefMesh"], fields["faceDefTransform"] = meshes, transforms
        nodes.append(Node("FaceDefTables", fields, 0))
    return read_tables(nodes, scene_nodes, source)


def _json_ref(doc: dict, where: str, scene_defs: dict, source: str) -> Node:
    name = doc.get("node")
    if not isinstance(name, str):
        raise InputError(f'{where}.node must name a DEF of the face scene graph', source)
    if name not in scene_defs:
        raise InputError(f"{where}.node {name[:60]!r} is not a DEF name of the face scene graph", source)
    return scene_defs[name]


def fit_from_json(doc, source: str) -> InterpolationTable:
    """``"fit"`` of a JSON FDP: the FIT node's fields under the same names (FAPs may be
    given by name)."""
    if not isinstance(doc, dict):
        raise InputError('"fit" must be an object', source)
    doc = dict(doc)
    faps = doc.get("FAPs", [])
    if isinstance(faps, list):
        try:
            doc["FAPs"] = [tables.fap(f).number if isinstance(f, str) else f for f in faps]
        except KeyError as exc:
            raise InputError(f"fit.FAPs: unknown FAP {exc}", source) from None
    ints = {k: _json_numbers(doc, k, "fit", source, True) for k in
            ("FAPs", "Graph", "numeratorTerms", "denominatorTerms", "numeratorExp", "denominatorExp",
             "numeratorImpulse")}
    coefs = {k: _json_numbers(doc, k, "fit", source) for k in ("numeratorCoefs", "denominatorCoefs")}
    return _fit(ints, coefs, source, 0)


# ----------------------------------------------------------------------------- writing

def format_numbers(values, per_line: int = 0, digits: int = 9) -> str:
    """Numbers as scene text: space-separated, ``per_line`` to a line (comma-separated
    lines), ``digits`` significant digits."""
    flat = np.asarray(values, np.float64).ravel()
    if not len(flat):
        return ""
    if not per_line:
        return " ".join([f"%.{digits}g"] * len(flat)) % tuple(flat.tolist())
    row = " ".join([f"%.{digits}g"] * per_line)
    n = len(flat) // per_line
    text = ",\n        ".join([row] * n) % tuple(flat[:n * per_line].tolist())
    rest = flat[n * per_line:]
    return text + ((",\n        " if n else "") + format_numbers(rest, 0, digits) if len(rest) else "")


def format_tables(face_tables, digits: int = 9, per_line: int = 3) -> str:
    """``FaceDefTables`` nodes as scene text (the value of ``faceDefTables``: a list);
    every node they refer to must have a DEF name; ``digits``: significant digits of
    the displacements, ``per_line`` numbers of them to a line."""
    def ref(node: Node) -> str:
        if not node.name:
            raise ValueError(f"a {node.type} that a table refers to has no DEF name")
        return node.name

    out = ["["]
    for t in face_tables:
        out.append(f"  FaceDefTables {{\n    fapID {t.fap}\n    highLevelSelect {t.select}")
        if t.meshes:
            out.append("    faceDefMesh [")
            for m in t.meshes:
                out.append(f"      FaceDefMesh {{\n        faceSceneGraphNode USE {ref(m.node)}\n"
                           f"        intervalBorders [ {format_numbers(m.borders)} ]\n"
                           f"        coordIndex [ {' '.join(str(int(i)) for i in m.coord_index)} ]\n"
                           f"        displacements [\n        {format_numbers(m.displacements, per_line, digits)} ]\n      }}")
            out.append("    ]")
        if t.transforms:
            out.append("    faceDefTransform [")
            for d in t.transforms:
                out.append(f"      FaceDefTransform {{\n        faceSceneGraphNode USE {ref(d.node)}\n"
                           f"        fieldId {_FIELD_IDS[d.field]}\n        rotationDef {format_numbers(d.rotation)}\n"
                           f"        scaleDef {format_numbers(d.scale)}\n        translationDef {format_numbers(d.translation)}\n      }}")
            out.append("    ]")
        out.append("  }")
    out.append("]")
    return "\n".join(out)


def fit_to_json(fit: InterpolationTable) -> dict:
    """A FIT as the ``"fit"`` object of a JSON FDP (:func:`fit_from_json` reads it)."""
    faps = [f for node in fit.nodes for f in (*node, -1)]
    by = {(r.parents, r.target): r for r in fit.rules}
    nt, dt, ne, de, imp, nc, dc = [], [], [], [], [], [], []
    for a, b in fit.links:
        for target in fit.nodes[b]:
            r = by.get((fit.nodes[a], target))
            if r is None:                    # this link does not define this child FAP
                nt.append(0)
                dt.append(0)
                continue
            nt.append(len(r.numerator_coefs))
            dt.append(len(r.denominator_coefs))
            ne += np.ravel(r.numerator_exp).tolist()
            de += np.ravel(r.denominator_exp).tolist()
            imp += np.ravel(r.numerator_impulse).tolist()
            nc += np.ravel(r.numerator_coefs).tolist()
            dc += np.ravel(r.denominator_coefs).tolist()
    ints = lambda v: [int(x) for x in v]
    return {"FAPs": ints(faps), "Graph": ints([x for link in fit.links for x in link]),
            "numeratorTerms": ints(nt), "denominatorTerms": ints(dt), "numeratorExp": ints(ne),
            "denominatorExp": ints(de), "numeratorImpulse": ints(imp),
            "numeratorCoefs": [float(x) for x in nc], "denominatorCoefs": [float(x) for x in dc]}


def format_fit(fit: InterpolationTable) -> str:
    """A ``FIT`` node as scene text (links without rules for some child FAP get empty
    polynomials there)."""
    doc = fit_to_json(fit)
    lines = [f"  {key} [ {' '.join(str(x) for x in doc[key])} ]" for key in
             ("FAPs", "Graph", "numeratorTerms", "denominatorTerms", "numeratorExp", "denominatorExp",
              "numeratorImpulse")]
    lines += [f"  {key} [ {format_numbers(doc[key])} ]" for key in ("numeratorCoefs", "denominatorCoefs")]
    return "FIT {\n" + "\n".join(lines) + "\n}"
