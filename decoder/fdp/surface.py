"""Triangle surfaces read from files: calibration meshes (OBJ, VRML97 IndexedFaceSet).

A :class:`Surface` is plain data: positions, triangles, and optionally texture
coordinates per triangle corner with the texture image's path.  :func:`read_surface`
reads an OBJ or a ``.wrl`` file; :func:`surface_from_vrml` takes the nodes of an FDP's
``faceSceneGraph``.  Both check that the result is a usable surface: not empty, every
coordinate finite, no edge shared by more than two triangles, not flat; zero-area
triangles are dropped.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..face.mesh import fan_triangles, triangulate
from ..limits import MAX_COORDINATE, MAX_LINE_CHARS, MAX_MESH_FILE_BYTES, MAX_MTL_FILE_BYTES
from ..reading import read_input_file
from . import vrml
from .obj import parse_obj

#: distinct ``mtllib`` names of an OBJ looked for (each is a file system look-up; the
#: first that holds a ``map_Kd`` gives the texture)
MAX_OBJ_MATERIAL_LIBRARIES = 100

__all__ = ["Surface", "read_surface", "parse_surface", "surface_from_vrml", "check_surface"]


@dataclass
class Surface:
    positions: np.ndarray                  # (N, 3) float64, the file's units and frame
    triangles: np.ndarray                  # (T, 3) int64
    corner_uv: np.ndarray | None = None    # (T, 3, 2) texture coordinates (v up), or None
    image: str | None = None               # texture image path, or None
    source: str = "<memory>"

    @property
    def textured(self) -> bool:
        return self.corner_uv is not None and self.image is not None


def read_surface(path: str | os.PathLike) -> Surface:
    """An OBJ (``v``/``vt``/``f``; ``mtllib`` + ``map_Kd`` give the image) or a VRML97
    file whose ``IndexedFaceSet`` nodes make one surface."""
    path = os.fspath(path)
    data = read_input_file(path, "mesh file", MAX_MESH_FILE_BYTES)
    return parse_surface(data, path, os.path.splitext(path)[1], os.path.dirname(os.path.abspath(path)))


def parse_surface(data: bytes, source: str, kind: str, base_dir: str | None = None) -> Surface:
    """A surface from a mesh file's bytes; ``kind`` is its extension (``.obj``,
    ``.wrl``); texture names are relative to ``base_dir``."""
    ext = kind.lower()
    if ext == ".obj":
        return _from_obj(parse_obj(data, source, polygons=False), source, base_dir)
    if ext in (".wrl", ".vrml", ".bt", ".txt"):
        try:
            text = data.decode("utf-8", errors="strict")
        except UnicodeDecodeError:
            raise InputError("not a text VRML file", source) from None
        nodes = vrml.parse_nodes(vrml.tokenize(text, source, runs=True), source)
        return surface_from_vrml(nodes, source, base_dir)
    raise InputError("unknown mesh format (expected .obj or .wrl)", source)


def surface_from_vrml(nodes: list, source: str, base_dir: str | None = None) -> Surface:
    meshes = vrml.triangle_meshes(nodes, source)
    meshes = [m for m in meshes if len(m.triangles)]
    if not meshes:
        raise InputError("no IndexedFaceSet with faces in the scene graph", source)
    pos, tri, uv = [], [], []
    offset = 0
    textured = all(m.corner_uv is not None for m in meshes)
    images = {m.image for m in meshes if m.image}
    for m in meshes:
        pos.append(m.positions)
        tri.append(m.triangles + offset)
        offset += len(m.positions)
        if textured:
            uv.append(m.corner_uv)
    image = None
    if textured and images:
        image = sorted(images)[0]
        if base_dir and not os.path.isabs(image):
            image = os.path.join(base_dir, image)
    s = Surface(np.concatenate(pos), np.concatenate(tri), np.concatenate(uv) if textured else None, image, source)
    return check_surface(s)


def _from_obj(obj, path: str, base_dir: str | None) -> Surface:
    if obj.flat_faces is not None:                 # the faces in bulk, in group order
        corners, lengths, tcorners = obj.flat_faces
        tri = fan_triangles(corners, lengths)
        corner_uv = None
        if len(obj.texcoords) and len(tcorners) and tcorners.min() >= 0:
            tuv = fan_triangles(tcorners, lengths)
            corner_uv = obj.texcoords[tuv] if len(tuv) else None
    else:
        polys = [p for name in obj.groups for p in obj.groups[name]]
        tpolys = [t for name in obj.groups for t in obj.group_texcoords[name]]
        tri = triangulate(polys)
        corner_uv = None
        if len(obj.texcoords) and not any(t is None for tp in tpolys for t in tp):
            tuv = triangulate(tpolys)
            corner_uv = obj.texcoords[tuv] if len(tuv) else None
    image = _mtl_image(base_dir, obj.mtllibs) if corner_uv is not None and base_dir else None
    return check_surface(Surface(obj.positions, tri, corner_uv, image, path))


def _mtl_image(base: str, libs: list[str]) -> str | None:
    """The first ``map_Kd`` of the OBJ's ``mtllib`` files (a library that is not there
    leaves the mesh untextured; one that is not a small regular text file is an error)."""
    for lib in list(dict.fromkeys(libs))[:MAX_OBJ_MATERIAL_LIBRARIES]:
        path = os.path.join(base, lib)
        if not os.path.lexists(path):
            continue
        data = read_input_file(path, "material library", MAX_MTL_FILE_BYTES)
        text = data.decode("utf-8", errors="replace")
        for lineno, ln in enumerate(text.splitlines(), 1):
            if len(ln) > MAX_LINE_CHARS:
                raise InputError(f"line of {len(ln):,} characters; at most {MAX_LINE_CHARS:,} are accepted", path,
                                 lineno)
            parts = ln.split(None, 1)
            if parts and parts[0] == "map_Kd" and len(parts) > 1 and parts[1].split():
                name = parts[1].strip().split()[-1]
                return name if os.path.isabs(name) else os.path.join(base, os.path.dirname(lib), name)
    return None


def check_surface(s: Surface) -> Surface:
    """Validate (see the module docstring); returns the surface without zero-area triangles."""
    p, t = np.asarray(s.positions, float), np.asarray(s.triangles, np.int64)
    if len(p) == 0 or len(t) == 0:
        raise InputError("the mesh is empty (no vertices or no faces)", s.source)
    if not np.all(np.isfinite(p)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(p), axis=1))[0])
        raise InputError(f"vertex {bad + 1} has a coordinate that is not finite", s.source)
    if np.abs(p).max() > MAX_COORDINATE:
        bad = int(np.argmax(np.abs(p).max(axis=1)))
        raise InputError(f"vertex {bad + 1} has a coordinate beyond +-{MAX_COORDINATE:g}", s.source)
    if t.min() < 0 or t.max() >= len(p):
        raise InputError("a face refers to a vertex that does not exist", s.source)
    if s.corner_uv is not None and not np.all(np.isfinite(s.corner_uv)):
        raise InputError("a texture coordinate is not finite", s.source)
    area = np.linalg.norm(np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]]), axis=1)
    scale = np.ptp(p, axis=0).max()
    keep = area > 1e-12 * max(scale, 1e-30) ** 2
    t = t[keep]
    if len(t) == 0:
        raise InputError("every face of the mesh has zero area", s.source)
    e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    key = e[:, 0] * len(p) + e[:, 1]
    _, counts = np.unique(key, return_counts=True)
    if counts.max() > 2:
        k = int(np.unique(key)[np.argmax(counts)])
        raise InputError(f"not a surface: the edge between vertices {k // len(p) + 1} and {k % len(p) + 1} "
                         f"is shared by {counts.max()} faces (non-manifold)", s.source)
    used = np.unique(t)
    sv = np.linalg.svd(p[used] - p[used].mean(0), compute_uv=False)
    if sv[2] <= 1e-6 * sv[0]:
        raise InputError("the mesh is flat, not a face surface", s.source)
    uv = s.corner_uv[keep] if s.corner_uv is not None else None
    return Surface(p, t, uv, s.image, s.source)
