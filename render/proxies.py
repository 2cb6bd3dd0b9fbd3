"""GL objects for a head's proxies (hair, eyebrows, eyelashes): one static vertex buffer
per proxy holding each vertex's binding to the head (base triangle, barycentric weights,
offset, strand tangent and card normal in the triangle's frame), posed in the vertex
shader from the head's positions, uploaded once a frame as a float texture.  Drawn with
alpha to coverage under multisampling; without it, in two passes so that the cards' soft
alpha has no holes whatever the order: first every fragment opaque enough (alpha >= 0.5)
with depth written, then the thin fringe blended over it without."""
from __future__ import annotations

import moderngl
import numpy as np

from ..decoder.face.mesh import boundary_edges
from ..decoder.face.proxies import Look, Proxy, ProxySet
from .shaders import load_program

#: strands across one unit of texture u, per kind
STRANDS = {"hair": 220.0, "eyebrows": 260.0, "eyelashes": 700.0}
SHINE = {"hair": 1.0, "eyebrows": 0.3, "eyelashes": 0.2}
MIN_ALPHA = {"hair": 0.85, "eyebrows": 0.3, "eyelashes": 0.0}
WIDTH = {"hair": (0.55, 0.95), "eyebrows": (0.25, 0.55), "eyelashes": (0.3, 0.6)}
OPACITY = {"hair": 1.0, "eyebrows": 0.8, "eyelashes": 0.8}
ALPHA_CUT = 0.5
#: the cards are sorted again when the head's anchors have moved by this fraction of
#: its size relative to the camera (about a degree of head rotation)
SORT_TOLERANCE = 0.01
GL_SAMPLE_ALPHA_TO_COVERAGE = 0x809E
GL_SAMPLE_ALPHA_TO_ONE = 0x809F
#: coiled cuts: rings instead of strands (their cards run every way), and less shine
CURLY = {"afro01"}
#: hair cards face outwards: their backs are culled (half the layers software GL must
#: rasterise; brows and lashes are thin and stay two-sided)
CULL = {"hair": "back"}
#: texels per row of the head's positions texture
HEAD_TEXTURE_WIDTH = 1024
#: the texture unit of the head's positions (the head's atlas is on unit 0)
HEAD_TEXTURE_UNIT = 1
#: one drawn vertex: base triangle (3 int32), weights, offset, tangent, normal (3 float32
#: each), and 1 on the card's border (1 float32)
VERTEX_FORMAT = ("3i 3f 3f 3f 3f 1f", "in_refs", "in_weights", "in_offset", "in_tangent", "in_normal", "in_border")


class ProxyLayer:
    """The proxies of ``look`` on ``head`` (a HeadModel: the proxies are fitted to it, and
    its rest pose gives each drawn vertex's strand tangent and card normal, kept in its
    base triangle's frame so that a pose only rotates them)."""

    def __init__(self, ctx: moderngl.Context, look: Look, head):
        self.ctx = ctx
        self.look = look
        self.proxies: list[Proxy] = look.proxies(head)          # fitted to this head
        # linear RGB per proxy (photo colours, if any, come with the head's texture)
        self.colours = [tuple(float(c) for c in look.color_of(p, head.texture)) for p in self.proxies]
        self.set = ProxySet(self.proxies)
        self.program = load_program(ctx, "hair.vert", "hair.frag")
        n = head.n_vertices
        rows = -(-n // HEAD_TEXTURE_WIDTH)
        self._head_data = np.zeros((rows * HEAD_TEXTURE_WIDTH, 3), "f4")
        self.head_texture = ctx.texture((HEAD_TEXTURE_WIDTH, rows), 3, dtype="f4")
        self.head_texture.filter = (moderngl.NEAREST, moderngl.NEAREST)
        pos, frames = self.set.pose(head.positions)
        self._items = []
        for p, rng in zip(self.proxies, self.set.ranges):
            tangent, normal = _tangents(p, pos[rng])
            binding = np.empty((len(p.corner), 16), "f4")
            binding.view("i4")[:, 0:3] = p.refs[p.corner]
            binding[:, 3:6] = p.weights[p.corner]
            binding[:, 6:9] = p.offsets[p.corner]
            binding[:, 9:12] = np.einsum("dij,dj->di", frames[rng], tangent)
            binding[:, 12:15] = np.einsum("dij,dj->di", frames[rng], normal)
            binding[:, 15] = _on_border(p)
            static = ctx.buffer(binding.tobytes())
            uv = ctx.buffer(np.ascontiguousarray(p.uv, "f4").tobytes())
            # two index buffers: the triangles front to back (opaque pass) and back to
            # front (the blended fringe), written when the order changes
            ibos = tuple(ctx.buffer(np.ascontiguousarray(p.triangles, "i4").tobytes(), dynamic=True)
                         for _ in range(2))
            vaos = tuple(ctx.vertex_array(self.program, [(static, *VERTEX_FORMAT), (uv, "2f", "in_uv")],
                                          index_buffer=ibo, index_element_size=4, skip_errors=True)
                         for ibo in ibos)
            self._items.append((p, rng, static, uv, ibos, vaos))
        # a few head vertices far apart under the proxies: while they stay put relative to
        # the camera, the cards' depth order is kept (talking moves the jaw, not the scalp)
        refs = np.unique(np.concatenate([p.refs.ravel() for p in self.proxies])) if self.proxies \
            else np.zeros(1, int)
        rest = np.asarray(head.positions, float)[refs]
        self._anchors = refs[np.unique([rest[:, 0].argmin(), rest[:, 0].argmax(), rest[:, 1].argmax(),
                                        rest[:, 2].argmin(), rest[:, 2].argmax()])]
        span = float(np.ptp(rest, axis=0).max()) if len(rest) else 1.0
        self._order_tolerance = SORT_TOLERANCE * max(span, 1e-9)
        self._sorted_for = None                  # the anchors relative to the camera at the last sort
        self.sorts = 0                           # depth sorts done (the single-sampled path)
        self._head_positions = None
        self._scales = None
        self.set_positions(head.positions)

    def covers(self, triangles: np.ndarray) -> np.ndarray:
        """Which head ``triangles`` (T, 3) lie under the hair (each corner a vertex the
        hair is bound to): a mask (T,)."""
        under = np.zeros(int(np.max(triangles, initial=0)) + 1, bool)
        for p in self.proxies:
            if p.kind == "hair":
                refs = p.refs.ravel()
                under[refs[refs < len(under)]] = True
        return under[np.asarray(triangles)].all(axis=1)

    def scalp_tint(self, positions: np.ndarray, triangles: np.ndarray,
                   above: float | None = None) -> tuple[np.ndarray, tuple[float, float, float]]:
        """How much of the hair's colour each head vertex's skin takes, ``(N,)`` in
        [0, 1], and that colour (linear RGB): the scalp under the hair is dyed, as a scalp
        texture would be, so that a gap between cards shows hair-dark skin, not pink.
        Full under the hair, half a ring inside its border, none on it (``positions``,
        ``triangles``: the head's); only the scalp, above height ``above`` (model units:
        a cut that hangs over the face leaves the face its colour)."""
        hair = [p for p in self.proxies if p.kind == "hair"]
        n_vertices = len(positions)
        weight = np.zeros(n_vertices)
        if not hair:
            return weight, (0.0, 0.0, 0.0)
        under = np.zeros(n_vertices, bool)
        for p in hair:
            under[p.refs.ravel()] = True
        if above is not None:
            under &= np.asarray(positions)[:, 1] > above
        t = np.asarray(triangles)

        def erode(mask):
            # a vertex on a triangle that leaves the region is on its border
            out = mask.copy()
            out[t[~mask[t].all(axis=1)].ravel()] = False
            return out

        # the hair's border ring stays skin (cards bound there hang over the hairline),
        # the next ring takes half
        inner = erode(under)
        weight[inner] = 0.5
        weight[erode(inner)] = 1.0
        return weight, self.colours[self.proxies.index(hair[0])]

    def set_positions(self, head_positions: np.ndarray) -> None:
        """A new head pose: its vertices (N, 3), model units (the proxies are posed from
        them in the vertex shader)."""
        p = np.asarray(head_positions)
        self._head_data[:len(p)] = p
        self.head_texture.write(self._head_data)
        self._head_positions = p
        self._scales = [p_.scale(p) for p_ in self.proxies]

    def posed(self) -> np.ndarray:
        """The drawn vertices of every proxy on the last pose (D, 3), model units, stacked
        as :attr:`set` orders them (numpy: what the vertex shader computes)."""
        return self.set.pose(self._head_positions)[0]

    def draw(self, view: np.ndarray, proj: bytes, fringe: bool = True) -> None:
        """Draw into the bound framebuffer; ``view``: the camera's 4x4 view matrix.
        Multisampled: one pass, alpha to coverage (order independent: the scene draws it
        before the head, so that the depth test rejects the scalp under it early).
        Single-sampled: an opaque pass (alpha >= 0.5, depth written, front to back), then
        the fringe blended back to front without writing depth; ``fringe=False``: the
        hair's opaque pass alone, no sort (the brows and lashes, mostly fringe, keep
        theirs in the last order sorted)."""
        from .camera import gl_bytes

        ctx = self.ctx
        prog = self.program
        prog["u_view"].write(gl_bytes(view))
        prog["u_proj"].write(proj)
        prog["u_alpha_cut"].value = ALPHA_CUT
        eye = -np.asarray(view, float)[:3, :3].T @ np.asarray(view, float)[:3, 3]      # camera, model space
        ctx.disable(moderngl.CULL_FACE)
        ctx.enable(moderngl.DEPTH_TEST)
        coverage = ctx.fbo.samples > 1
        passes = (2,) if coverage else (0, 1)
        self.head_texture.use(location=HEAD_TEXTURE_UNIT)
        prog["u_head"].value = HEAD_TEXTURE_UNIT
        if not coverage and fringe:
            self._sort(eye)
        for pass_ in passes:
            prog["u_pass"].value = pass_
            if pass_ == 2:
                ctx.enable_direct(GL_SAMPLE_ALPHA_TO_COVERAGE)
                ctx.enable_direct(GL_SAMPLE_ALPHA_TO_ONE)
            if pass_ == 1:
                ctx.enable(moderngl.BLEND)
                # premultiplied result: colour over, coverage accumulated in alpha
                ctx.blend_func = (moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA, moderngl.ONE,
                                  moderngl.ONE_MINUS_SRC_ALPHA)
                ctx.fbo.depth_mask = False
            for (p, _, _, _, _, vaos), scale, colour in zip(self._items, self._scales, self.colours):
                if pass_ == 1 and not fringe and p.kind == "hair":
                    continue                    # small pictures: the hair's opaque cards only
                prog["u_scale"].value = float(scale)
                prog["u_color"].value = colour
                prog["u_strands"].value = STRANDS[p.kind]
                prog["u_shine"].value = SHINE[p.kind] * (0.3 if p.name in CURLY else 1.0)
                prog["u_min_alpha"].value = MIN_ALPHA[p.kind]
                prog["u_opacity"].value = OPACITY[p.kind]
                prog["u_width"].value = WIDTH[p.kind]
                prog["u_curl"].value = p.name in CURLY
                if CULL.get(p.kind):
                    ctx.enable(moderngl.CULL_FACE)
                    ctx.cull_face = CULL[p.kind]
                # the opaque pass front to back, the fringe back to front (alpha to
                # coverage needs no order: either buffer)
                vaos[1 if pass_ == 1 else 0].render(moderngl.TRIANGLES)
                ctx.disable(moderngl.CULL_FACE)
            if pass_ == 2:
                ctx.disable_direct(GL_SAMPLE_ALPHA_TO_COVERAGE)
                ctx.disable_direct(GL_SAMPLE_ALPHA_TO_ONE)
        ctx.fbo.depth_mask = True
        ctx.disable(moderngl.BLEND)
        ctx.cull_face = 'back'

    def _sort(self, eye: np.ndarray) -> None:
        """Order the cards' triangles by distance from ``eye`` (model space) for the
        two-pass path, unless the head has hardly moved relative to it since the last
        sort (then the order stands: one sort serves many frames and both passes)."""
        where = self._head_positions[self._anchors] - eye
        if self._sorted_for is not None and np.abs(where - self._sorted_for).max() <= self._order_tolerance:
            return
        posed = self.posed()
        for p, rng, _, _, ibos, _ in self._items:
            rel = posed[rng] - eye
            vd = np.einsum("ij,ij->i", rel, rel)
            order = np.argsort(vd[p.triangles].sum(axis=1))
            near_first = np.ascontiguousarray(p.triangles[order], "i4")
            ibos[0].write(near_first)
            ibos[1].write(np.ascontiguousarray(near_first[::-1]))
        self._sorted_for = where
        self.sorts += 1

    def release(self) -> None:
        for _, _, static, uv, ibos, vaos in self._items:
            for obj in (*vaos, static, uv, *ibos):
                obj.release()
        self.head_texture.release()
        self.program.release()


def _on_border(p: Proxy) -> np.ndarray:
    """1 for the drawn vertices on the border of the proxy's cards (an edge of one
    triangle only, counted on proxy vertices so that texture seams are no border), else 0."""
    border = np.zeros(p.n_vertices, bool)
    border[boundary_edges(p.corner[p.triangles]).ravel()] = True
    return border[p.corner].astype("f4")


def _tangents(p: Proxy, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit strand tangents (along texture v, dP/dv) and card normals of the drawn
    vertices ``pos`` (D, 3), averaged over the triangles around each."""
    t = p.triangles
    e1 = pos[t[:, 1]] - pos[t[:, 0]]
    e2 = pos[t[:, 2]] - pos[t[:, 0]]
    d1 = p.uv[t[:, 1]] - p.uv[t[:, 0]]
    d2 = p.uv[t[:, 2]] - p.uv[t[:, 0]]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    det = np.where(np.abs(det) < 1e-12, 1e-12, det)
    tangent = (e2 * d1[:, :1] - e1 * d2[:, :1]) / det[:, None]
    op = p.corner_operator()
    return _unit(op @ tangent), _unit(op @ np.cross(e1, e2))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-30)
