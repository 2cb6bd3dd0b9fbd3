"""The head scene: every GL object needed to draw a head, shared by all presentations.

A :class:`HeadScene` owns the vertex buffers and programs for one head on one context.
Each frame the decoder hands it new vertex positions (model units); the scene
recomputes the normals (numpy, vectorised), uploads both, and draws into whatever
framebuffer is bound: the offscreen one (``render.offscreen``) or a window's.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import moderngl
import numpy as np

from ..decoder.face.head import IRIS_COLOR, MATERIALS, MOUTH_SOLID_MATERIALS, HeadModel

#: the most points of the mouth's opening the shaders clip to (shaders/mouth_clip.glsl)
MOUTH_CLIP_MAX = 48
from ..decoder.face.proxies import Look
from .camera import Camera, gl_bytes
from .context import check_gl_error
from .proxies import ProxyLayer
from .refine import Refinement, skull_triangles
from .shaders import load_program

#: how far the scalp under the hair takes the hair's colour, and how much darker (the
#: roots' shadow)
SCALP_DYE = 0.9
SCALP_SHADE = 0.6
BACKGROUND_TOP = (0.36, 0.38, 0.42)       # sRGB
BACKGROUND_BOTTOM = (0.14, 0.15, 0.17)


@dataclass
class EyeState:
    """Per-frame eye shading: pupil radius as a multiple of the neutral pupil."""

    pupil_scale_l: float = 1.0
    pupil_scale_r: float = 1.0


class HeadScene:
    """GL objects for one head: three programs (skin and mouth parts, eyeballs, cornea)
    sharing one vertex layout, one dynamic buffer (positions + normals) and one static
    buffer (albedo, occlusion, material, eye direction, lip weight)."""

    def __init__(self, ctx: moderngl.Context, head: HeadModel, look: Look | None = None, smooth_skull: bool = True):
        self.ctx = ctx
        self.head = head
        # hair, eyebrows and eyelashes (``look``; None or a bare look: none)
        self.look = look
        # (none on a head of another topology: a substitute model from a foreign FDP)
        wears = look is not None and bool(look.proxies()) and look.fits(head)
        self.proxy_layer = ProxyLayer(ctx, look, head) if wears else None
        tex = head.texture
        self.textured = tex is not None
        self.programs = {
            "skin": load_program(ctx, "skin_tex.vert", "skin_tex.frag") if tex else
            load_program(ctx, "skin.vert", "skin.frag"),
            "eye": load_program(ctx, "head.vert", "eye.frag"),
            "cornea": load_program(ctx, "head.vert", "cornea.frag"),
        }
        self.background = load_program(ctx, "background.vert", "background.frag")
        # render vertices: the head's own, or (textured) copies split along texture seams
        self._gather = np.asarray(tex.vertex, np.int64) if tex else None
        src = self._gather if tex else slice(None)
        n = len(self._gather) if tex else head.n_vertices
        static = np.empty((n, 12), dtype="f4")
        static[:, 0:3] = head.albedo[src]
        if self.proxy_layer is not None and not tex:
            # the scalp under the hair dyed its colour (a photo already has its own)
            w, colour = self.proxy_layer.scalp_tint(head.positions, head.triangles, self._brow_top(head))
            static[:, 0:3] += (SCALP_DYE * w[:, None]) * (np.asarray(colour) * SCALP_SHADE - static[:, 0:3])
        static[:, 3] = head.ao[src]
        static[:, 4] = head.material[src]
        static[:, 5:9] = head.eye_dir[src]
        static[:, 9] = head.lip[src]
        static[:, 10:12] = tex.uv if tex else 0.0
        tri = np.asarray(head.triangles, dtype="i4")
        tri_material = head.material[tri[:, 0]]
        draw_tri = np.asarray(tex.triangles, dtype="i4") if tex else tri
        # the coarse skull is refined at draw time (render.refine): smooth outline
        self._n_base = n
        self.refinement = None
        skull = self._skull(head) if smooth_skull else np.zeros(0, np.int64)
        if len(skull) and self.proxy_layer is not None:
            # the hair's outline is the head's there: the skull under it needs no refining
            skull = skull[~self.proxy_layer.covers(tri[skull])]
        if len(skull):
            keys = self._gather if tex else np.arange(n)
            self.refinement = Refinement(draw_tri[skull], keys, n, tri)
            extra = self.refinement.average(static.astype(np.float64)).astype("f4")
            extra[:, 4] = MATERIALS["skin"]
            # its own compact buffers: software GL shades every vertex in an index range
            self._skull_vertices, local = np.unique(self.refinement.new_triangles, return_inverse=True)
            self._skull_tri = local.reshape(-1, 3).astype("i4")
            self._skull_static = ctx.buffer(np.concatenate([static, extra])[self._skull_vertices].tobytes())
            self._skull_data = np.empty((len(self._skull_vertices), 6), dtype="f4")
            # where each of its vertices comes from each frame: a draw vertex, or a new one
            sv = self._skull_vertices
            kept, new = np.flatnonzero(sv < n), np.flatnonzero(sv >= n)
            self._skull_sources = (kept, sv[kept], new, sv[new] - n)
            self._skull_dynamic = ctx.buffer(reserve=self._skull_data.nbytes, dynamic=True)
        self._static = ctx.buffer(static.tobytes())
        self._dynamic_data = np.empty((n, 6), dtype="f4")        # the draw vertices (the refined skull has its own)
        self._dynamic = ctx.buffer(reserve=self._dynamic_data.nbytes, dynamic=True)
        inside_mouth = np.isin(tri_material, MOUTH_SOLID_MATERIALS)
        groups = {
            "skin": ~inside_mouth & ~np.isin(tri_material, (MATERIALS["eye"], MATERIALS["cornea"])),
            "mouth": inside_mouth,
            "eye": tri_material == MATERIALS["eye"],
            "cornea": tri_material == MATERIALS["cornea"],
        }
        programs = {"skin": "skin", "mouth": "skin", "eye": "eye", "cornea": "cornea"}
        layout = [(self._dynamic, "3f 3f", "in_position", "in_normal"),
                  (self._static, "3f 1f 1f 4f 1f 2f", "in_albedo", "in_ao", "in_material", "in_eye", "in_lip",
                   "in_uv")]
        self._ibos = {}
        self._vaos = {}
        for name, mask in groups.items():
            if not mask.any():                   # a face without this part (a substitute model)
                continue
            self._ibos[name] = ctx.buffer(np.ascontiguousarray(draw_tri[mask], dtype="i4").tobytes())
            self._vaos[name] = ctx.vertex_array(self.programs[programs[name]], layout, index_buffer=self._ibos[name],
                                                index_element_size=4, skip_errors=True)
        self._vao_background = ctx.vertex_array(self.background, [])
        # the refined skull near the outline: an index buffer rewritten per frame
        self._skull_coarse = None
        if self.refinement is not None:
            self._skull_coarse = draw_tri[skull].astype(np.int64)
            self._ibos["skull"] = ctx.buffer(reserve=max(4, self._skull_tri.nbytes), dynamic=True)
            skull_layout = [(self._skull_dynamic, "3f 3f", "in_position", "in_normal"),
                            (self._skull_static, "3f 1f 1f 4f 1f 2f", "in_albedo", "in_ao", "in_material", "in_eye",
                             "in_lip", "in_uv")]
            self._vaos["skull"] = ctx.vertex_array(self.programs["skin"], skull_layout,
                                                   index_buffer=self._ibos["skull"], index_element_size=4,
                                                   skip_errors=True)
        self.atlas = None
        if tex:
            h, w = tex.atlas.shape[:2]
            # sRGB storage: samples (and their filtering) are linear
            self.atlas = ctx.texture((w, h), 3, np.ascontiguousarray(tex.atlas).tobytes(), internal_format=0x8C41)
            self.atlas.build_mipmaps()
            self.atlas.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
            self.atlas.repeat_x = self.atlas.repeat_y = False
            # no anisotropic filtering: llvmpipe's implementation can spin for minutes on a
            # sliver triangle under multisampling (seen on the speech sample, frame 24)
        self.positions = None
        self.set_positions(head.positions)
        check_gl_error(ctx, "creating the head scene")

    @staticmethod
    def _brow_top(head: HeadModel) -> float | None:
        """1 cm above the brows' tops (4.3, 4.4), model units: where the scalp may begin
        (None for a head without the feature points)."""
        try:
            fp = head.feature_point_positions()
            return max(fp["4.3"][1], fp["4.4"][1]) + 0.1
        except (KeyError, ValueError, IndexError):
            return None

    @staticmethod
    def _skull(head: HeadModel) -> np.ndarray:
        """The head triangles refined at draw time (none for a head without the generic
        head's feature points, such as a substitute model)."""
        try:
            fp = head.feature_point_positions()
            ear, front, hairline = fp["10.1"][1], fp["10.9"][2] + 0.15, fp["11.1"][1]
        except (KeyError, ValueError, IndexError):
            return np.zeros(0, np.int64)
        return skull_triangles(head.positions, head.triangles, head.material, MATERIALS["skin"], ear - 0.05, front,
                               hairline)

    def set_positions(self, positions: np.ndarray) -> None:
        """Upload a new pose: ``(N, 3)`` vertex positions in model units."""
        positions = np.asarray(positions)
        if positions.shape != (self.head.n_vertices, 3):
            raise ValueError(f"positions must be ({self.head.n_vertices}, 3), got {positions.shape}")
        d = self._dynamic_data
        nb = self._n_base
        if self._gather is None:
            d[:nb, 0:3] = positions
            d[:nb, 3:6] = self.head.normals(d[:nb, 0:3])
        else:
            d[:nb, 0:3] = positions[self._gather]
            d[:nb, 3:6] = self.head.normals(positions)[self._gather]
        self._dynamic.write(d)
        if self.refinement is not None:
            p_new, n_new = self.refinement.apply(d[:, 0:3], d[:, 3:6])
            kept, from_base, new, from_new = self._skull_sources
            self._skull_data[kept] = d[from_base]
            self._skull_data[new, 0:3] = p_new[from_new]
            self._skull_data[new, 3:6] = n_new[from_new]
            self._skull_dynamic.write(self._skull_data)
        self.positions = positions
        if self.proxy_layer is not None:
            self.proxy_layer.set_positions(positions)
        # teeth, gums and tongue cannot show through sealed lips (the cavity walls are
        # always drawn, so the sub-pixel seam between the lips still looks dark)
        self.mouth_visible = not self.head.lips_sealed(positions)

    def draw(self, camera: Camera, size: tuple[int, int], eyes: EyeState | None = None,
             backdrop: bool = True, origin: tuple[int, int] = (0, 0), fringe: bool = True) -> None:
        """Draw the head into the bound framebuffer (viewport = ``size`` pixels at
        ``origin``, from the bottom-left), then, with ``backdrop``, the studio backdrop
        behind it.  With ``backdrop=False`` the head is left over whatever the
        framebuffer was cleared to (clear to transparent black and use
        :meth:`draw_backdrop_under` after resolving: cheaper on software GL).
        ``fringe=False``: single-sampled, the hair's soft fringe is left out (its
        opaque cards only, without their depth sort: for small, fast pictures)."""
        ctx = self.ctx
        eyes = eyes or EyeState()
        w, h = size
        ctx.viewport = (int(origin[0]), int(origin[1]), w, h)
        view = gl_bytes(camera.view_matrix())
        proj = gl_bytes(camera.projection_matrix(w / h))
        for prog in self.programs.values():
            prog["u_view"].write(view)
            prog["u_proj"].write(proj)
        skin = self.programs["skin"]
        eye = self.programs["eye"]
        tex = self.head.texture
        if tex is None:
            skin["u_lip_color"].value = tuple(float(c) for c in self.head.lip_color)
        else:
            self.atlas.use(location=0)
            skin["u_atlas"].value = 0
            eye["u_atlas"].value = 0
            eye["u_eye_rect"].value = tuple(float(c) for c in tex.eye_rect)
            eye["u_eye_angles"].value = (tex.eye_theta_max, tex.eye_iris_angle, tex.eye_pupil_angle)
        eye["u_textured"].value = tex is not None
        r = self.head.eye_radius
        eye["u_iris_cos"].value = math.cos(math.asin(min(self.head.iris_radius / r, 1.0)))
        pupil = [min(self.head.pupil_radius * s / r, 0.999 * self.head.iris_radius / r)
                 for s in (eyes.pupil_scale_l, eyes.pupil_scale_r)]
        eye["u_pupil_cos"].value = tuple(math.cos(math.asin(max(x, 0.0))) for x in pupil)
        eye["u_iris_color"].value = IRIS_COLOR if tex is None else tuple(float(c) for c in tex.iris_color)
        # every part is a closed or outward-facing surface: back faces never show
        ctx.disable(moderngl.BLEND)
        ctx.enable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        ctx.depth_func = "<"
        # alpha to coverage (multisampled) is order independent: the hair goes first, so
        # that the depth test rejects the scalp and forehead under it early (the
        # two-pass blend of a single-sampled target must come last)
        hair_first = self.proxy_layer is not None and ctx.fbo.samples > 1
        if hair_first:
            self.proxy_layer.draw(camera.view_matrix(), proj, fringe)
            ctx.enable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        self._draw("skin")
        if self._skull_coarse is not None:
            d = self._dynamic_data
            near = self.refinement.silhouette_triangles(self._skull_coarse, d[:, 0:3], d[:, 3:6],
                                                        np.asarray(camera.position, np.float32))
            tri = self._skull_tri[near]
            if len(tri):
                self._ibos["skull"].write(np.ascontiguousarray(tri, "i4"))
                ctx.depth_func = "<="
                self._vaos["skull"].render(moderngl.TRIANGLES, vertices=3 * len(tri))
                ctx.depth_func = "<"
        if self.mouth_visible:
            clip = self.mouth_clip(camera, (w, h), origin)
            skin["u_clip_n"].value = len(clip)
            if len(clip):
                skin["u_clip"].write(np.ascontiguousarray(np.pad(clip, ((0, MOUTH_CLIP_MAX - len(clip)), (0, 0))),
                                                          "f4"))
            self._draw("mouth")
            skin["u_clip_n"].value = 0
        self._draw("eye")
        # the cornea adds its highlight over the eyeball, without writing depth
        fbo = ctx.fbo
        ctx.enable(moderngl.BLEND)
        ctx.blend_func = moderngl.ONE, moderngl.ONE
        fbo.depth_mask = False
        self._draw("cornea")
        fbo.depth_mask = True
        ctx.disable(moderngl.BLEND | moderngl.CULL_FACE)
        if self.proxy_layer is not None and not hair_first:
            self.proxy_layer.draw(camera.view_matrix(), proj, fringe)
        if backdrop:
            # at the far plane, last, so only uncovered pixels are shaded
            ctx.depth_func = "<="
            self._draw_backdrop()
            ctx.depth_func = "<"

    def mouth_clip(self, camera: Camera, size: tuple[int, int], origin: tuple[int, int] = (0, 0)) -> np.ndarray:
        """The mouth's opening (the inner lip contour of the current pose) in window
        pixels for a draw at ``size`` from ``origin``: ``(K, 2)``, K <= MOUTH_CLIP_MAX
        (empty: no clipping; a contour behind the camera, or none)."""
        loop = self.head.mouth_opening
        if not 3 <= len(loop) <= MOUTH_CLIP_MAX or self.positions is None:
            return np.zeros((0, 2), np.float32)
        w, h = size
        p = np.c_[np.asarray(self.positions, float)[loop], np.ones(len(loop))]
        clip = (camera.projection_matrix(w / h) @ camera.view_matrix() @ p.T).T
        if np.any(clip[:, 3] <= 1e-9):
            return np.zeros((0, 2), np.float32)
        ndc = clip[:, :2] / clip[:, 3:4]
        return np.c_[origin[0] + (ndc[:, 0] + 1) * 0.5 * w, origin[1] + (ndc[:, 1] + 1) * 0.5 * h].astype(np.float32)

    def _draw(self, group: str) -> None:
        vao = self._vaos.get(group)
        if vao is not None:
            vao.render(moderngl.TRIANGLES)

    def draw_backdrop_under(self, size: tuple[int, int]) -> None:
        """Composite the backdrop under the (premultiplied, alpha-covered) image in the
        bound single-sample framebuffer: out = image + backdrop * (1 - alpha)."""
        ctx = self.ctx
        ctx.viewport = (0, 0, *size)
        ctx.disable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        ctx.enable(moderngl.BLEND)
        ctx.blend_func = moderngl.ONE_MINUS_DST_ALPHA, moderngl.ONE
        self._draw_backdrop()
        ctx.disable(moderngl.BLEND)

    def _draw_backdrop(self) -> None:
        self.background["u_top"].value = BACKGROUND_TOP
        self.background["u_bottom"].value = BACKGROUND_BOTTOM
        self._vao_background.render(moderngl.TRIANGLES, vertices=3)

    def release(self) -> None:
        for obj in (*self._vaos.values(), *self._ibos.values(), self._vao_background,
                    self._static, self._dynamic, *self.programs.values(), self.background):
            obj.release()
        if self.atlas is not None:
            self.atlas.release()
        if self.proxy_layer is not None:
            self.proxy_layer.release()
        if self.refinement is not None:
            self._skull_static.release()
            self._skull_dynamic.release()
