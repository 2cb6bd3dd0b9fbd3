"""Per-vertex ambient occlusion, baked once for the generic head with OpenGL depth maps.

For K directions spread evenly over the sphere the mesh is drawn orthographically into
a depth map, seen from that direction; a vertex (pushed a little along its normal) is
lit from a direction when nothing lies in front of it in that map.  The occlusion of a
vertex is the cosine-weighted fraction of the directions that reach it.
"""
from __future__ import annotations

import os
import sys

import moderngl
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from decoder.face.mesh import VertexNormals  # noqa: E402

VS = """#version 330 core
uniform mat4 u_mvp; in vec3 in_position;
void main() { gl_Position = u_mvp * vec4(in_position, 1.0); }"""
FS = """#version 330 core
out vec4 f; void main() { f = vec4(1.0); }"""


def fibonacci_sphere(k: int) -> np.ndarray:
    i = np.arange(k) + 0.5
    phi = np.arccos(1 - 2 * i / k)
    theta = np.pi * (1 + 5 ** 0.5) * i
    return np.c_[np.cos(theta) * np.sin(phi), np.cos(phi), np.sin(theta) * np.sin(phi)]


def _basis(d):
    up = np.array([0.0, 1.0, 0.0]) if abs(d[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(up, d)
    x /= np.linalg.norm(x)
    y = np.cross(d, x)
    return x, y


def bake_ambient_occlusion(positions: np.ndarray, triangles: np.ndarray, directions: int = 256,
                           resolution: int = 1024, push: float = 0.004,
                           occluders: np.ndarray | None = None) -> np.ndarray:
    """Occlusion of every vertex (normals from ``triangles``) by ``occluders``
    (default: the same triangles)."""
    ctx = moderngl.create_standalone_context(backend="egl")
    prog = ctx.program(vertex_shader=VS, fragment_shader=FS)
    vbo = ctx.buffer(positions.astype("f4").tobytes())
    occ = triangles if occluders is None else occluders
    ibo = ctx.buffer(occ.astype("i4").tobytes())
    vao = ctx.vertex_array(prog, [(vbo, "3f", "in_position")], index_buffer=ibo, index_element_size=4)
    depth = ctx.depth_texture((resolution, resolution))
    fbo = ctx.framebuffer(color_attachments=[ctx.renderbuffer((resolution, resolution))], depth_attachment=depth)
    normals = VertexNormals(triangles, len(positions))(positions.astype(np.float64), dtype=np.float64)
    centre = (positions.min(0) + positions.max(0)) / 2
    radius = float(np.linalg.norm(positions - centre, axis=1).max()) * 1.02
    p = positions.astype(np.float64) + push * normals
    lit = np.zeros(len(p))
    total = np.zeros(len(p))
    ctx.enable(moderngl.DEPTH_TEST)
    for d in fibonacci_sphere(directions):
        x, y = _basis(d)
        # view: rows x, y, d (camera looks along -d from outside), ortho in [-radius, radius]
        R = np.stack([x, y, d])
        t = -R @ centre
        view = np.eye(4)
        view[:3, :3] = R
        view[:3, 3] = t
        proj = np.diag([1 / radius, 1 / radius, -1 / radius, 1.0])
        mvp = proj @ view
        fbo.use()
        fbo.clear(depth=1.0)
        prog["u_mvp"].write(np.ascontiguousarray(mvp.T, dtype="f4").tobytes())
        vao.render()
        dm = np.frombuffer(depth.read(), dtype="f4").reshape(resolution, resolution)
        q = (mvp @ np.c_[p, np.ones(len(p))].T).T
        u = np.clip(((q[:, 0] + 1) / 2 * resolution).astype(int), 0, resolution - 1)
        v = np.clip(((q[:, 1] + 1) / 2 * resolution).astype(int), 0, resolution - 1)
        z = (q[:, 2] + 1) / 2
        w = np.clip(normals @ d, 0.0, None)
        visible = z <= dm[v, u] + 1e-4
        lit += w * visible
        total += w
    ctx.release()
    ao = np.where(total > 0, lit / np.maximum(total, 1e-9), 1.0)
    return ao.astype(np.float32)
