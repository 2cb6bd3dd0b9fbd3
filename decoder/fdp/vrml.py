"""A small VRML97 / BIFS-text reader: enough of the node syntax for face scene graphs.

It reads any node tree without knowing the node types: ``[DEF name] Type { field value
... }``, ``USE name``, ``[ ... ]`` lists of nodes or values, and single-field values (a
run of numbers, one ``TRUE``/``FALSE``/word, or one string).  :func:`triangle_meshes`
then walks the tree the way a browser would - ``Transform`` (translation, rotation,
scale, scaleOrientation, center), ``Group``/``Shape``/``Anchor``/``Collision``/``LOD``
children - and returns every ``IndexedFaceSet`` as triangles in the root frame, with
its texture coordinates and ``ImageTexture`` URL when it has them.

Errors are :class:`InputError` with the file and line.
"""
from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..face.mesh import fan_triangles
from ..limits import (
    MAX_MESH_TRIANGLES,
    MAX_MESH_VERTICES,
    MAX_NESTING,
    MAX_VRML_INSTANCES,
    MAX_VRML_TOKENS,
)

__all__ = [
    "FaceSetInstance",
    "Node",
    "TriangleMesh",
    "compose_transform",
    "face_set_instances",
    "first_image_url",
    "has_face_set",
    "image_urls",
    "parse_nodes",
    "rotation_matrix",
    "tokenize",
    "transform_fields",
    "transform_matrix",
    "triangle_meshes",
    "walk_nodes",
]

# A string: the loop unrolled (one way to match, no backtracking state per character),
# and one that is never closed runs to the end of the text: linear time on any text.
_STR = r'"[^"\\]*(?:\\[\s\S][^"\\]*)*(?:"|\\?\Z)'
_TOKEN = re.compile(_STR + r'|[{}\[\]]|[^\s,{}\[\]"]+')
# the same, with line ends as tokens of their own (for the line numbers)
_TOKEN_OR_LINE = re.compile(_STR + r'|[{}\[\]]|\n|[^\s,{}\[\]"]+')
_STRING = re.compile(_STR)
_STRING_OR_COMMENT = re.compile(_STR + r"|#[^\n]*")
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_\-]*$")
# unambiguous (one way to match a run of digits): linear time on any token
_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?|0[xX][0-9a-fA-F]+")


def strip_comments(text: str) -> str:
    """Remove ``#`` comments (outside strings); keeps the line structure."""
    return _STRING_OR_COMMENT.sub(lambda m: m.group(0) if m.group(0).startswith('"') else "", text)


def tokenize(text: str, source: str = "<string>") -> list[tuple[str, int]]:
    """``(token, line)`` pairs of VRML text (comments and commas dropped); linear time.
    More than :data:`~..limits.MAX_VRML_TOKENS` tokens is an error."""
    clean = strip_comments(text)
    out: list[tuple[str, int]] = []
    if '"' not in clean or not any("\n" in m for m in _STRING.findall(clean)):
        # no string spans a line: each line on its own (in C, however long the lines)
        for lineno, text_line in enumerate(clean.split("\n"), 1):
            toks = _TOKEN.findall(text_line)
            if toks:
                out.extend(zip(toks, itertools.repeat(lineno, len(toks))))
                if len(out) > MAX_VRML_TOKENS:
                    raise InputError(f"more than {MAX_VRML_TOKENS:,} tokens", source, lineno)
        return out
    found = _TOKEN_OR_LINE.findall(clean)
    if len(found) > MAX_VRML_TOKENS + found.count("\n"):
        raise InputError(f"more than {MAX_VRML_TOKENS:,} tokens", source)
    line = 1
    for tok in found:
        if tok == "\n":
            line += 1
            continue
        out.append((tok, line))
        if tok[0] == '"':
            line += tok.count("\n")
    return out


def is_number(tok: str) -> bool:
    """A VRML number (decimal, exponent, hexadecimal)."""
    return _NUMBER.fullmatch(tok) is not None


#: a character that no decimal number has
_NOT_DECIMAL_CHAR = re.compile(r"[^0-9+\-.eE ]")


def decimal_run(tokens: list, i: int, n: int | None = None) -> tuple[int, np.ndarray]:
    """The run of decimal numbers at ``tokens[i:]`` (up to ``n``): the index after it
    and its values.  Found in C on growing chunks: a character no number has ends a
    run, numpy converts the rest (a token such as ``e5`` or ``1.2.3`` falls back to
    checking one token at a time), so a run of a million numbers costs a few passes."""
    n = len(tokens) if n is None else n
    parts: list[np.ndarray] = []
    j, step = i, 64
    while j < n:
        k = min(n, j + step)
        chunk = tokens[j:k]
        bad = _NOT_DECIMAL_CHAR.search(" ".join(chunk))
        stop = k if bad is None else j + " ".join(chunk)[:bad.start()].count(" ")
        try:
            values = np.array(tokens[j:stop], dtype=np.float64)
        except ValueError:                 # not numbers after all ("e5", "+", "1.2.3")
            stop = j
            while stop < k and _NUMBER.fullmatch(tokens[stop]) and not tokens[stop][:2].lower() == "0x":
                stop += 1
            values = np.array(tokens[j:stop], dtype=np.float64)
        parts.append(values)
        if stop < k:
            return stop, np.concatenate(parts)
        j, step = k, 2 * step
    return max(j, i), (np.concatenate(parts) if parts else np.zeros(0))


@dataclass
class Node:
    type: str
    fields: dict = field(default_factory=dict)
    line: int = 0
    name: str | None = None                     # DEF name

    def get(self, key, default=None):
        return self.fields.get(key, default)


class _Parser:
    """Recursive descent over the tokens, with the nesting bounded (MAX_NESTING) and long
    runs of numbers read in bulk."""

    #: numbers read one by one before a run is read in bulk
    BULK_AFTER = 16

    def __init__(self, tokens, source):
        self.t = tokens
        self.s = [t for t, _ in tokens]        # the token strings
        self.n = len(self.s)
        self.s.append(None)                    # peek() past the end gives None
        self.i = 0
        self.source = source
        self.defs: dict[str, Node] = {}
        self._open: set[str] = set()          # DEFs whose node is still being read
        self.depth = 0                        # nodes and lists open around the position

    def enter(self, line):
        self.depth += 1
        if self.depth > MAX_NESTING:
            self.error(f"nodes and lists are nested more than {MAX_NESTING} deep", line)

    def peek(self, k=0):
        j = self.i + k
        return self.s[j] if j < self.n else None

    def line(self):
        if not self.t:
            return 1
        return self.t[min(self.i, self.n - 1)][1]

    def next(self):
        if self.i >= self.n:
            raise InputError("unexpected end of the scene text", self.source, self.line())
        self.i += 1
        return self.s[self.i - 1]

    def error(self, msg, line=None):
        raise InputError(msg, self.source, self.line() if line is None else line)

    def node(self) -> Node | None:
        s = self.s
        tok = s[self.i]
        line = self.line()
        if tok == "NULL":
            self.i += 1
            return None
        if tok == "USE":
            self.i += 1
            name = self.next()
            if name not in self.defs:
                self.error(f"USE {name!r} before its DEF", line)
            if name in self._open:
                self.error(f"USE {name!r} inside its own DEF (a cycle)", line)
            return self.defs[name]
        name = None
        if tok == "DEF":
            self.i += 1
            name = self.next()
            tok = self.peek()
        if tok is None or not _NAME.match(tok):
            self.error(f"expected a node, got {tok!r}")
        self.i += 1
        if self.peek() != "{":
            self.error(f"expected '{{' after {tok}, got {self.peek()!r}")
        self.i += 1
        self.enter(line)
        node = Node(tok, {}, line, name)
        fields = node.fields
        if name:
            self.defs[name] = node
            self._open.add(name)
        while True:
            f = s[self.i]
            if f == "}":
                self.i += 1
                break
            if f is None:
                self.error(f"the {tok} node that starts at line {line} is not closed")
            if f in ("ROUTE", "PROTO", "EXTERNPROTO"):
                self.error(f"{f} is not supported in a face scene graph")
            if not _NAME.match(f):
                self.error(f"expected a field name in {tok}, got {f!r}")
            self.i += 1
            fields[f] = self.value()
        self._open.discard(name)
        self.depth -= 1
        return node

    def value(self):
        s = self.s
        tok = s[self.i]
        if tok is None:
            self.error("a field has no value")
        if tok == "[":
            self.enter(self.line())
            self.i += 1
            items = []
            run = 0                            # numbers in a row so far
            while True:
                tok = s[self.i]
                if tok == "]":
                    break
                if tok is None:
                    self.error("a [ list is not closed")
                if run >= self.BULK_AFTER and self._numbers(items):
                    run = 0
                    continue
                if _NUMBER.fullmatch(tok):
                    self.i += 1
                    items.append(self._number(tok))
                    run += 1
                else:
                    items.append(self.item())
                    run = 0
            self.i += 1
            self.depth -= 1
            return items
        if tok in ("DEF", "USE", "NULL") or (_NAME.match(tok) and s[self.i + 1] == "{"):
            return self.node()
        if _NUMBER.fullmatch(tok):
            nums = []
            while True:
                tok = s[self.i]
                if tok is None or not _NUMBER.fullmatch(tok):
                    break
                if len(nums) >= self.BULK_AFTER and self._numbers(nums):
                    continue
                self.i += 1
                nums.append(self._number(tok))
            return nums[0] if len(nums) == 1 else nums
        self.i += 1
        return _scalar(tok)

    def item(self):
        tok = self.s[self.i]
        if tok in ("DEF", "USE", "NULL") or (_NAME.match(tok) and self.s[self.i + 1] == "{"):
            return self.node()
        self.i += 1
        if _NUMBER.fullmatch(tok):
            return self._number(tok)
        if tok in ("{", "}", "["):
            self.error(f"unexpected {tok!r} in a list")
        return _scalar(tok)

    def _numbers(self, out: list) -> bool:
        """Take a run of at least two decimal numbers from here into ``out`` at once
        (point and index lists are most of a mesh); False if there is none."""
        j, values = decimal_run(self.s, self.i, self.n)
        if j - self.i < 2:
            return False
        bad = ~np.isfinite(values)
        if bad.any():
            k = self.i + int(np.argmax(bad))
            self.error(f"number {self.s[k][:40]!r} is not finite", self.t[k][1])
        out.extend(values.tolist())
        self.i = j
        return True

    def _number(self, tok):
        try:
            v = float(int(tok, 16)) if tok[:2].lower() == "0x" else float(tok)
        except OverflowError:                   # a hexadecimal number of hundreds of digits
            v = math.inf
        if not math.isfinite(v):
            self.error(f"number {tok!r} is not finite")
        return v


def _scalar(tok: str):
    if tok.startswith('"'):
        return tok[1:-1].replace('\\"', '"').replace("\\\\", "\\")
    if tok in ("TRUE", "FALSE"):
        return tok == "TRUE"
    if tok.lower() in ("nan", "inf", "-inf", "+inf", "infinity", "-infinity"):
        raise ValueError(tok)
    return tok


def parse_nodes(tokens: list[tuple[str, int]], source: str, defs: dict | None = None) -> list[Node]:
    """Every top-level node of ``tokens`` (a ``#VRML`` header is a comment).  ``defs``:
    the DEF names seen so far (shared between calls: a later part of a document may
    ``USE`` a node of an earlier one), filled in."""
    p = _Parser(tokens, source)
    if defs is not None:
        p.defs = defs
    nodes = []
    while p.peek() is not None:
        tok = p.peek()
        if tok in ("[", "]"):                   # a bare MFNode list (faceSceneGraph [ ... ])
            p.next()
            continue
        try:
            n = p.node()
        except InputError:
            raise
        except ValueError as exc:
            p.error(f"value {exc} is not finite")
        if n is not None:
            nodes.append(n)
    return nodes


# --------------------------------------------------------------------------- meshes

def walk_nodes(nodes: list):
    """Every node of a tree, depth first in document order, each once however often
    ``USE`` shares it (a generator: a search that finds what it wants stops there)."""
    stack = list(reversed(nodes))
    seen = set()
    while stack:
        n = stack.pop()
        if isinstance(n, list):
            stack.extend(reversed(n))
            continue
        if not isinstance(n, Node) or id(n) in seen:
            continue
        seen.add(id(n))
        yield n
        stack.extend(reversed([v for v in n.fields.values() if isinstance(v, (Node, list))]))


def has_face_set(nodes: list[Node]) -> bool:
    """Whether a node tree holds an ``IndexedFaceSet`` (a calibration mesh)."""
    return any(n.type == "IndexedFaceSet" for n in walk_nodes(nodes))


def _image_urls(nodes: list[Node]):
    for n in walk_nodes(nodes):
        if n.type == "ImageTexture":
            url = n.get("url")
            url = url[0] if isinstance(url, list) and url else url
            if isinstance(url, str):
                yield url


def first_image_url(nodes: list[Node]) -> str | None:
    """The first ``ImageTexture`` url in a node tree (depth first)."""
    return next(_image_urls(nodes), None)


def image_urls(nodes: list[Node]) -> list[str]:
    """Every ``ImageTexture`` url (first entry) of a node tree, once each, in order."""
    return list(dict.fromkeys(_image_urls(nodes)))


@dataclass
class TriangleMesh:
    """Triangles of one ``IndexedFaceSet`` in the root frame."""

    positions: np.ndarray                  # (N, 3)
    triangles: np.ndarray                  # (T, 3) into positions
    corner_uv: np.ndarray | None = None    # (T, 3, 2) texture coordinates per triangle corner
    image: str | None = None               # ImageTexture url (first entry), as written
    line: int = 0
    colors: np.ndarray | None = None       # (N, 3) sRGB 0..1 per point (a Color node, colorPerVertex)


_GROUPS = ("Group", "Transform", "Anchor", "Collision", "Billboard", "Switch", "LOD", "Inline")


def triangle_meshes(nodes: list[Node], source: str) -> list[TriangleMesh]:
    """Every ``IndexedFaceSet`` instance of the tree, in the root frame."""
    out = []
    for inst in face_set_instances(nodes, source):
        m = inst.mesh
        M = np.eye(4)
        for t in inst.transforms:
            M = M @ transform_matrix(t, source)
        p = m.positions @ M[:3, :3].T + M[:3, 3] if len(m.positions) else m.positions
        out.append(TriangleMesh(p, m.triangles, m.corner_uv, m.image, m.line))
    return out


@dataclass
class FaceSetInstance:
    """One place where an ``IndexedFaceSet`` is drawn: the face set, the Transforms
    above it (outermost first), its triangles in its own coordinates, and its
    appearance (``ImageTexture`` url, ``Material.diffuseColor``, sRGB 0..1)."""

    node: Node
    transforms: tuple[Node, ...]
    mesh: TriangleMesh
    color: tuple[float, float, float] | None = None


def face_set_instances(nodes: list[Node], source: str) -> list[FaceSetInstance]:
    """Walk the tree as a browser would (``Transform``, ``Group``, ``Shape``, ...) and
    return every ``IndexedFaceSet`` instance, its triangles read once per face set
    however often ``USE`` shares it."""
    _check_instancing(nodes, source)
    out: list[FaceSetInstance] = []
    meshes: dict[int, TriangleMesh] = {}

    def local(geo, image):
        key = (id(geo), image)
        if key not in meshes:
            meshes[key] = _face_set(geo, np.eye(4), image, source)
        return meshes[key]

    def walk(node, chain, image, color):
        if node is None or not isinstance(node, Node):
            return
        t = node.type
        if t == "Transform":
            transform_matrix(node, source)           # its fields are checked here
            chain = chain + (node,)
        if t == "Shape":
            app = node.get("appearance")
            img, col = image, color
            if isinstance(app, Node):
                tex = app.get("texture")
                if isinstance(tex, Node) and tex.type == "ImageTexture":
                    url = tex.get("url")
                    url = url[0] if isinstance(url, list) and url else url
                    if isinstance(url, str):
                        img = url
                mat = app.get("material")
                if isinstance(mat, Node) and mat.get("diffuseColor") is not None:
                    c = _vec(mat, "diffuseColor", 3, [0.8, 0.8, 0.8], source)
                    col = tuple(float(x) for x in np.clip(c, 0.0, 1.0))
            geo = node.get("geometry")
            if isinstance(geo, Node) and geo.type == "IndexedFaceSet":
                out.append(FaceSetInstance(geo, chain, local(geo, img), col))
            return
        if t == "IndexedFaceSet":
            out.append(FaceSetInstance(node, chain, local(node, image), color))
            return
        kids = []
        for key in ("children", "choice", "level"):
            v = node.get(key)
            if isinstance(v, list):
                kids += v
            elif isinstance(v, Node):
                kids.append(v)
        for k in kids:
            walk(k, chain, image, color)

    for n in nodes:
        walk(n, (), None, None)
    return out


def _check_instancing(nodes: list[Node], source: str) -> None:
    """Refuse a tree whose walk would instance too many nodes, triangles or vertices,
    or nest too deep (counted once per node, however often it is used: a graph of
    shared nodes can instance exponentially many nodes and shapes)."""
    memo: dict[int, tuple[int, int, int, int]] = {}

    def children(node: Node) -> list:
        if node.type == "IndexedFaceSet":
            return []
        if node.type == "Shape":
            return [node.get("geometry")]
        return [k for key in ("children", "choice", "level")
                for k in (node.get(key) if isinstance(node.get(key), list) else [node.get(key)])]

    def count(root) -> tuple[int, int, int, int]:
        """(node instances, triangles, depth, vertices) that walking ``root`` visits and
        makes; iterative, memoised per node."""
        if not isinstance(root, Node):
            return 0, 0, 0, 0
        stack = [(root, False)]
        while stack:
            node, ready = stack.pop()
            if id(node) in memo:
                continue
            kids = [k for k in children(node) if isinstance(k, Node)]
            if not ready:
                stack.append((node, True))
                stack.extend((k, False) for k in kids if id(k) not in memo)
                continue
            if node.type == "IndexedFaceSet":
                v = node.get("coordIndex")
                try:
                    index = np.asarray(v if isinstance(v, list) else [], dtype=np.float64)
                except (TypeError, ValueError):   # not numbers: the face set reports it
                    index = np.zeros(0)
                lengths = _polygon_runs(index)[1]
                coord = node.get("coord")
                points = coord.get("point") if isinstance(coord, Node) else None
                vertices = len(points) // 3 if isinstance(points, list) else 0
                memo[id(node)] = 1, int(np.maximum(lengths - 2, 0).sum()), 1, vertices        # a fan per polygon
            else:
                sub = [memo[id(k)] for k in kids]
                memo[id(node)] = (1 + sum(k[0] for k in sub), sum(k[1] for k in sub),
                                  1 + max((k[2] for k in sub), default=0), sum(k[3] for k in sub))
        return memo[id(root)]

    totals = [count(n) for n in nodes]
    first = next((n for n in nodes if isinstance(n, Node)), None)
    where = first.line if first is not None else None
    if max((t[2] for t in totals), default=0) > MAX_NESTING:
        raise InputError(f"the scene graph is nested more than {MAX_NESTING} deep (through USE)", source, where)
    if sum(t[0] for t in totals) > MAX_VRML_INSTANCES:
        raise InputError(f"the scene graph instances more than {MAX_VRML_INSTANCES:,} nodes "
                         "(shared USE nodes)", source, where)
    if sum(t[1] for t in totals) > MAX_MESH_TRIANGLES:
        raise InputError(f"the scene graph instances more than {MAX_MESH_TRIANGLES:,} triangles "
                         "(shared USE nodes)", source, where)
    if sum(t[3] for t in totals) > MAX_MESH_VERTICES:
        raise InputError(f"the scene graph instances more than {MAX_MESH_VERTICES:,} vertices "
                         "(shared USE nodes)", source, where)


def _vec(node: Node, key: str, n: int, default, source):
    v = node.get(key, default)
    arr = np.atleast_1d(np.asarray(v, dtype=object))
    try:
        arr = arr.astype(float)
    except (TypeError, ValueError):
        raise InputError(f"{node.type}.{key} must be {n} numbers", source, node.line) from None
    if arr.shape != (n,):
        raise InputError(f"{node.type}.{key} must be {n} numbers", source, node.line)
    return arr


def _rotation(axis_angle) -> np.ndarray:
    x, y, z, a = axis_angle
    n = math.sqrt(x * x + y * y + z * z)
    R = np.eye(4)
    if n < 1e-12 or a == 0:
        return R
    x, y, z = x / n, y / n, z / n
    c, s, C = math.cos(a), math.sin(a), 1 - math.cos(a)
    R[:3, :3] = [[c + x * x * C, x * y * C - z * s, x * z * C + y * s],
                 [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
                 [z * x * C - y * s, z * y * C + x * s, c + z * z * C]]
    return R


def transform_fields(node: Node, source) -> dict[str, np.ndarray]:
    """A ``Transform``'s fields (defaults filled in): ``translation``, ``center``,
    ``scale`` (3,), ``rotation``, ``scaleOrientation`` (4,: axis, angle in radians)."""
    return {"translation": _vec(node, "translation", 3, [0, 0, 0], source),
            "center": _vec(node, "center", 3, [0, 0, 0], source),
            "rotation": _vec(node, "rotation", 4, [0, 0, 1, 0], source),
            "scaleOrientation": _vec(node, "scaleOrientation", 4, [0, 0, 1, 0], source),
            "scale": _vec(node, "scale", 3, [1, 1, 1], source)}


def compose_transform(translation, center, rotation, scale_orientation, scale, rotation_matrix=None) -> np.ndarray:
    """VRML97's ``T * C * R * SR * S * -SR * -C`` (4, 4); ``rotation_matrix`` (3, 3)
    replaces ``R`` when given."""
    T = np.eye(4)
    T[:3, 3] = translation
    C = np.eye(4)
    C[:3, 3] = center
    R = _rotation(rotation)
    if rotation_matrix is not None:
        R[:3, :3] = rotation_matrix
    SR = _rotation(scale_orientation)
    S = np.diag([*np.asarray(scale, float), 1.0])
    Ci = np.eye(4)
    Ci[:3, 3] = -np.asarray(center, float)
    return T @ C @ R @ SR @ S @ SR.T @ Ci


def rotation_matrix(axis_angle) -> np.ndarray:
    """(3, 3) rotation of an SFRotation (axis x y z, angle in radians)."""
    return _rotation(axis_angle)[:3, :3]


def transform_matrix(node: Node, source) -> np.ndarray:
    """A ``Transform``'s (4, 4) matrix (VRML97)."""
    f = transform_fields(node, source)
    return compose_transform(f["translation"], f["center"], f["rotation"], f["scaleOrientation"], f["scale"])



def _points(node, key, n, owner, source) -> np.ndarray:
    sub = owner.get(key)
    if sub is None:
        return np.zeros((0, n))
    if not isinstance(sub, Node):
        raise InputError(f"IndexedFaceSet.{key} must be a node", source, owner.line)
    pts = sub.get("point", [])
    pts = [pts] if isinstance(pts, float) else pts
    if not isinstance(pts, list) or not all(isinstance(v, float) for v in pts):
        raise InputError(f"{sub.type}.point must hold numbers", source, sub.line)
    if len(pts) % n:
        raise InputError(f"{sub.type}.point holds {len(pts)} numbers, not a multiple of {n}", source, sub.line)
    return np.asarray(pts, float).reshape(-1, n)


def _index_list(owner, key, source) -> np.ndarray | None:
    v = owner.get(key)
    if v is None:
        return None
    v = [v] if isinstance(v, float) else v
    if not isinstance(v, list) or not all(isinstance(i, float) for i in v):
        raise InputError(f"IndexedFaceSet.{key} must hold integers", source, owner.line)
    a = np.asarray(v, np.float64)
    if not np.all(a == np.round(a)) or (len(a) and np.abs(a).max() > 2**53):
        raise InputError(f"IndexedFaceSet.{key} must hold integers", source, owner.line)
    return a.astype(np.int64)


def _polygon_runs(index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and length of each polygon of an index list (``-1`` ends a polygon; empty
    polygons are dropped)."""
    ends = np.flatnonzero(index < 0)
    bounds = np.r_[-1, ends, len(index)]
    starts, lengths = bounds[:-1] + 1, np.diff(bounds) - 1
    keep = lengths > 0
    return starts[keep], lengths[keep]


def _fans(index: np.ndarray, starts: np.ndarray, lengths: np.ndarray, reverse: bool) -> np.ndarray:
    """``(T, 3)`` fan triangles of the polygons ``index[starts[k]:starts[k] + lengths[k]]``,
    each one reversed first when ``reverse`` (``ccw FALSE``)."""
    if len(starts) == 0:
        return np.zeros((0, 3), np.int64)
    offset = np.arange(int(lengths.sum())) - np.repeat(np.cumsum(lengths) - lengths, lengths)
    if reverse:
        offset = np.repeat(lengths, lengths) - 1 - offset
    return fan_triangles(index[np.repeat(starts, lengths) + offset], lengths)


def _face_set(node: Node, M: np.ndarray, image, source) -> TriangleMesh:
    pos = _points(node, "coord", 3, node, source)
    uv = _points(node, "texCoord", 2, node, source)
    ci = _index_list(node, "coordIndex", source)
    ci = np.zeros(0, np.int64) if ci is None else ci
    ti = _index_list(node, "texCoordIndex", source)
    for key, index in (("coordIndex", ci), ("texCoordIndex", ti)):
        if index is not None and len(index) and index.min() < -1:
            raise InputError(f"{key} holds {int(index.min())}: an index is 0 or more, and -1 ends a polygon",
                             source, node.line)
    starts, lengths = _polygon_runs(ci)
    if ti is not None:
        tstarts, tlengths = _polygon_runs(ti)
        if not np.array_equal(lengths, tlengths):
            raise InputError("texCoordIndex does not match coordIndex polygon by polygon", source, node.line)
    over = np.flatnonzero(ci >= len(pos))
    if len(over):
        k = int(np.searchsorted(starts, over[0], side="right")) - 1
        raise InputError(f"coordIndex refers to point {int(ci[starts[k]:starts[k] + lengths[k]].max())} of "
                         f"{len(pos)}", source, node.line)
    tindex = ti if ti is not None else ci
    if len(uv):
        tover = np.flatnonzero(tindex >= len(uv))
        if len(tover):
            raise InputError(f"texture index {int(tindex.max())} is out of range ({len(uv)} coordinates)", source,
                             node.line)
    reverse = not node.get("ccw", True)
    tri = _fans(ci, starts, lengths, reverse)
    tuv = _fans(tindex, tstarts if ti is not None else starts, lengths, reverse)
    p = pos @ M[:3, :3].T + M[:3, 3] if len(pos) else pos
    corner_uv = uv[tuv] if len(uv) and len(tri) else None
    return TriangleMesh(p, tri, corner_uv, image, node.line, _vertex_colors(node, len(pos), source))


def _vertex_colors(node: Node, n: int, source) -> np.ndarray | None:
    """A face set's ``Color`` per point (``colorPerVertex`` TRUE and no ``colorIndex``:
    one colour per coordinate), or None.  Colours per face or by ``colorIndex`` are not
    read: the face set then takes its ``Material``'s colour."""
    if not isinstance(node.get("color"), Node) or not node.get("colorPerVertex", True) \
            or node.get("colorIndex") not in (None, []):
        return None
    sub = node.get("color")
    c = sub.get("color", [])
    c = [c] if isinstance(c, float) else c
    if not isinstance(c, list) or not all(isinstance(v, float) for v in c) or len(c) % 3:
        raise InputError("Color.color must hold r g b triples", source, sub.line)
    colors = np.asarray(c, float).reshape(-1, 3)
    if len(colors) < n:
        raise InputError(f"Color.color holds {len(colors)} colours for {n} points", source, sub.line)
    return np.clip(np.nan_to_num(colors[:n]), 0.0, 1.0)
