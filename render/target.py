"""A render target: the multisampled framebuffer the head is drawn into, its resolved
single-sample copy with the backdrop composited under it, and read-back.

Offscreen rendering reads the resolved framebuffer; the window blits it to the screen.
Everything else is the same (one render path).
"""
from __future__ import annotations

import moderngl
import numpy as np

from .camera import Camera
from .context import check_gl_error
from .scene import EyeState, HeadScene


class RenderTarget:
    """``samples``: multisampling samples per pixel (0 or 1 = none)."""

    def __init__(self, ctx: moderngl.Context, size: tuple[int, int], samples: int = 4):
        self.ctx = ctx
        self.samples = min(samples, ctx.max_samples) if samples > 1 else 0
        self.size = (0, 0)
        self._fbos: list = []
        self.resize(size)

    def resize(self, size: tuple[int, int]) -> None:
        size = (max(1, int(size[0])), max(1, int(size[1])))
        if size == self.size:
            return
        self.release()
        self.size = size
        ctx = self.ctx
        self.multisampled = ctx.framebuffer(
            color_attachments=[ctx.renderbuffer(size, 4, samples=self.samples)],
            depth_attachment=ctx.depth_renderbuffer(size, samples=self.samples))
        if self.samples:
            # colour only: resolving the depth samples as well doubles the blit's cost on
            # software GL, and only :meth:`read_depth` wants them (resolved on demand)
            self.resolved = ctx.framebuffer(color_attachments=[ctx.renderbuffer(size, 4)])
        else:
            self.resolved = self.multisampled
        self._depth = None                       # the depth-only resolve target, made on demand
        # the backdrop, drawn once per size into a framebuffer like the target; each
        # frame starts as a copy of it (colour and cleared depth): cheaper than clearing
        # and shading the backdrop again on software GL
        self.backdrop = ctx.framebuffer(
            color_attachments=[ctx.renderbuffer(size, 4, samples=self.samples)],
            depth_attachment=ctx.depth_renderbuffer(size, samples=self.samples))
        self._backdrop_ready = False
        check_gl_error(ctx, "creating the render target")

    def render(self, scene: HeadScene, camera: Camera, eyes: EyeState | None = None) -> moderngl.Framebuffer:
        """Draw the scene; returns the resolved framebuffer holding the image."""
        if not self._backdrop_ready:
            self.backdrop.use()
            self.backdrop.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
            scene.draw_backdrop_under(self.size)
            self._backdrop_ready = True
        fbo = self.multisampled
        self.ctx.copy_framebuffer(fbo, self.backdrop)         # backdrop colour, depth 1
        fbo.use()
        scene.draw(camera, self.size, eyes, backdrop=False)
        if self.samples:
            self.ctx.copy_framebuffer(self.resolved, fbo)     # resolve the samples
        return self.resolved

    def read(self) -> np.ndarray:
        """The last image as ``(H, W, 3)`` uint8 sRGB, row 0 at the top."""
        data = self.resolved.read(components=3, alignment=1)
        w, h = self.size
        return np.frombuffer(data, dtype=np.uint8).reshape(h, w, 3)[::-1]

    def read_depth(self) -> np.ndarray:
        """Window depth of the last frame, ``(H, W)`` float32 in [0, 1], row 0 at the top."""
        source = self.resolved
        if self.samples:
            if self._depth is None:
                self._depth = self.ctx.framebuffer(color_attachments=[self.ctx.renderbuffer(self.size, 4)],
                                                   depth_attachment=self.ctx.depth_renderbuffer(self.size))
            self.ctx.copy_framebuffer(self._depth, self.multisampled)
            source = self._depth
        data = source.read(components=1, attachment=-1, dtype="f4")
        w, h = self.size
        return np.frombuffer(data, dtype="f4").reshape(h, w)[::-1]

    def release(self) -> None:
        if getattr(self, "multisampled", None) is not None:
            # bind the default framebuffer first: moderngl rebinds the previously bound
            # framebuffer after creating one, which must not be a deleted name
            self.ctx.detect_framebuffer(0).use()
        seen = set()
        for name in ("multisampled", "resolved", "backdrop", "_depth"):
            fbo = getattr(self, name, None)
            if fbo is not None and id(fbo) not in seen:
                seen.add(id(fbo))
                for att in list(fbo.color_attachments) + [fbo.depth_attachment]:
                    if att is not None:
                        att.release()
                fbo.release()
            setattr(self, name, None)


class TileTarget:
    """One tile of a picture made of tiles (the room): drawn into a framebuffer of its
    own (multisampled with ``samples``), resolved into a single-sample colour texture
    that the picture samples (scaled, when the tile is drawn at less than its size on
    screen).  Only a tile whose content changed is drawn and resolved again."""

    def __init__(self, ctx: moderngl.Context, size: tuple[int, int], samples: int = 0):
        self.ctx = ctx
        self.size = (max(1, int(size[0])), max(1, int(size[1])))
        self.samples = min(samples, ctx.max_samples) if samples > 1 else 0
        self.texture = ctx.texture(self.size, 4)
        self.texture.repeat_x = self.texture.repeat_y = False
        self._depth = ctx.depth_renderbuffer(self.size, samples=self.samples)
        if self.samples:
            self._colour = ctx.renderbuffer(self.size, 4, samples=self.samples)
            self.framebuffer = ctx.framebuffer(color_attachments=[self._colour], depth_attachment=self._depth)
            self.resolved = ctx.framebuffer(color_attachments=[self.texture])
        else:
            self._colour = None
            self.framebuffer = self.resolved = ctx.framebuffer(color_attachments=[self.texture],
                                                               depth_attachment=self._depth)
        check_gl_error(ctx, "creating a tile target")

    def resolve(self) -> None:
        """After drawing into :attr:`framebuffer`: the samples into :attr:`texture`."""
        if self.samples:
            self.ctx.copy_framebuffer(self.resolved, self.framebuffer)

    def release(self) -> None:
        self.ctx.detect_framebuffer(0).use()          # never leave a deleted name bound
        if self.resolved is not self.framebuffer:
            self.resolved.release()
        self.framebuffer.release()
        for obj in (self._colour, self._depth, self.texture):
            if obj is not None:
                obj.release()
