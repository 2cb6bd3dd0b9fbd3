"""Wavefront OBJ reading (positions, texture coordinates, polygons, groups).

Only what meshes for faces need: ``v``, ``vt``, ``vn``, ``f`` (with ``v``, ``v/vt``,
``v//vn``, ``v/vt/vn`` and negative indices), ``g``/``o`` groups, and the ``mtllib``
names.  Other statements (``usemtl``, ``s``, ``l``, ...) are ignored.  Errors name the
file and line; files, lines, vertices and faces are bounded (:mod:`..limits`).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..limits import MAX_LINE_CHARS, MAX_MESH_FILE_BYTES, MAX_MESH_TRIANGLES, MAX_MESH_VERTICES
from ..reading import read_input_file


@dataclass
class ObjMesh:
    positions: np.ndarray                    # (N, 3) float64
    texcoords: np.ndarray                    # (M, 2) float64, may be empty
    #: group name -> list of polygons, each a list of position indices (0-based)
    groups: dict[str, list[list[int]]] = field(default_factory=dict)
    #: group name -> list of polygons of texture-coordinate indices (or None per corner)
    group_texcoords: dict[str, list[list[int | None]]] = field(default_factory=dict)
    #: the material libraries named by ``mtllib``, as written
    mtllibs: list[str] = field(default_factory=list)


def read_obj(path: str | os.PathLike) -> ObjMesh:
    path = os.fspath(path)
    return parse_obj(read_input_file(path, "OBJ file", MAX_MESH_FILE_BYTES), path)


def parse_obj(data: bytes, path: str = "<bytes>") -> ObjMesh:
    """An OBJ from its bytes (UTF-8 text); ``path`` names it in errors."""
    try:
        lines = data.decode("utf-8", errors="strict").splitlines()
    except UnicodeDecodeError as exc:
        raise InputError(f"not a text OBJ file ({exc.reason} at byte {exc.start})", path) from None
    pos: list[tuple[float, float, float]] = []
    uv: list[tuple[float, float]] = []
    groups: dict[str, list[list[int]]] = {}
    guv: dict[str, list[list[int | None]]] = {}
    current = "default"
    libs: list[str] = []
    faces = 0
    for lineno, raw in enumerate(lines, 1):
        if len(raw) > MAX_LINE_CHARS:
            raise InputError(f"line of {len(raw):,} characters; at most {MAX_LINE_CHARS:,} are accepted", path, lineno)
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        tag = parts[0]
        try:
            if tag == "v":
                if len(parts) < 4:
                    raise ValueError("a vertex needs x y z")
                xyz = tuple(float(t) for t in parts[1:4])
                if not all(math.isfinite(c) for c in xyz):
                    raise ValueError("vertex coordinate is not finite")
                pos.append(xyz)  # type: ignore[arg-type]
                if len(pos) > MAX_MESH_VERTICES:
                    raise ValueError(f"more than {MAX_MESH_VERTICES:,} vertices")
            elif tag == "vt":
                if len(parts) < 2:
                    raise ValueError("a texture coordinate needs u [v]")
                u = float(parts[1])
                v = float(parts[2]) if len(parts) > 2 else 0.0
                if not (math.isfinite(u) and math.isfinite(v)):
                    raise ValueError("texture coordinate is not finite")
                uv.append((u, v))
                if len(uv) > MAX_MESH_VERTICES:
                    raise ValueError(f"more than {MAX_MESH_VERTICES:,} texture coordinates")
            elif tag in ("g", "o"):
                current = parts[1] if len(parts) > 1 else "default"
            elif tag == "mtllib" and len(parts) > 1:
                libs.append(line.split(None, 1)[1].strip())
            elif tag == "f":
                if len(parts) < 4:
                    raise ValueError("a face needs at least 3 corners")
                poly, tpoly = [], []
                for corner in parts[1:]:
                    fields = corner.split("/")
                    vi = _index(fields[0], len(pos), "vertex")
                    ti = _index(fields[1], len(uv), "texture coordinate") if len(fields) > 1 and fields[1] else None
                    poly.append(vi)
                    tpoly.append(ti)
                if len(set(poly)) < 3:
                    raise ValueError("degenerate face (fewer than 3 distinct vertices)")
                groups.setdefault(current, []).append(poly)
                guv.setdefault(current, []).append(tpoly)
                faces += len(poly) - 2
                if faces > MAX_MESH_TRIANGLES:
                    raise ValueError(f"more than {MAX_MESH_TRIANGLES:,} triangles")
        except ValueError as exc:
            raise InputError(str(exc), path, lineno) from None
    if not pos:
        raise InputError("no vertices", path)
    if not groups:
        raise InputError("no faces", path)
    return ObjMesh(np.asarray(pos, dtype=np.float64), np.asarray(uv, dtype=np.float64).reshape(-1, 2),
                   groups, guv, libs)


def _index(text: str, count: int, what: str) -> int:
    try:
        i = int(text)
    except ValueError:
        raise ValueError(f"bad {what} index {text!r}") from None
    if i > 0:
        i -= 1
    elif i < 0:
        i += count
    else:
        raise ValueError(f"{what} index 0 (OBJ indices start at 1)")
    if not 0 <= i < count:
        raise ValueError(f"{what} index {text} refers to a {what} not yet defined")
    return i


@dataclass
class ObjTexture:
    """Texture coordinates for :func:`format_obj`: ``uv`` (M, 2) in OBJ's convention
    (origin bottom-left, v up) and, per triangle corner, which of them it uses."""

    uv: np.ndarray                 # (M, 2)
    triangles: np.ndarray          # (T, 3) indices into uv, parallel to the mesh triangles
    mtllib: str                    # file name of the material library
    material: str = "face"


def format_obj(positions: np.ndarray, triangles: np.ndarray, groups: dict[str, tuple[int, int]],
               comment: str = "", texture: ObjTexture | None = None) -> str:
    """OBJ text: all vertices (and texture coordinates), then one ``g`` group of
    triangles per vertex range."""
    lines = []
    if comment:
        lines += [f"# {line}" for line in comment.splitlines()]
    if texture is not None:
        lines += [f"mtllib {texture.mtllib}"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in np.asarray(positions, float)]
    tri = np.asarray(triangles, np.int64)
    if texture is not None:
        lines += [f"vt {u:.6f} {v:.6f}" for u, v in np.asarray(texture.uv, float)]
        tuv = np.asarray(texture.triangles, np.int64)
    for name, (a, b) in groups.items():
        lines.append(f"g {name}")
        mask = (tri[:, 0] >= a) & (tri[:, 0] < b)
        sel = tri[mask] + 1
        if texture is None:
            lines += [f"f {i} {j} {k}" for i, j, k in sel]
        else:
            lines.append(f"usemtl {texture.material}")
            lines += [f"f {i}/{p} {j}/{q} {k}/{r}" for (i, j, k), (p, q, r) in zip(sel, tuv[mask] + 1)]
    return "\n".join(lines) + "\n"


def format_mtl(material: str, image_name: str) -> str:
    return (f"# mpeg4face material\nnewmtl {material}\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nd 1\nillum 1\n"
            f"map_Kd {image_name}\n")


def write_obj(path, positions, triangles, groups, comment: str = "", texture: ObjTexture | None = None) -> None:
    """Write an OBJ file atomically (see :func:`format_obj`)."""
    from ..atomic import atomic_output

    text = format_obj(positions, triangles, groups, comment, texture)
    with atomic_output(path, "w") as fh:
        fh.write(text)
