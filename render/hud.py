"""The player's on-screen overlay: a few lines of text in a translucent box."""
from __future__ import annotations

import moderngl
import numpy as np
from PIL import Image, ImageDraw, ImageFont

from .shaders import load_program


class Hud:
    def __init__(self, ctx: moderngl.Context, font_size: int = 14, colour=(255, 255, 255, 255),
                 box=(0, 0, 0, 150)):
        self.ctx = ctx
        self.colour, self.box = tuple(colour), tuple(box)
        self.program = load_program(ctx, "hud.vert", "hud.frag")
        self.vao = ctx.vertex_array(self.program, [])
        self.font = ImageFont.load_default(size=font_size)
        self.texture: moderngl.Texture | None = None
        self._text = None

    def set_text(self, lines: list[str]) -> None:
        text = "\n".join(lines)
        if text == self._text:
            return
        self._text = text
        probe = ImageDraw.Draw(Image.new("RGBA", (1, 1)))
        left, top, right, bottom = probe.multiline_textbbox((0, 0), text, font=self.font, spacing=3)
        w, h = right + 16, bottom + 12
        img = Image.new("RGBA", (w, h), self.box)
        ImageDraw.Draw(img).multiline_text((8, 5), text, font=self.font, fill=self.colour, spacing=3)
        a = np.asarray(img).astype(np.float32)
        a[..., :3] *= a[..., 3:4] / 255.0          # premultiply
        data = np.ascontiguousarray(a.astype(np.uint8))
        if self.texture is None or self.texture.size != (w, h):
            if self.texture is not None:
                self.texture.release()
            self.texture = self.ctx.texture((w, h), 4)
            self.texture.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self.texture.write(data.tobytes())

    @property
    def size(self) -> tuple[int, int]:
        return self.texture.size if self.texture is not None else (0, 0)

    def draw(self, viewport: tuple[int, int], margin: int = 10, at: tuple[int, int] | None = None) -> None:
        """Draw the box ``margin`` pixels from the top-left corner of the framebuffer
        (``viewport`` pixels), or with its top-left corner ``at`` (x, y) pixels from there."""
        if self.texture is None:
            return
        vw, vh = viewport
        w, h = self.texture.size
        ax, ay = (margin, margin) if at is None else at
        x0, y1 = -1.0 + 2.0 * ax / vw, 1.0 - 2.0 * ay / vh
        x1, y0 = x0 + 2.0 * w / vw, y1 - 2.0 * h / vh
        self.program["u_rect"].value = (x0, y0, x1, y1)
        self.ctx.viewport = (0, 0, vw, vh)
        self.ctx.disable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        self.ctx.enable(moderngl.BLEND)
        self.ctx.blend_func = moderngl.ONE, moderngl.ONE_MINUS_SRC_ALPHA
        self.texture.use(0)
        self.vao.render(moderngl.TRIANGLE_STRIP, vertices=4)
        self.ctx.disable(moderngl.BLEND)

    def release(self) -> None:
        if self.texture is not None:
            self.texture.release()
        self.vao.release()
        self.program.release()
