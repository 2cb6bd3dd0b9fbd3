"""Headless rendering to numpy arrays (EGL), with multisampling resolved before read-back."""
from __future__ import annotations

import moderngl
import numpy as np

from ..decoder.errors import InputError
from ..decoder.face.head import HeadModel, load_generic_head
from .camera import Camera, frame_head
from .context import check_gl_error, create_headless_context
from .scene import EyeState, HeadScene
from .target import RenderTarget

MAX_SIZE = 8192


def parse_size(text: str) -> tuple[int, int]:
    """``"512x512"`` -> ``(512, 512)``, with a clear error for anything else."""
    try:
        w, h = (int(t) for t in text.lower().split("x"))
    except ValueError:
        raise InputError(f"size {text!r} is not WIDTHxHEIGHT (for example 512x512)", "--size") from None
    check_size((w, h))
    return w, h


def check_size(size: tuple[int, int]) -> None:
    w, h = size
    if not (1 <= w <= MAX_SIZE and 1 <= h <= MAX_SIZE):
        raise InputError(f"size {w}x{h} is out of range (each side 1..{MAX_SIZE} pixels)", "--size")


class OffscreenRenderer:
    """Renders a head into an offscreen multisampled framebuffer and returns pixels.

    >>> r = OffscreenRenderer((512, 512))
    >>> rgb = r.render()                    # (512, 512, 3) uint8, neutral head, front view
    >>> rgb = r.render(positions=pose, camera=r.camera("left"))
    """

    def __init__(self, size: tuple[int, int] = (512, 512), samples: int = 4,
                 head: HeadModel | None = None, ctx: moderngl.Context | None = None, look=None):
        check_size(size)
        self.size = (int(size[0]), int(size[1]))
        self.ctx = ctx or create_headless_context()
        limit = self.ctx.info.get("GL_MAX_RENDERBUFFER_SIZE", MAX_SIZE)
        if max(self.size) > limit:
            raise InputError(f"size {self.size[0]}x{self.size[1]} exceeds this OpenGL's limit of {limit}", "--size")
        self.head = head or load_generic_head()
        self.scene = HeadScene(self.ctx, self.head, look)           # look: hair, brows, lashes (decoder.face.proxies.Look)
        self.target = RenderTarget(self.ctx, self.size, samples)
        self.samples = self.target.samples

    def camera(self, view: str = "front") -> Camera:
        return frame_head(self.head.positions, view)

    def render(self, positions: np.ndarray | None = None, camera: Camera | None = None,
               view: str = "front", eyes: EyeState | None = None) -> np.ndarray:
        """One frame as an ``(H, W, 3)`` uint8 sRGB array (row 0 at the top)."""
        if positions is not None:
            self.scene.set_positions(positions)
        self.target.render(self.scene, camera or self.camera(view), eyes)
        img = self.target.read()
        check_gl_error(self.ctx, "rendering")
        return img

    def render_values(self, values, rig, camera: Camera | None = None):
        """Frames of FAP values: for each ``(68,)`` row of ``values`` (FAP units, as
        resolved), ``rig`` poses the head and the frame is rendered; yields ``(H, W, 3)``
        uint8 arrays."""
        camera = camera or self.camera()
        for v in values:
            pose = rig.pose(v)
            yield self.render(positions=pose.positions, camera=camera, eyes=EyeState(*pose.pupil_scale))

    def read_depth(self) -> np.ndarray:
        """Window depth of the last frame, ``(H, W)`` float32 in [0, 1], row 0 at the top."""
        return self.target.read_depth()

    def release(self) -> None:
        self.scene.release()
        self.target.release()
