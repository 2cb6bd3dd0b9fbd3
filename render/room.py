"""The teleconference picture: every other participant's head in a tile (up to 9),
with a name label, a talking indicator, the stream's health (bit rate, latency,
drops) and "connection lost" when its data stopped.

:class:`RoomCanvas` draws a room into a framebuffer (headless: frames for a video,
screenshots; or a window's screen); :class:`RoomWindow` shows it in a glfw window.
Both draw participants through :class:`~.embed.ParticipantRenderer`, the embedding
API's own path.

Each tile is drawn into a target of its own (:class:`~.target.TileTarget`), and only
when its picture changed (a new frame, a new head, a new size or quality); the
picture is then put together from the tiles' images and the labels.  The window keeps
a latency budget (:class:`FrameBudget`): it measures its frame time and lowers the
multisampling (4, 2, none), then the tiles' render resolution (drawn smaller,
upscaled on screen), when it runs over, and raises them again when there is room.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field

import moderngl
import numpy as np

from ..decoder.atomic import atomic_output
from .context import check_gl_error
from .embed import ParticipantRenderer
from .hud import Hud
from .image_io import save_png
from .shaders import load_program
from .target import TileTarget

__all__ = ["tile_layout", "RoomCanvas", "RoomWindow", "FrameBudget", "quality_levels", "describe_quality",
           "MAX_TILES", "LEVELS", "DEFAULT_BUDGET_MS"]

MAX_TILES = 9
TALKING_BOX = (30, 150, 70, 210)
LOST_BOX = (170, 30, 30, 220)
BACKGROUND = (0.08, 0.08, 0.1, 1.0)
#: how often a tile's stats line (bit rate, latency, lost) is set again: its text
#: changes nearly every frame, and each change is a text rendering and an upload
STATS_EVERY_S = 0.5
#: frames whose time per tile sets how many tiles a frame may draw
TILE_TIMES = 25
#: the quality levels, best first: (multisampling samples, render scale of the tiles)
LEVELS = ((4, 1.0), (2, 1.0), (0, 1.0), (0, 0.8), (0, 0.65), (0, 0.5))
#: the window's default frame-time budget (ms): a frame drawn from the newest data and
#: shown within it, plus the wait for the loop, keeps a tile near 60 ms p95 from the
#: sender's frame time to pixels
DEFAULT_BUDGET_MS = 24.0
#: the window looks at the receiver's views (health, who is there) at least this often,
#: new frames or not
LOOK_EVERY_S = 0.25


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


def quality_levels(samples: int = 4) -> tuple[tuple[int, float], ...]:
    """The levels a window that starts at ``samples`` multisampling goes through: the
    :data:`LEVELS` from that many samples down (8 goes first, then 4)."""
    samples = samples if samples > 1 else 0
    top = [(samples, 1.0)] if samples not in {s for s, _ in LEVELS} else []
    return tuple(top + [lv for lv in LEVELS if lv[0] <= samples])


def describe_quality(samples: int, scale: float) -> str:
    """``"4x MSAA, full resolution"``, ``"no MSAA, 65 % resolution"``."""
    ms = f"{samples}x MSAA" if samples > 1 else "no MSAA"
    return f"{ms}, {'full' if scale >= 1.0 else f'{scale * 100:.0f} %'} resolution"


def _health_line(h) -> str:
    lat = f"{h.latency_p95_ms:.0f} ms" if h.latency_p95_ms is not None else "-"
    return f"{h.bit_rate / 1000:.2f} kbit/s  p95 {lat}  lost {h.lost}"


def _percentile(values, q: float) -> float:
    """``np.percentile``'s linear percentile, in plain Python (the render loop asks for
    one of a few dozen values every frame: numpy's overhead would be most of it)."""
    if not len(values):
        return 0.0
    v = sorted(float(x) for x in values)
    k = (len(v) - 1) * q / 100.0
    f = int(k)
    c = min(f + 1, len(v) - 1)
    return v[f] + (v[c] - v[f]) * (k - f)


# ---------------------------------------------------------------------- the budget
@dataclass
class FrameBudget:
    """Keeps the frame time within ``budget_ms`` by moving through ``levels`` (best
    first: ``(samples, scale)``).  Plain code: :meth:`feed` it each drawn frame's time
    (ms) and the clock (s); it says when the level changed.

    The frame time is the ``statistic`` percentile of the last frames drawn at the
    current level:

    * down one level when, over at least ``down_after`` frames, it is over the budget
      (quick: a frame over budget is latency now);
    * up one level when the level has been held ``raise_after`` seconds, over a full
      ``window`` of frames, and the frame time times what the level above costs more
      (measured on the way down; :attr:`PRIOR_RATIO` before that) is under
      ``headroom`` x the budget (slow);
    * a raise undone within ``2 x raise_after`` seconds doubles the wait before the
      next raise from that level (up to ``max_wait``): it does not oscillate.

    ``enabled=False`` keeps the first level (it still measures).
    """

    levels: tuple = LEVELS
    budget_ms: float = DEFAULT_BUDGET_MS
    enabled: bool = True
    window: int = 16
    down_after: int = 6
    statistic: float = 75.0
    raise_after: float = 3.0
    headroom: float = 0.75
    max_wait: float = 60.0
    level: int = 0
    #: (clock, new level, why, frame ms) of every change
    changes: list = field(default_factory=list)
    _recent: list = field(default_factory=list, init=False, repr=False)
    _since: float | None = field(default=None, init=False, repr=False)
    #: level -> measured cost of the level above it / its own
    _ratio: dict = field(default_factory=dict, init=False, repr=False)
    #: level -> seconds to hold it before raising from it
    _wait: dict = field(default_factory=dict, init=False, repr=False)
    #: the frame time measured just before going down
    _before: float | None = field(default=None, init=False, repr=False)
    _raised_at: float | None = field(default=None, init=False, repr=False)

    #: a level above costs this much more than its own, until measured
    PRIOR_RATIO = 1.4

    @property
    def samples(self) -> int:
        return self.levels[self.level][0]

    @property
    def scale(self) -> float:
        return self.levels[self.level][1]

    def describe(self) -> str:
        return describe_quality(self.samples, self.scale)

    def measured(self) -> float | None:
        """The frame time at this level (ms; None before ``down_after`` frames)."""
        if len(self._recent) < self.down_after:
            return None
        return _percentile(self._recent, self.statistic)

    def wait_before_raise(self, level: int | None = None) -> float:
        """Seconds a level (default: this one) is held before raising from it."""
        return self._wait.get(self.level if level is None else level, self.raise_after)

    def feed(self, frame_ms: float, now: float) -> bool:
        """One drawn frame's time (ms) at the clock ``now`` (s); True when the level changed."""
        if self._since is None:
            self._since = now
        self._recent.append(float(frame_ms))
        del self._recent[:-self.window]
        t = self.measured()
        if not self.enabled or t is None:
            return False
        if self._before is not None:
            # the first frames after going down: what the level above costs more
            self._ratio[self.level] = min(4.0, max(1.0, self._before / max(t, 1e-3)))
            self._before = None
        if t > self.budget_ms and self.level < len(self.levels) - 1:
            if self._raised_at is not None and now - self._raised_at < 2 * self.raise_after:
                self._wait[self.level + 1] = min(self.max_wait, 2 * self.wait_before_raise(self.level + 1))
            self._move(self.level + 1, now, "over budget", t)
            self._before = t
            return True
        if self.level > 0 and len(self._recent) >= self.window and now - self._since >= self.wait_before_raise() \
                and t * self._ratio.get(self.level, self.PRIOR_RATIO) < self.headroom * self.budget_ms:
            self._move(self.level - 1, now, "room to spare", t)
            self._raised_at = now
            return True
        return False

    def _move(self, level: int, now: float, why: str, t: float) -> None:
        self.changes.append((now, level, why, t))
        self.level = level
        self._since = now
        self._recent.clear()
        self._raised_at = None


# ---------------------------------------------------------------------- the picture
@dataclass
class DrawStats:
    """What the last :meth:`RoomCanvas.draw` did."""

    tiles_drawn: int = 0
    heads_built: int = 0
    composed: bool = False
    tiles_waiting: int = 0              # tiles with a new picture left for the next frame (the limit)


class RoomCanvas:
    """Draws a room's participants: each tile at ``scale`` of its size on screen with
    ``samples`` multisampling, into a picture of ``size`` pixels.

    The tiles' images are kept in a page (one framebuffer of the picture's size); a
    tile is drawn again only when its picture changed, straight into the page without
    multisampling at full scale, else into a :class:`~.target.TileTarget` that is
    resolved and put in its place.  Each picture is the page with the labels over it."""

    def __init__(self, ctx: moderngl.Context, size: tuple[int, int], samples: int = 4, scale: float = 1.0,
                 stats_every_s: float = STATS_EVERY_S):
        self.ctx = ctx
        self.size = (max(1, int(size[0])), max(1, int(size[1])))
        self.stats_every_s = float(stats_every_s)      # how often a tile's statistics line is set again (s)
        self.samples = samples if samples > 1 else 0
        self.scale = float(scale)
        self.faces = ParticipantRenderer(ctx)
        self.stats = DrawStats()
        self._labels: dict[tuple, Hud] = {}
        self._shown: dict[str, int | None] = {}
        self._last_shown: list[tuple[str, int]] = []     # (name, frame) the last draw drew
        self._tile_sent: dict[str, float] = {}          # name -> the sender's time of the frame it shows (s)
        self._targets: dict[str, TileTarget] = {}       # name -> its tile target (multisampled or scaled)
        self._content: dict[str, tuple] = {}            # name -> what its place in the page shows
        self._page_holds = None                         # the layout and quality the page was drawn for
        self._stats_text: dict[str, tuple[float, str]] = {}
        self._composed = None                           # what the last picture showed
        self._blit = load_program(ctx, "hud.vert", "hud.frag")
        self._blit_vao = ctx.vertex_array(self._blit, [])
        self.page = self.output = None
        self._make_buffers()

    def _release_buffers(self) -> None:
        self.ctx.detect_framebuffer(0).use()            # never leave a deleted name bound
        for fbo in (self.page, self.output):
            if fbo is not None:
                for att in list(fbo.color_attachments) + [fbo.depth_attachment]:
                    if att is not None:
                        att.release()
                fbo.release()

    def _make_buffers(self) -> None:
        self._release_buffers()
        ctx = self.ctx
        self.page = ctx.framebuffer(color_attachments=[ctx.renderbuffer(self.size, 4)],
                                    depth_attachment=ctx.depth_renderbuffer(self.size))
        self.output = ctx.framebuffer(color_attachments=[ctx.renderbuffer(self.size, 4)])
        self._page_holds = self._composed = None

    def resize(self, size: tuple[int, int]) -> None:
        size = (max(1, int(size[0])), max(1, int(size[1])))
        if size != self.size:
            self.size = size
            self._make_buffers()

    def set_quality(self, samples: int, scale: float) -> None:
        """Draw the tiles with ``samples`` multisampling at ``scale`` of their size from
        the next frame on (each tile is drawn again)."""
        samples = samples if samples > 1 else 0
        if (samples, float(scale)) != (self.samples, self.scale):
            self.samples, self.scale = samples, float(scale)

    # ---- what to draw ----------------------------------------------------------------
    def _stats_line(self, name: str, health, now: float) -> str:
        got = self._stats_text.get(name)
        if got is None or now - got[0] >= self.stats_every_s:
            got = self._stats_text[name] = (now, _health_line(health))
        return got[1]

    def _plan(self, views: list, title, status) -> tuple:
        """The tiles (name, rect, content key) and labels (key, lines, box, font,
        placement) of a picture of ``views``."""
        views = views[:MAX_TILES]
        rects = tile_layout(len(views), self.size)
        w, h = self.size
        now = time.monotonic()
        tiles, labels = [], []
        for view, (x, y, tw, th) in zip(views, rects):
            # what the tile shows: its head and its pose's moment (or the pose itself)
            tiles.append((view.name, (x, y, tw, th), (view.key, view.moment or (view.frame, id(view.pose)))))
            hl = view.health
            talking = hl.talking and hl.state == "live"
            labels.append(((view.name, "name", talking), (view.name + ("  speaking" if talking else ""),),
                           TALKING_BOX if talking else (0, 0, 0, 150), 16, ("top", x + 8, h - (y + th) + 8)))
            labels.append(((view.name, "stats"), (self._stats_line(view.name, hl, now),), (0, 0, 0, 120), 12,
                           ("bottom", x + 8, h - y - 8)))
            if hl.state in ("lost", "timeout"):
                labels.append(((view.name, "lost"), ("connection lost",), LOST_BOX, 18,
                               ("centre", x + tw // 2, h - y - th // 2)))
        if not views:
            labels.append((("", "empty"), ("waiting for participants",), (0, 0, 0, 150), 18,
                           ("centre", w // 2, h // 2)))
        lines = tuple(s for s in (title, status) if s)
        if lines:
            labels.append((("", "title"), lines, (0, 0, 0, 120), 12, ("right", w - 8, 8)))
        return tuple(tiles), tuple(labels)

    def pending(self, views: list, title: str | None = None, status: str | None = None) -> bool:
        """Whether drawing ``views`` now would change the picture last drawn."""
        return self._composed != (self._plan(views, title, status), self.samples, self.scale, self.size)

    # ---- drawing ----------------------------------------------------------------------
    def _target(self, name: str, size: tuple[int, int]) -> TileTarget:
        """The tile target of ``name`` of ``size`` at the current multisampling."""
        got = self._targets.get(name)
        if got is not None and got.size == size and got.samples == min(self.samples, self.ctx.max_samples):
            return got
        if got is not None:
            got.release()
        got = self._targets[name] = TileTarget(self.ctx, size, self.samples)
        got.texture.filter = (moderngl.NEAREST, moderngl.NEAREST) if self.scale >= 1.0 else \
            (moderngl.LINEAR, moderngl.LINEAR)
        return got

    def _draw_tile(self, view, rect, first: bool) -> None:
        """Draw ``view`` into its place ``rect`` (its border pixel left out) in the page;
        ``first``: the first tile drawn for this picture."""
        x, y, tw, th = rect[0] + 1, rect[1] + 1, max(1, rect[2] - 2), max(1, rect[3] - 2)
        if not self.samples and self.scale >= 1.0:
            old = self._targets.pop(view.name, None)
            if old is not None:
                old.release()
            if first:
                # the page's depth, once for every tile drawn now: the backdrop draws each
                # pixel of a tile's colour (cheaper than a clear per tile on software GL)
                self.page.color_mask = (False, False, False, False)
                self.page.clear(depth=1.0)
                self.page.color_mask = (True, True, True, True)
            self.faces.draw(view, (x, y, tw, th), framebuffer=self.page, clear=False)
            return
        target = self._target(view.name, (max(1, round(tw * self.scale)), max(1, round(th * self.scale))))
        # a tile drawn small leaves out the hair's soft fringe (a pass and a depth sort)
        self.faces.draw(view, (0, 0, *target.size), framebuffer=target.framebuffer, fringe=self.scale >= 1.0)
        target.resolve()
        ctx = self.ctx
        self.page.use()
        w, h = self.size
        ctx.viewport = (0, 0, w, h)
        ctx.disable(moderngl.DEPTH_TEST | moderngl.CULL_FACE | moderngl.BLEND)
        # the texture's row 0 is the bottom: the quad's top edge takes v = 1
        self._blit["u_rect"].value = (-1.0 + 2.0 * x / w, -1.0 + 2.0 * (y + th) / h,
                                      -1.0 + 2.0 * (x + tw) / w, -1.0 + 2.0 * y / h)
        target.texture.use(0)
        self._blit_vao.render(moderngl.TRIANGLE_STRIP, vertices=4)

    def _label(self, key: tuple, lines, box, font: int) -> Hud:
        hud = self._labels.get(key)
        if hud is None:
            hud = self._labels[key] = Hud(self.ctx, font, box=box)
        hud.set_text(list(lines))
        return hud

    def draw(self, views: list, title: str | None = None, status: str | None = None,
             framebuffer: moderngl.Framebuffer | None = None, limit: int | None = None,
             pose=None) -> moderngl.Framebuffer:
        """Draw the tiles whose picture changed, then the picture (the tiles and the
        labels over them) into ``framebuffer`` (default: :attr:`output`, which
        :meth:`read` reads); ``status``: a second line under the title.  ``limit``: at
        most this many tiles now, those showing the oldest frames first (the others keep
        their picture and stay :meth:`pending`; a new layout draws them all).
        ``pose``: gives a view without a pose its pose (``Receiver.pose_view``), called
        only for the tiles drawn; a tile whose view still has none keeps its picture.
        Returns that framebuffer."""
        ctx = self.ctx
        plan = self._plan(views, title, status)
        tiles, labels = plan
        stats = DrawStats(composed=True)
        holds = (tuple((name, rect) for name, rect, _ in tiles), self.samples, self.scale)
        if holds != self._page_holds:
            # a new layout or quality: every tile is drawn again on a clear page
            self.page.use()
            ctx.viewport = (0, 0, *self.size)
            self.page.clear(*BACKGROUND, depth=1.0)
            self._content.clear()
            self._page_holds = holds
            limit = None
        by_name = {v.name: v for v in views}
        changed = [t for t in tiles if self._content.get(t[0]) != t[2]]
        if limit is not None and len(changed) > max(1, limit):
            # the tiles that have waited longest: those showing the oldest sender time
            changed.sort(key=lambda t: self._tile_sent.get(t[0], -math.inf))
            stats.tiles_waiting = len(changed) - max(1, limit)
            changed = changed[:max(1, limit)]
        shown = []
        for name, rect, content in changed:
            view = by_name[name]
            if view.pose is None and pose is not None:
                view = pose(view)
            if view.pose is None:
                stats.tiles_waiting += 1
                continue
            stats.heads_built += int(not self.faces.has_scene(view))
            self._draw_tile(view, rect, first=not stats.tiles_drawn)
            self._content[name] = content
            sent = view.sent_at if view.sent_at is not None else -math.inf
            self._tile_sent[name] = sent
            stats.tiles_drawn += 1
            if view.frame is not None:
                shown.append((name, view.frame))
        self._last_shown = shown
        present = {name for name, _, _ in tiles}
        for name in [n for n in self._targets if n not in present]:
            self._targets.pop(name).release()
        for key in [k for k in self._labels if k[0] and k[0] not in present]:
            self._labels.pop(key).release()
        for name in [n for n in self.faces.names() if n not in present]:
            self.faces.forget(name)
        for name in [n for n in self._stats_text if n not in present]:
            del self._stats_text[name]
        for name in [n for n in self._tile_sent if n not in present]:
            del self._tile_sent[name]
        # the picture: the page, the labels over it
        fbo = framebuffer or self.output
        ctx.copy_framebuffer(fbo, self.page)
        fbo.use()
        w, h = self.size
        used = set()
        for key, lines, box, font, (anchor, ax, ay) in labels:
            hud = self._label(key, lines, box, font)
            used.add(key)
            lw, lh = hud.size
            at = {"top": (ax, ay), "bottom": (ax, ay - lh), "centre": (ax - lw // 2, ay - lh // 2),
                  "right": (ax - lw, ay)}[anchor]
            hud.draw((w, h), at=at)
        for key in [k for k in self._labels if k not in used and not k[0]]:
            self._labels.pop(key).release()          # "waiting" once someone came, and the like
        # a picture with tiles left waiting is not the plan's: still pending
        self._composed = None if stats.tiles_waiting else (plan, self.samples, self.scale, self.size)
        self.stats = stats
        check_gl_error(ctx, "drawing the room")
        return fbo

    def newly_shown(self) -> list[tuple[str, int]]:
        """(name, frame) of the tiles the last :meth:`draw` drew with a new frame."""
        out = []
        for name, frame in self._last_shown:
            if self._shown.get(name) != frame:
                out.append((name, frame))
            self._shown[name] = frame
        for name in [n for n in self._shown if n not in self._tile_sent]:
            del self._shown[name]
        return out

    def read(self) -> np.ndarray:
        """The picture last drawn into :attr:`output`: ``(H, W, 3)`` uint8, row 0 at the top."""
        data = self.output.read(components=3, alignment=1)
        w, h = self.size
        return np.frombuffer(data, dtype=np.uint8).reshape(h, w, 3)[::-1]

    def release(self) -> None:
        for hud in self._labels.values():
            hud.release()
        self._labels.clear()
        self.faces.release()
        for target in self._targets.values():
            target.release()
        self._targets.clear()
        self._blit_vao.release()
        self._blit.release()
        self._release_buffers()
        self.page = self.output = None


# ---------------------------------------------------------------------- the window
class RoomWindow:
    """A glfw window showing a :class:`~mpeg4face.decoder.receiver.Receiver`'s room.

    ``samples``: the best multisampling it draws with; ``budget_ms``: the frame-time
    budget it keeps by lowering (and raising again) the multisampling, then the tiles'
    resolution (None: it keeps ``samples`` at full resolution, however slow)."""

    def __init__(self, size=(960, 720), samples: int = 4, title: str = "mpeg4face room",
                 budget_ms: float | None = DEFAULT_BUDGET_MS):
        import glfw

        from .window import open_window

        self.window, self.ctx = open_window(size, title)
        self.budget = FrameBudget(quality_levels(min(samples, self.ctx.max_samples) if samples > 1 else 0),
                                  budget_ms if budget_ms is not None else DEFAULT_BUDGET_MS,
                                  enabled=budget_ms is not None)
        self.canvas = RoomCanvas(self.ctx, glfw.get_framebuffer_size(self.window), self.budget.samples,
                                 self.budget.scale)
        self.title = title
        self.frame_ms: list[float] = []                 # every drawn frame's time, for the status
        self.tile_ms: list[float] = []                  # the recent frames' time per tile drawn (ms)
        self._due: list[float] = []                     # when the frames that arrived are due (s)
        self._cursors: dict[str, int] = {}              # name -> the receiver's arrivals cursor
        self._status_line = (0.0, "")

    def _tile_limit(self) -> int | None:
        """How many new tiles a frame may draw: as many as the budget holds at the
        recent time per tile (at least one); all of them without a budget.  A frame
        that drew every tile would hold each tile's new picture back until the last
        one is drawn; within the budget, each goes out a frame after it is drawn."""
        if not self.budget.enabled or len(self.tile_ms) < 3:
            return None
        per_tile = _percentile(self.tile_ms, 50)
        return max(1, int(self.budget.budget_ms // max(per_tile, 1e-3)))

    def _status(self, now: float) -> str:
        """The overlay's quality line (its frame time set again twice a second)."""
        if now - self._status_line[0] >= STATS_EVERY_S or not self._status_line[1]:
            recent = self.frame_ms[-25:]
            ms = f"  frame {_percentile(recent, 50):.0f} ms" if recent else ""
            auto = "" if self.budget.enabled else " (fixed)"
            self._status_line = (now, f"{self.budget.describe()}{auto}{ms}")
        return self._status_line[1]

    def _news(self, receiver, now: float) -> bool:
        """Whether a participant's frame became due since the last look (cheap: the
        receiver's arrivals, not its views; nothing is taken from it)."""
        delay = getattr(receiver, "delay", 0.0) or 0.0
        names = receiver.names()
        for name in names:
            self._cursors[name], sent = receiver.arrivals(name, self._cursors.get(name, 0))
            self._due.extend(t + delay for t in sent)
        for name in [n for n in self._cursors if n not in names]:
            del self._cursors[name]
        if not self._due:
            return False
        wall = time.time()
        if min(self._due) > wall:
            return False
        self._due[:] = [t for t in self._due if t > wall]
        return True

    def run(self, receiver, exclude: str | None = None, exit_after: float | None = None,
            screenshot: str | None = None, status_file: str | None = None, fps: float = 120.0,
            stop=None) -> dict:
        """Show the room until the window closes, ``exit_after`` seconds pass or
        ``stop()`` is true; ``exclude``: our own name (not shown).

        A frame is drawn when the picture changes, at most ``fps`` times a second: as
        soon as a participant's new frame is due (the loop looks every millisecond), and
        for the labels (health, who left) at least every :data:`LOOK_EVERY_S`.  Only the
        tiles with a new frame are drawn again.  Each drawn frame's time, from taking
        the views to the swap, goes to the budget (:attr:`budget`), which sets the
        quality of the next frames."""
        import glfw

        start = time.perf_counter()
        frames = 0
        last_draw = last_look = -1.0
        wanted = True
        shown_counts: dict[str, int] = {}
        views: list = []
        lazy = hasattr(receiver, "pose_view")
        while True:
            glfw.poll_events()
            t0 = time.perf_counter()
            drew = False
            size = glfw.get_framebuffer_size(self.window)
            if tuple(size) != self.canvas.size and min(size) > 0:
                self.canvas.resize(size)
                wanted = True
            wanted = self._news(receiver, t0) or wanted or t0 - last_look >= LOOK_EVERY_S
            if wanted and t0 - last_draw >= 1.0 / fps:
                wanted = False
                last_look = t0
                # poses only for the tiles drawn (a frame may leave some for the next)
                views = [v for v in (receiver.views(pose=False) if lazy else receiver.views()) if v.name != exclude]
                status = self._status(t0)
                if self.canvas.pending(views, self.title, status):
                    self.canvas.draw(views, self.title, status, framebuffer=self.ctx.screen,
                                     limit=self._tile_limit(), pose=receiver.pose_view if lazy else None)
                    glfw.swap_buffers(self.window)
                    now = time.time()
                    last_draw = t0
                    t1 = time.perf_counter()
                    for name, frame in self.canvas.newly_shown():
                        receiver.presented(name, frame, now)
                        shown_counts[name] = shown_counts.get(name, 0) + 1
                    frames += 1
                    drew = True
                    drawn = self.canvas.stats
                    wanted = wanted or drawn.tiles_waiting > 0        # the rest in the next frame
                    if drawn.tiles_drawn and not drawn.heads_built:
                        ms = (t1 - t0) * 1000.0
                        self.frame_ms.append(ms)
                        del self.frame_ms[:-2000]
                        self.tile_ms.append(ms / drawn.tiles_drawn)
                        del self.tile_ms[:-TILE_TIMES]
                        if self.budget.feed(ms, t1 - start):
                            self.canvas.set_quality(self.budget.samples, self.budget.scale)
            elapsed = time.perf_counter() - start
            if glfw.window_should_close(self.window) or (exit_after is not None and elapsed >= exit_after) \
                    or (stop is not None and stop()):
                break
            if not drew:
                time.sleep(0.001)                       # (after a frame: look again at once)
        b = self.budget
        recent = self.frame_ms[-250:]
        status = {"presented": frames, "seconds": time.perf_counter() - start, "tiles": len(views),
                  "names": [v.name for v in views], "frames_shown": shown_counts,
                  "states": {v.name: v.health.state for v in views},
                  "quality": {"samples": b.samples, "scale": b.scale, "level": b.level, "levels": len(b.levels),
                              "text": b.describe(), "adaptive": b.enabled, "budget_ms": b.budget_ms,
                              "frame_ms_p50": _percentile(recent, 50) if recent else None,
                              "frame_ms_p95": _percentile(recent, 95) if recent else None,
                              "changes": [{"at_s": round(t, 3), "samples": b.levels[lv][0],
                                           "scale": b.levels[lv][1], "why": why, "frame_ms": round(ms, 2)}
                                          for t, lv, why, ms in b.changes]}}
        if screenshot:
            self.canvas.draw(views, self.title, self._status(time.perf_counter()),
                             pose=receiver.pose_view if lazy else None)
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
