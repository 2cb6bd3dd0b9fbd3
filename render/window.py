"""The interactive player window (glfw): real-time playback of a FAP session.

The window owns a glfw OpenGL 3.3 core context; drawing goes through the same
:class:`~.scene.HeadScene` and :class:`~.target.RenderTarget` as headless rendering
(4x multisampled, resolved, then blitted to the window).  A 3D frame is rendered only
when something changed (a new stream frame, the camera, the window size); the window is
refreshed at up to 60 Hz in between.
"""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass

import glfw
import moderngl

from ..decoder.atomic import atomic_output
from ..decoder.session import Playback, PoseSource
from .camera import frame_head
from .context import RenderError, check_gl_error
from .controls import KEYS_HELP  # noqa: F401  (re-exported)
from .hud import Hud
from .image_io import save_png
from .scene import EyeState, HeadScene
from .target import RenderTarget

PRESETS = {glfw.KEY_1: "front", glfw.KEY_2: "left", glfw.KEY_3: "right", glfw.KEY_4: "three-quarter"}
PRESENT_HZ = 75.0          # refresh cap: a 3D frame is drawn only when something changed


def open_window(size: tuple[int, int], title: str):
    """A glfw window with an OpenGL 3.3 core context: ``(window, moderngl context)``;
    :class:`RenderError` when there is no display or no such OpenGL."""
    glfw.ERROR_REPORTING = "ignore"          # failures are reported as RenderError below
    if not glfw.init():
        display = os.environ.get("DISPLAY")
        why = _glfw_error()
        raise RenderError("cannot open a window: no display" + (f" ({display}{why})" if display else
                          " (DISPLAY is not set; run under xvfb-run or on a desktop)"))
    glfw.window_hint(glfw.CONTEXT_VERSION_MAJOR, 3)
    glfw.window_hint(glfw.CONTEXT_VERSION_MINOR, 3)
    glfw.window_hint(glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE)
    glfw.window_hint(glfw.OPENGL_FORWARD_COMPAT, True)
    glfw.window_hint(glfw.DEPTH_BITS, 0)      # drawing happens in the render target
    glfw.window_hint(glfw.STENCIL_BITS, 0)
    window = glfw.create_window(int(size[0]), int(size[1]), title, None, None)
    if not window:
        why = _glfw_error()
        glfw.terminate()
        raise RenderError(f"cannot open an OpenGL 3.3 core window on this display{why.replace(': ', ' (', 1)}"
                          f"{')' if why else ''}")
    glfw.make_context_current(window)
    glfw.swap_interval(0)
    return window, moderngl.create_context(require=330)


def _glfw_error() -> str:
    """``": what glfw said"`` about its last error ("" if nothing)."""
    try:
        code, text = glfw.get_error()
    except Exception:                        # noqa: BLE001 - an old glfw binding
        return ""
    if not code:
        return ""
    text = text.decode("utf-8", "replace") if isinstance(text, bytes) else str(text or "")
    return f": {text or f'glfw error {code:#x}'}"


@dataclass
class PlayerResult:
    presented: int
    rendered: int
    seconds: float
    status: dict


class PlayerWindow:
    def __init__(self, head, size=(800, 800), samples: int = 4, title: str = "mpeg4face", view: str = "front",
                 look=None):
        self.window, self.ctx = open_window(size, title)
        self.head = head
        self.scene = HeadScene(self.ctx, head, look)      # look: hair, brows, lashes (decoder.face.proxies.Look)
        self.target = RenderTarget(self.ctx, glfw.get_framebuffer_size(self.window), samples)
        self.hud = Hud(self.ctx)
        self.hud_visible = True
        self.view = view
        self.home_camera = frame_head(head.positions, view)
        self.camera = self.home_camera
        self.dirty = True
        self.quit = False
        self.keys: list[str] = []
        self.events: list[list] = []          # (action, state after it), for scripted checks
        self._drag = None
        self._actions: list[tuple] = []
        glfw.set_key_callback(self.window, self._on_key)
        glfw.set_char_callback(self.window, self._on_char)
        glfw.set_mouse_button_callback(self.window, self._on_mouse_button)
        glfw.set_cursor_pos_callback(self.window, self._on_cursor)
        glfw.set_scroll_callback(self.window, self._on_scroll)
        glfw.set_framebuffer_size_callback(self.window, self._on_resize)
        glfw.set_window_close_callback(self.window, lambda w: self._actions.append(("quit",)))
        check_gl_error(self.ctx, "opening the window")

    # ---- input (glfw callbacks only queue actions) -------------------------------------
    def _on_key(self, win, key, scancode, action, mods):
        if action not in (glfw.PRESS, glfw.REPEAT):
            return
        name = glfw.get_key_name(key, scancode) or {glfw.KEY_SPACE: "space", glfw.KEY_LEFT: "left",
                                                     glfw.KEY_RIGHT: "right", glfw.KEY_HOME: "home",
                                                     glfw.KEY_ESCAPE: "escape"}.get(key, str(key))
        self.keys.append(name)
        if action == glfw.REPEAT and key not in (glfw.KEY_LEFT, glfw.KEY_RIGHT):
            return
        if key == glfw.KEY_SPACE:
            self._actions.append(("pause",))
        elif key == glfw.KEY_RIGHT:
            self._actions.append(("step", 1))
        elif key == glfw.KEY_LEFT:
            self._actions.append(("step", -1))
        elif key == glfw.KEY_HOME:
            self._actions.append(("restart",))
        elif key in PRESETS:
            self._actions.append(("view", PRESETS[key]))
        elif key == glfw.KEY_R:
            self._actions.append(("reset",))
        elif key == glfw.KEY_S:
            self._actions.append(("screenshot",))
        elif key == glfw.KEY_F:
            self._actions.append(("hud",))
        elif key in (glfw.KEY_Q, glfw.KEY_ESCAPE):
            self._actions.append(("quit",))

    def _on_char(self, win, codepoint):
        # + and - arrive as characters, whichever keys (main or keypad) typed them
        if chr(codepoint) == "+":
            self._actions.append(("faster",))
        elif chr(codepoint) == "-":
            self._actions.append(("slower",))

    def _on_mouse_button(self, win, button, action, mods):
        if button == glfw.MOUSE_BUTTON_LEFT:
            self._drag = glfw.get_cursor_pos(win) if action == glfw.PRESS else None

    def _on_cursor(self, win, x, y):
        if self._drag is not None:
            dx, dy = x - self._drag[0], y - self._drag[1]
            self._drag = (x, y)
            self._actions.append(("orbit", -dx * 0.01, dy * 0.01))

    def _on_scroll(self, win, dx, dy):
        self._actions.append(("zoom", 0.9 ** dy))

    def _on_resize(self, win, w, h):
        self._actions.append(("resize", w, h))

    # ---- actions -------------------------------------------------------------------
    def _apply(self, action, playback: Playback):
        kind = action[0]
        self._apply_one(action, playback)
        if kind not in ("orbit", "zoom", "resize"):
            playback.update()
            self.events.append([kind, playback.index, self.view, playback.clock.running, playback.clock.speed])

    def _apply_one(self, action, playback: Playback):
        kind = action[0]
        if kind == "pause":
            playback.toggle_pause()
        elif kind == "step":
            playback.step(action[1])
        elif kind == "restart":
            playback.restart()
        elif kind == "faster":
            playback.faster()
        elif kind == "slower":
            playback.slower()
        elif kind == "view":
            self.view = action[1]
            self.camera = frame_head(self.head.positions, self.view)
            self.dirty = True
        elif kind == "reset":
            self.camera = self.home_camera
            self.dirty = True
        elif kind == "orbit":
            self.camera = self.camera.orbit(action[1], action[2])
            self.dirty = True
        elif kind == "zoom":
            self.camera = self.camera.zoom(action[1])
            self.dirty = True
        elif kind == "resize":
            if action[1] > 0 and action[2] > 0:
                self.target.resize((action[1], action[2]))
                self.dirty = True
        elif kind == "screenshot":
            path = time.strftime("mpeg4face-%Y%m%d-%H%M%S.png")
            save_png(path, self.target.read())
            print(f"mpeg4face: saved {path}")
        elif kind == "hud":
            self.hud_visible = not self.hud_visible
        elif kind == "quit":
            self.quit = True

    # ---- the loop ----------------------------------------------------------------------
    def run(self, playback: Playback, poses: PoseSource, exit_after: float | None = None,
            screenshot: str | None = None, status_file: str | None = None,
            turntable: float = 0.0) -> PlayerResult:
        """Play until quit (or ``exit_after`` seconds); ``turntable`` orbits the camera
        by that many degrees per second."""
        start = time.perf_counter()
        presented = rendered = 0
        last_fps_t, last_presented, last_rendered = start, 0, 0
        present_fps = render_fps = 0.0
        next_present = start
        # the first frame is drawn before the clock starts, so playback begins on time
        index, _ = playback.update()
        pose = poses.pose(index)
        self.scene.set_positions(pose.positions)
        self.target.render(self.scene, self.camera, EyeState(*pose.pupil_scale))
        self.ctx.finish()
        start = next_present = time.perf_counter()
        last_fps_t = start
        playback.clock.resume()
        last_loop = time.perf_counter()
        while not self.quit:
            glfw.poll_events()
            actions, self._actions = self._actions, []
            for a in actions:
                self._apply(a, playback)
            index, changed = playback.update()
            loop_now = time.perf_counter()
            if turntable:
                self.camera = self.camera.orbit(math.radians(turntable) * (loop_now - last_loop), 0.0)
                self.dirty = True
            last_loop = loop_now
            if changed or self.dirty:
                pose = poses.pose(index)
                self.scene.set_positions(pose.positions)
                self.target.render(self.scene, self.camera, EyeState(*pose.pupil_scale))
                rendered += 1
                self.dirty = False
            w, h = self.target.size
            self.ctx.copy_framebuffer(self.ctx.screen, self.target.resolved)
            now = time.perf_counter()
            if now - last_fps_t >= 0.5:
                present_fps = (presented - last_presented) / (now - last_fps_t)
                render_fps = (rendered - last_rendered) / (now - last_fps_t)
                last_fps_t, last_presented, last_rendered = now, presented, rendered
            if self.hud_visible:
                t = playback.clock.now()
                state = "paused" if not playback.clock.running else f"{playback.clock.speed:g}x"
                self.hud.set_text([
                    f"frame {index + 1}/{len(playback.frame_times)}   {min(t, playback.duration):6.2f} s   {state}",
                    f"stream {1.0 / max(playback.duration / max(len(playback.frame_times), 1), 1e-9):.3g} fps   "
                    f"render {present_fps:.0f} fps ({render_fps:.0f} drawn)   dropped {playback.stats.dropped}",
                ])
                self.ctx.screen.use()
                self.hud.draw((w, h))
            glfw.swap_buffers(self.window)
            presented += 1
            if exit_after is not None and now - start >= exit_after:
                break
            if glfw.window_should_close(self.window):
                break
            next_present = max(next_present + 1.0 / PRESENT_HZ, now - 0.5)
            delay = next_present - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        seconds = time.perf_counter() - start
        status = {
            "frame": index, "paused": not playback.clock.running, "finished": playback.finished,
            "view": self.view, "camera_yaw": self.camera.yaw, "camera_distance": self.camera.distance,
            "speed": playback.clock.speed, "hud": self.hud_visible, "size": list(self.target.size),
            "presented": presented, "rendered": rendered, "seconds": seconds,
            "dropped": playback.stats.dropped, "keys": self.keys, "events": self.events,
        }
        if screenshot:
            save_png(screenshot, self.target.read())
        if status_file:
            with atomic_output(status_file, "w") as fh:
                json.dump(status, fh, indent=1)
        return PlayerResult(presented, rendered, seconds, status)

    def close(self) -> None:
        self.hud.release()
        self.scene.release()
        self.target.release()
        glfw.destroy_window(self.window)
        glfw.terminate()
