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

import math
import re
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError

__all__ = ["Node", "tokenize", "parse_nodes", "has_face_set", "first_image_url", "TriangleMesh", "triangle_meshes"]

_TOKEN = re.compile(r'"(?:[^"\\]|\\.)*"|[{}\[\]]|[^\s,{}\[\]"]+')
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_\-]*$")
_NUMBER = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$|^0[xX][0-9a-fA-F]+$")


def strip_comments(text: str) -> str:
    """Remove ``#`` comments (outside strings); keeps the line structure."""
    return re.sub(r'"(?:[^"\\]|\\.)*"|#[^\n]*', lambda m: m.group(0) if m.group(0).startswith('"') else "", text)


def tokenize(text: str) -> list[tuple[str, int]]:
    """``(token, line)`` pairs of VRML text (comments and commas dropped)."""
    clean = strip_comments(text)
    out = []
    line, pos = 1, 0
    for m in _TOKEN.finditer(clean):
        line += clean.count("\n", pos, m.start())
        pos = m.start()
        out.append((m.group(0), line))
    return out


@dataclass
class Node:
    type: str
    fields: dict = field(default_factory=dict)
    line: int = 0
    name: str | None = None                     # DEF name

    def get(self, key, default=None):
        return self.fields.get(key, default)


class _Parser:
    def __init__(self, tokens, source):
        self.t = tokens
        self.i = 0
        self.source = source
        self.defs: dict[str, Node] = {}
        self._open: set[str] = set()          # DEFs whose node is still being read

    def peek(self, k=0):
        j = self.i + k
        return self.t[j][0] if j < len(self.t) else None

    def line(self):
        if not self.t:
            return 1
        return self.t[min(self.i, len(self.t) - 1)][1]

    def next(self):
        if self.i >= len(self.t):
            raise InputError("unexpected end of the scene text", self.source, self.line())
        tok = self.t[self.i][0]
        self.i += 1
        return tok

    def error(self, msg, line=None):
        raise InputError(msg, self.source, self.line() if line is None else line)

    def node(self) -> Node | None:
        tok = self.peek()
        line = self.line()
        if tok == "NULL":
            self.next()
            return None
        if tok == "USE":
            self.next()
            name = self.next()
            if name not in self.defs:
                self.error(f"USE {name!r} before its DEF", line)
            if name in self._open:
                self.error(f"USE {name!r} inside its own DEF (a cycle)", line)
            return self.defs[name]
        name = None
        if tok == "DEF":
            self.next()
            name = self.next()
            tok = self.peek()
        if tok is None or not _NAME.match(tok):
            self.error(f"expected a node, got {tok!r}")
        self.next()
        if self.peek() != "{":
            self.error(f"expected '{{' after {tok}, got {self.peek()!r}")
        self.next()
        node = Node(tok, {}, line, name)
        if name:
            self.defs[name] = node
            self._open.add(name)
        while True:
            f = self.peek()
            if f is None:
                self.error(f"the {tok} node that starts at line {line} is not closed")
            if f == "}":
                self.next()
                break
            if f in ("ROUTE", "PROTO", "EXTERNPROTO"):
                self.error(f"{f} is not supported in a face scene graph")
            if not _NAME.match(f):
                self.error(f"expected a field name in {tok}, got {f!r}")
            self.next()
            node.fields[f] = self.value()
        self._open.discard(name)
        return node

    def value(self):
        tok = self.peek()
        if tok is None:
            self.error("a field has no value")
        if tok == "[":
            self.next()
            items = []
            while self.peek() != "]":
                if self.peek() is None:
                    self.error("a [ list is not closed")
                items.append(self.item())
            self.next()
            return items
        if tok in ("DEF", "USE", "NULL") or (_NAME.match(tok) and self.peek(1) == "{"):
            return self.node()
        if _NUMBER.match(tok):
            nums = []
            while self.peek() is not None and _NUMBER.match(self.peek()):
                nums.append(self._number(self.next()))
            return nums[0] if len(nums) == 1 else nums
        self.next()
        return _scalar(tok)

    def item(self):
        tok = self.peek()
        if tok in ("DEF", "USE", "NULL") or (_NAME.match(tok) and self.peek(1) == "{"):
            return self.node()
        self.next()
        if _NUMBER.match(tok):
            return self._number(tok)
        if tok in ("{", "}", "["):
            self.error(f"unexpected {tok!r} in a list")
        return _scalar(tok)

    def _number(self, tok):
        v = float(int(tok, 16)) if tok[:2].lower() == "0x" else float(tok)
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


def parse_nodes(tokens: list[tuple[str, int]], source: str) -> list[Node]:
    """Every top-level node of ``tokens`` (a ``#VRML`` header is a comment)."""
    p = _Parser(tokens, source)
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

def has_face_set(nodes: list[Node]) -> bool:
    """Whether a node tree holds an ``IndexedFaceSet`` (a calibration mesh)."""
    stack = list(nodes)
    seen = set()                       # USE shares nodes: visit each once
    while stack:
        n = stack.pop()
        if isinstance(n, list):
            stack.extend(n)
        elif isinstance(n, Node) and id(n) not in seen:
            seen.add(id(n))
            if n.type == "IndexedFaceSet":
                return True
            stack.extend(v for v in n.fields.values() if isinstance(v, (Node, list)))
    return False


def first_image_url(nodes: list[Node]) -> str | None:
    """The first ``ImageTexture`` url in a node tree (depth first)."""
    stack = list(reversed(nodes))
    seen = set()                       # USE shares nodes: visit each once
    while stack:
        n = stack.pop()
        if isinstance(n, list):
            stack.extend(reversed(n))
            continue
        if not isinstance(n, Node) or id(n) in seen:
            continue
        seen.add(id(n))
        if n.type == "ImageTexture":
            url = n.get("url")
            url = url[0] if isinstance(url, list) and url else url
            if isinstance(url, str):
                return url
        stack.extend(reversed([v for v in n.fields.values() if isinstance(v, (Node, list))]))
    return None


@dataclass
class TriangleMesh:
    """Triangles of one ``IndexedFaceSet`` in the root frame."""

    positions: np.ndarray                  # (N, 3)
    triangles: np.ndarray                  # (T, 3) into positions
    corner_uv: np.ndarray | None = None    # (T, 3, 2) texture coordinates per triangle corner
    image: str | None = None               # ImageTexture url (first entry), as written
    line: int = 0


_GROUPS = ("Group", "Transform", "Anchor", "Collision", "Billboard", "Switch", "LOD", "Inline")


#: the most triangles a scene graph may instance (USE can multiply a shape)
MAX_INSTANCED_TRIANGLES = 5_000_000


def triangle_meshes(nodes: list[Node], source: str) -> list[TriangleMesh]:
    out: list[TriangleMesh] = []

    def walk(node, M, image):
        if node is None or not isinstance(node, Node):
            return
        t = node.type
        if t == "Transform":
            M = M @ _transform_matrix(node, source)
        if t == "Shape":
            app = node.get("appearance")
            img = image
            if isinstance(app, Node):
                tex = app.get("texture")
                if isinstance(tex, Node) and tex.type == "ImageTexture":
                    url = tex.get("url")
                    url = url[0] if isinstance(url, list) and url else url
                    if isinstance(url, str):
                        img = url
            geo = node.get("geometry")
            if isinstance(geo, Node) and geo.type == "IndexedFaceSet":
                out.append(_face_set(geo, M, img, source))
            return
        if t == "IndexedFaceSet":
            out.append(_face_set(node, M, image, source))
            return
        kids = []
        for key in ("children", "choice", "level"):
            v = node.get(key)
            if isinstance(v, list):
                kids += v
            elif isinstance(v, Node):
                kids.append(v)
        for k in kids:
            walk(k, M, image)

    # count first, once per node however often it is used: a graph of shared nodes can
    # instance exponentially many shapes
    memo: dict[int, int] = {}

    def triangles(node) -> int:
        if not isinstance(node, Node):
            return 0
        if id(node) not in memo:
            if node.type == "IndexedFaceSet":
                v = node.get("coordIndex")
                v = v if isinstance(v, list) else []
                polygons = v.count(-1.0) + (1 if v and v[-1] != -1.0 else 0)
                n = max(0, len(v) - v.count(-1.0) - 2 * polygons)     # a fan per polygon
            elif node.type == "Shape":
                n = triangles(node.get("geometry"))
            else:
                n = sum(triangles(k) for key in ("children", "choice", "level")
                        for k in (node.get(key) if isinstance(node.get(key), list) else [node.get(key)]))
            memo[id(node)] = n
        return memo[id(node)]

    if sum(triangles(n) for n in nodes) > MAX_INSTANCED_TRIANGLES:
        first = next((n for n in nodes if isinstance(n, Node)), None)
        raise InputError(f"the scene graph instances more than {MAX_INSTANCED_TRIANGLES:,} triangles "
                         "(shared USE nodes)", source, first.line if first is not None else None)
    for n in nodes:
        walk(n, np.eye(4), None)
    return out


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


def _transform_matrix(node: Node, source) -> np.ndarray:
    """VRML97: T * C * R * SR * S * -SR * -C."""
    T = np.eye(4)
    T[:3, 3] = _vec(node, "translation", 3, [0, 0, 0], source)
    C = np.eye(4)
    C[:3, 3] = _vec(node, "center", 3, [0, 0, 0], source)
    R = _rotation(_vec(node, "rotation", 4, [0, 0, 1, 0], source))
    SR = _rotation(_vec(node, "scaleOrientation", 4, [0, 0, 1, 0], source))
    S = np.diag([*_vec(node, "scale", 3, [1, 1, 1], source), 1.0])
    Ci = np.eye(4)
    Ci[:3, 3] = -C[:3, 3]
    return T @ C @ R @ SR @ S @ SR.T @ Ci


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


def _index_list(owner, key, source) -> list[int] | None:
    v = owner.get(key)
    if v is None:
        return None
    v = [v] if isinstance(v, float) else v
    if not isinstance(v, list) or not all(isinstance(i, float) and i == int(i) for i in v):
        raise InputError(f"IndexedFaceSet.{key} must hold integers", source, owner.line)
    return [int(i) for i in v]


def _polygons(index: list[int]) -> list[list[int]]:
    polys, cur = [], []
    for i in index:
        if i < 0:
            if cur:
                polys.append(cur)
            cur = []
        else:
            cur.append(i)
    if cur:
        polys.append(cur)
    return polys


def _face_set(node: Node, M: np.ndarray, image, source) -> TriangleMesh:
    pos = _points(node, "coord", 3, node, source)
    uv = _points(node, "texCoord", 2, node, source)
    ci = _index_list(node, "coordIndex", source) or []
    ti = _index_list(node, "texCoordIndex", source)
    for key, index in (("coordIndex", ci), ("texCoordIndex", ti or [])):
        if any(i < -1 for i in index):
            raise InputError(f"{key} holds {min(index)}: an index is 0 or more, and -1 ends a polygon",
                             source, node.line)
    polys = _polygons(ci)
    tpolys = _polygons(ti) if ti is not None else None
    if tpolys is not None and (len(tpolys) != len(polys) or any(len(a) != len(b) for a, b in zip(polys, tpolys))):
        raise InputError("texCoordIndex does not match coordIndex polygon by polygon", source, node.line)
    tris, tuv = [], []
    for k, poly in enumerate(polys):
        if any(i >= len(pos) for i in poly):
            raise InputError(f"coordIndex refers to point {max(poly)} of {len(pos)}", source, node.line)
        tpoly = tpolys[k] if tpolys is not None else poly
        if len(uv) and any(i >= len(uv) for i in tpoly):
            raise InputError(f"texture index {max(tpoly)} is out of range ({len(uv)} coordinates)", source, node.line)
        if not node.get("ccw", True):
            poly, tpoly = poly[::-1], tpoly[::-1]
        for j in range(1, len(poly) - 1):                 # a fan
            tris.append((poly[0], poly[j], poly[j + 1]))
            tuv.append((tpoly[0], tpoly[j], tpoly[j + 1]))
    tri = np.asarray(tris, np.int64).reshape(-1, 3)
    p = pos @ M[:3, :3].T + M[:3, 3] if len(pos) else pos
    corner_uv = uv[np.asarray(tuv, np.int64).reshape(-1, 3)] if len(uv) and len(tri) else None
    return TriangleMesh(p, tri, corner_uv, image, node.line)
