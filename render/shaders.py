"""Loading the GLSL programs from the ``shaders/`` package data.

Shader files may pull in shared code with a line ``#include "name.glsl"`` (resolved
here, once per file; GLSL itself has no include).
"""
from __future__ import annotations

import functools
import re
from importlib import resources

import moderngl

from .context import RenderError

_INCLUDE = re.compile(r'^\s*#include\s+"([^"]+)"\s*$', re.M)


@functools.cache
def _read(name: str) -> str:
    try:
        return resources.files("mpeg4face.shaders").joinpath(name).read_text("utf-8")
    except FileNotFoundError:
        raise RenderError(f"shader {name} is missing from the installation") from None


@functools.cache
def shader_source(name: str) -> str:
    """Text of ``shaders/<name>.glsl`` with its includes expanded."""
    def expand(text: str, seen: tuple[str, ...]) -> str:
        def repl(m: re.Match) -> str:
            inc = m.group(1)
            if inc in seen:
                raise RenderError(f"shader include cycle: {' -> '.join(seen + (inc,))}")
            return expand(_read(inc), seen + (inc,))
        return _INCLUDE.sub(repl, text)
    return expand(_read(f"{name}.glsl"), (name,))


def load_program(ctx: moderngl.Context, vertex: str, fragment: str) -> moderngl.Program:
    """Compile and link ``<vertex>.glsl`` + ``<fragment>.glsl``."""
    try:
        return ctx.program(vertex_shader=shader_source(vertex), fragment_shader=shader_source(fragment))
    except moderngl.Error as exc:
        raise RenderError(f"shader program {vertex}+{fragment} failed to build: {exc}") from None
