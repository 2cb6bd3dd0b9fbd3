"""GL objects for a head's proxies (hair, eyebrows, eyelashes): one vertex buffer per
proxy, updated from the head's pose each frame, drawn in two passes so that the cards'
soft alpha has no holes whatever the order: first every fragment opaque enough
(alpha >= 0.5) with depth written, then the thin fringe blended over it without."""
from __future__ import annotations

import moderngl
import numpy as np

from ..decoder.face.proxies import Look, Proxy
from .shaders import load_program

#: strands across one unit of texture u, per kind
STRANDS = {"hair": 220.0, "eyebrows": 180.0, "eyelashes": 300.0}
SHINE = {"hair": 1.0, "eyebrows": 0.3, "eyelashes": 0.2}
MIN_ALPHA = {"hair": 0.85, "eyebrows": 0.3, "eyelashes": 0.0}
OPACITY = {"hair": 1.0, "eyebrows": 0.8, "eyelashes": 0.6}
ALPHA_CUT = 0.5


class ProxyLayer:
    def __init__(self, ctx: moderngl.Context, look: Look):
        self.ctx = ctx
        self.look = look
        self.proxies: list[Proxy] = look.proxies()
        self.program = load_program(ctx, "hair.vert", "hair.frag")
        self._items = []
        for p in self.proxies:
            n = len(p.corner)
            data = np.zeros((n, 9), "f4")
            dyn = ctx.buffer(reserve=data.nbytes, dynamic=True)
            uv = ctx.buffer(np.ascontiguousarray(p.uv, "f4").tobytes())
            ibo = ctx.buffer(np.ascontiguousarray(p.triangles, "i4").tobytes())
            vao = ctx.vertex_array(self.program, [(dyn, "3f 3f 3f", "in_position", "in_tangent", "in_normal"),
                                                  (uv, "2f", "in_uv")], index_buffer=ibo, index_element_size=4,
                                   skip_errors=True)
            self._items.append((p, data, dyn, uv, ibo, vao, p.corner_operator()))

    def set_positions(self, head_positions: np.ndarray) -> None:
        """Pose every proxy on the head's vertices (N, 3), model units."""
        for p, data, dyn, _, _, _, op in self._items:
            pos = p.drawn_positions(head_positions)
            t = p.triangles
            e1 = pos[t[:, 1]] - pos[t[:, 0]]
            e2 = pos[t[:, 2]] - pos[t[:, 0]]
            d1 = p.uv[t[:, 1]] - p.uv[t[:, 0]]
            d2 = p.uv[t[:, 2]] - p.uv[t[:, 0]]
            det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
            det = np.where(np.abs(det) < 1e-12, 1e-12, det)
            # the strand runs along texture v: dP/dv
            tangent = (e2 * d1[:, :1] - e1 * d2[:, :1]) / det[:, None]
            normal = np.cross(e1, e2)
            data[:, 0:3] = pos
            data[:, 3:6] = _unit(op @ tangent)
            data[:, 6:9] = _unit(op @ normal)
            dyn.write(data)

    def draw(self, view: bytes, proj: bytes) -> None:
        """Both passes into the bound framebuffer (after the head's opaque parts)."""
        ctx = self.ctx
        prog = self.program
        prog["u_view"].write(view)
        prog["u_proj"].write(proj)
        prog["u_alpha_cut"].value = ALPHA_CUT
        ctx.disable(moderngl.CULL_FACE)
        ctx.enable(moderngl.DEPTH_TEST)
        for pass_ in (0, 1):
            prog["u_pass"].value = pass_
            if pass_ == 1:
                ctx.enable(moderngl.BLEND)
                # premultiplied result: colour over, coverage accumulated in alpha
                ctx.blend_func = (moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA, moderngl.ONE,
                                  moderngl.ONE_MINUS_SRC_ALPHA)
                ctx.fbo.depth_mask = False
            for p, _, _, _, _, vao, _ in self._items:
                prog["u_color"].value = tuple(float(c) for c in self.look.color_of(p))
                prog["u_strands"].value = STRANDS[p.kind]
                prog["u_shine"].value = SHINE[p.kind]
                prog["u_min_alpha"].value = MIN_ALPHA[p.kind]
                prog["u_opacity"].value = OPACITY[p.kind]
                vao.render(moderngl.TRIANGLES)
        ctx.fbo.depth_mask = True
        ctx.disable(moderngl.BLEND)

    def release(self) -> None:
        for _, _, dyn, uv, ibo, vao, _ in self._items:
            for obj in (vao, dyn, uv, ibo):
                obj.release()
        self.program.release()


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-30)
