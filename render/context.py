"""The one OpenGL context factory.

Headless rendering uses EGL (no X server needed: Mesa llvmpipe on a server, the GPU
driver on a desktop).  Windows get their context from glfw (``render.window``); both
paths hand a :class:`moderngl.Context` to the same scene code.
"""
from __future__ import annotations

import moderngl

from ..decoder.errors import Mpeg4FaceError

__all__ = ["RenderError", "create_headless_context", "check_gl_error", "REQUIRED_GL"]

REQUIRED_GL = 330


class RenderError(Mpeg4FaceError):
    """OpenGL is unavailable or failed."""


def create_headless_context(require: int = REQUIRED_GL) -> moderngl.Context:
    """A standalone OpenGL (3.3 core or newer) context through EGL.

    Raises :class:`RenderError` with the packages to install when EGL or a driver is
    missing.
    """
    errors = []
    for backend in ("egl", None):
        try:
            if backend:
                return moderngl.create_standalone_context(require=require, backend=backend)
            return moderngl.create_standalone_context(require=require)
        except Exception as exc:  # glcontext raises plain Exceptions
            errors.append(f"{backend or 'default'}: {exc}")
    raise RenderError("no headless OpenGL context could be created (" + "; ".join(errors) +
                      "). On Debian/Ubuntu install libegl1 libgl1-mesa-dri libegl-mesa0.")


def check_gl_error(ctx: moderngl.Context, where: str = "") -> None:
    """Raise :class:`RenderError` if OpenGL recorded an error."""
    err = ctx.error
    if err != "GL_NO_ERROR":
        raise RenderError(f"OpenGL error {err}{' after ' + where if where else ''}")
