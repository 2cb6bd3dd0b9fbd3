"""The teleconference picture: every other participant's head in a tile (up to 9),
with a name label, a talking indicator, the stream's health (bit rate, latency,
drops) and "connection lost" when its data stopped.

:class:`RoomCanvas` draws a room into a render target (headless: frames for a video,
screenshots); :class:`RoomWindow` shows it in a glfw window.  Both draw participants
through :class:`~.embed.ParticipantRenderer`, the embedding API's own path.
"""
from __future__ import annotations

import json
import time

import moderngl
import numpy as np

from ..decoder.atomic import atomic_output
from .context import check_gl_error
from .embed import ParticipantRenderer
from .hud import Hud
from .image_io import save_png
from .target import RenderTarget

__all__ = ["tile_layout", "RoomCanvas", "RoomWindow", "MAX_TILES"]

MAX_TILES = 9
TALKING_BOX = (30, 150, 70, 210)
LOST_BOX = (170, 30, 30, 220)


def tile_layout(n: int, size: tuple[int, int]) -> list[tuple[int, int, int, int]]:
    """Viewports ``(x, y, w, h)`` (from the bottom-left) for ``n`` tiles, row by row from
    the top: 1, 2 side by side, 2x2, 3x2, 3x3."""
    n = max(1, min(n, MAX_TILES))
    cols = 1 if n == 1 else 2 if n <= 4 else 3
    rows = -(-n // cols)
    w, h = size
    tw, th = w // cols, h // rows
    out = []
    for i in range(n):
        r, c = divmod(i, cols)
        out.append((c * tw, h - (r + 1) * th, tw, th))
    return out


def _health_line(h) -> str:
    lat = f"{h.latency_p95_ms:.0f} ms" if h.latency_p95_ms is not None else "-"
    return f"{h.bit_rate / 1000:.2f} kbit/s  p95 {lat}  lost {h.lost}"


class RoomCanvas:
    """Draws a room's participants into a multisampled target of ``size`` pixels."""

    def __init__(self, ctx: moderngl.Context, size: tuple[int, int], samples: int = 4):
        self.ctx = ctx
        self.target = RenderTarget(ctx, size, samples)
        self.faces = ParticipantRenderer(ctx)
        self._labels: dict[tuple, Hud] = {}
        self._shown: dict[str, int | None] = {}

    @property
    def size(self) -> tuple[int, int]:
        return self.target.size

    def _label(self, key: tuple, lines: list[str], box, font: int = 14) -> Hud:
        hud = self._labels.get(key)
        if hud is None or hud.box != box:
            if hud is not None:
                hud.release()
            hud = self._labels[key] = Hud(self.ctx, font, box=box)
        hud.set_text(lines)
        return hud

    def draw(self, views: list, title: str | None = None) -> moderngl.Framebuffer:
        """Draw the tiles, then the labels; returns the resolved framebuffer."""
        t = self.target
        ms = t.multisampled
        ms.use()
        ms.clear(0.08, 0.08, 0.1, 1.0, depth=1.0)
        views = views[:MAX_TILES]
        rects = tile_layout(len(views), t.size)
        for view, rect in zip(views, rects):
            self.faces.draw(view, (rect[0] + 1, rect[1] + 1, rect[2] - 2, rect[3] - 2), framebuffer=ms)
        if t.samples:
            self.ctx.copy_framebuffer(t.resolved, ms)
        t.resolved.use()
        w, h = t.size
        present = set()
        for view, (x, y, tw, th) in zip(views, rects):
            present.add(view.name)
            hl = view.health
            talking = hl.talking and hl.state == "live"
            name = self._label((view.name, "name"), [view.name + ("  speaking" if talking else "")],
                               TALKING_BOX if talking else (0, 0, 0, 150), 16)
            name.draw((w, h), at=(x + 8, h - (y + th) + 8))
            stats = self._label((view.name, "stats"), [_health_line(hl)], (0, 0, 0, 120), 12)
            stats.draw((w, h), at=(x + 8, h - y - stats.size[1] - 8))
            if hl.state in ("lost", "timeout"):
                lost = self._label((view.name, "lost"), ["connection lost"], LOST_BOX, 18)
                lw, lh = lost.size
                lost.draw((w, h), at=(x + (tw - lw) // 2, h - y - th // 2 - lh // 2))
        if not views:
            wait = self._label(("", "empty"), ["waiting for participants"], (0, 0, 0, 150), 18)
            ww, wh = wait.size
            wait.draw((w, h), at=((w - ww) // 2, (h - wh) // 2))
        if title:
            bar = self._label(("", "title"), [title], (0, 0, 0, 120), 12)
            bar.draw((w, h), at=(w - bar.size[0] - 8, 8))
        for key in [k for k in self._labels if k[0] and k[0] not in present]:
            self._labels.pop(key).release()
        for name in [n for n in self.faces.names() if n not in present]:
            self.faces.forget(name)
        check_gl_error(self.ctx, "drawing the room")
        return t.resolved

    def newly_shown(self, views: list) -> list[tuple[str, int]]:
        """(name, frame) of the views whose frame changed since the last call."""
        out = []
        for v in views:
            if v.frame is not None and self._shown.get(v.name) != v.frame:
                out.append((v.name, v.frame))
            self._shown[v.name] = v.frame
        return out

    def read(self) -> np.ndarray:
        return self.target.read()

    def release(self) -> None:
        for hud in self._labels.values():
            hud.release()
        self._labels.clear()
        self.faces.release()
        self.target.release()


class RoomWindow:
    """A glfw window showing a :class:`~mpeg4face.decoder.receiver.Receiver`'s room."""

    def __init__(self, size=(960, 720), samples: int = 4, title: str = "mpeg4face room"):
        import glfw

        from .window import open_window

        self.window, self.ctx = open_window(size, title)
        self.canvas = RoomCanvas(self.ctx, glfw.get_framebuffer_size(self.window), samples)
        self.title = title

    def run(self, receiver, exclude: str | None = None, exit_after: float | None = None,
            screenshot: str | None = None, status_file: str | None = None, fps: float = 60.0,
            stop=None) -> dict:
        """Show the room until the window closes, ``exit_after`` seconds pass or
        ``stop()`` is true; ``exclude``: our own name (not shown)."""
        import glfw

        start = time.perf_counter()
        frames = 0
        shown_counts: dict[str, int] = {}
        while True:
            glfw.poll_events()
            size = glfw.get_framebuffer_size(self.window)
            if tuple(size) != self.canvas.size and min(size) > 0:
                self.canvas.target.resize(size)
            views = [v for v in receiver.views() if v.name != exclude]
            fbo = self.canvas.draw(views, self.title)
            self.ctx.copy_framebuffer(self.ctx.screen, fbo)
            glfw.swap_buffers(self.window)
            now = time.time()
            for name, frame in self.canvas.newly_shown(views):
                receiver.presented(name, frame, now)
                shown_counts[name] = shown_counts.get(name, 0) + 1
            frames += 1
            elapsed = time.perf_counter() - start
            if glfw.window_should_close(self.window) or (exit_after is not None and elapsed >= exit_after) \
                    or (stop is not None and stop()):
                break
            delay = start + frames / fps - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        status = {"presented": frames, "seconds": time.perf_counter() - start, "tiles": len(views),
                  "names": [v.name for v in views], "frames_shown": shown_counts,
                  "states": {v.name: v.health.state for v in views}}
        if screenshot:
            save_png(screenshot, self.canvas.read())
        if status_file:
            with atomic_output(status_file, "w") as fh:
                json.dump(status, fh, indent=1)
        return status

    def close(self) -> None:
        import glfw

        self.canvas.release()
        glfw.destroy_window(self.window)
        glfw.terminate()
