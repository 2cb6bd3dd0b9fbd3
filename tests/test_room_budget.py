"""The room window's latency budget: the controller fed synthetic frame times (it lowers
the multisampling, then the resolution, and raises them again without oscillating);
the canvas drawing only the tiles that changed, at every quality level; and a real
window under Xvfb adapting by itself."""
import json
import os
import sys
import threading
import time

import numpy as np
import pytest
from mpeg4face.render.room import (DEFAULT_BUDGET_MS, LEVELS, FrameBudget, RoomCanvas, describe_quality,
                                   quality_levels)

SAMPLES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "samples")

# ---------------------------------------------------------------------- the controller
#: what a frame costs at each level of LEVELS under a load of 1 (ms)
COST = [30.0, 24.0, 15.0, 11.0, 9.0, 7.5]


def _simulate(budget: FrameBudget, load, seconds: float, clock: float = 0.0, cost=COST) -> float:
    """Feed ``budget`` the frames of ``seconds`` of a window whose frame at level L
    costs ``load(clock) * cost[L]`` ms (a frame every cost + 5 ms); returns the clock."""
    end = clock + seconds
    while clock < end:
        ms = load(clock) * cost[budget.level]
        clock += (ms + 5.0) / 1000.0
        budget.feed(ms, clock)
    return clock


def _levels_visited(budget: FrameBudget) -> list[int]:
    return [lv for _, lv, _, _ in budget.changes]


def test_the_budget_lowers_msaa_then_resolution_and_raises_them_again():
    b = FrameBudget(LEVELS, budget_ms=20.0)
    assert (b.samples, b.scale) == (4, 1.0)
    # a heavy load: 2.5x the cost; only the last level fits (9 x 2.5 > 20, 7.5 x 2.5 <= 20)
    clock = _simulate(b, lambda t: 2.5, 10.0)
    assert _levels_visited(b) == [1, 2, 3, 4, 5]
    assert all(why == "over budget" for _, _, why, _ in b.changes)
    # the multisampling goes first (4, 2, none), then the resolution
    path = [LEVELS[lv] for lv in _levels_visited(b)]
    assert [s for s, _ in path] == [2, 0, 0, 0, 0] and [sc for _, sc in path] == [1.0, 1.0, 0.8, 0.65, 0.5]
    assert b.level == 5 and b.describe() == "no MSAA, 50 % resolution"
    went_down = len(b.changes)
    # quick: every step down took a few frames (under a second each)
    assert b.changes[-1][0] < 5.0
    # the load goes away: back up to the best level, step by step, and it stays there
    clock = _simulate(b, lambda t: 0.35, 60.0, clock)
    ups = b.changes[went_down:]
    assert [lv for _, lv, _, _ in ups] == [4, 3, 2, 1, 0]
    assert all(why == "room to spare" for _, _, why, _ in ups)
    # slow: each level held at least raise_after seconds before going up
    times = [b.changes[went_down - 1][0]] + [t for t, _, _, _ in ups]
    assert min(np.diff(times)) >= b.raise_after
    assert b.level == 0 and (b.samples, b.scale) == (4, 1.0)
    n = len(b.changes)
    _simulate(b, lambda t: 0.35, 30.0, clock)
    assert len(b.changes) == n


def test_it_holds_a_level_just_under_the_budget_without_oscillating():
    # 4x costs 26 ms (over 24), 2x 22 ms: down once, and never back up (the measured ratio,
    # 26/22, says 4x would be over again)
    b = FrameBudget(LEVELS, budget_ms=24.0)
    _simulate(b, lambda t: 1.0, 120.0, cost=[26.0, 22.0, 15.0, 11.0, 9.0, 7.5])
    assert _levels_visited(b) == [1]


def test_a_raise_that_fails_doubles_the_wait_before_the_next():
    # started at the second level with nothing measured: the guess says 4x fits, it does
    # not (60 ms); back down quickly, the wait doubles, and the measured cost keeps it there
    b = FrameBudget(LEVELS, budget_ms=24.0, level=1)
    cost = [60.0, 12.0, 10.0, 9.0, 8.0, 7.0]
    _simulate(b, lambda t: 1.0, 120.0, cost=cost)
    assert _levels_visited(b) == [0, 1]
    assert b.wait_before_raise(1) == 2 * b.raise_after
    # noisy frame times around the same costs: still no oscillation
    rng = np.random.default_rng(1)
    b = FrameBudget(LEVELS, budget_ms=24.0)
    _simulate(b, lambda t: rng.uniform(0.8, 1.2), 120.0, cost=[30.0, 27.0, 19.0, 12.0, 10.0, 8.0])
    assert len(b.changes) <= 6, b.changes


def test_a_fixed_budget_measures_but_never_moves():
    b = FrameBudget(LEVELS, budget_ms=10.0, enabled=False)
    _simulate(b, lambda t: 3.0, 10.0)
    assert b.changes == [] and b.level == 0 and b.measured() > 10.0


def test_the_levels_start_at_the_window_s_samples():
    assert quality_levels(4) == LEVELS
    assert quality_levels(2)[0] == (2, 1.0) and all(s <= 2 for s, _ in quality_levels(2))
    assert all(s == 0 for s, _ in quality_levels(0)) and quality_levels(1) == quality_levels(0)
    assert quality_levels(8)[:2] == ((8, 1.0), (4, 1.0))
    assert describe_quality(4, 1.0) == "4x MSAA, full resolution"
    assert describe_quality(0, 0.65) == "no MSAA, 65 % resolution"
    assert 10.0 < DEFAULT_BUDGET_MS < 60.0


# ---------------------------------------------------------------------- the canvas
def _messages(frames: int = 120) -> list[bytes]:
    """Access unit messages (client form) of speech.fap, coded live."""
    from mpeg4face.decoder.stream import protocol as proto
    from mpeg4face.decoder.stream.fap_file import read_fap
    from mpeg4face.decoder.stream.live import LiveEncoder

    seq = read_fap(os.path.join(SAMPLES, "speech.fap"))
    enc = LiveEncoder(seq.fps)
    out = []
    for k in range(frames):
        i = (k + 20) % len(seq)
        au, _ = enc.encode(k, seq.masks[i], seq.values[i], seq.visemes[i], seq.expressions[i])
        out.append(proto.au(k & 0xFFFF, au.payload, au.random_access))
    return out


class _Room:
    """A receiver of three participants (generic heads), fed access units by hand."""

    def __init__(self):
        from mpeg4face.decoder.receiver import Receiver
        from mpeg4face.decoder.stream import protocol as proto

        self.proto = proto
        self.clock = [1.8e9]
        self.rx = Receiver(clock=lambda: self.clock[0], personalise=False)
        self.units = _messages()
        for slot, name in enumerate(("ann", "bea", "cal")):
            self.rx.feed(proto.joined(slot, proto.SessionMeta(name, 25.0, 1, 25, self.clock[0], name), b""))
        self.frame = [0, 0, 0]

    def step(self, slots=(0, 1, 2)):
        self.clock[0] += 0.04
        for slot in slots:
            self.rx.feed(self.proto.relayed_au(slot, self.units[self.frame[slot] % len(self.units)]))
            self.frame[slot] += 1

    def views(self):
        return self.rx.views()


def _skin(px):
    r, g, b = (int(c) for c in px)
    return r > b + 25 and r > 90


@pytest.fixture(scope="module")
def room():
    r = _Room()
    for _ in range(30):
        r.step()
    yield r
    r.rx.close()


def test_the_canvas_draws_only_the_tiles_that_changed(ctx, room):
    # statistics lines held still: on a slow machine their twice-a-second refresh would
    # (rightly) make a picture pending between two checks
    canvas = RoomCanvas(ctx, (480, 360), 4, stats_every_s=1e9)
    try:
        views = room.views()
        assert canvas.pending(views, "title")
        canvas.draw(views, "title")
        assert canvas.stats.tiles_drawn == 3
        assert not canvas.pending(views, "title")          # nothing new: nothing to draw
        canvas.draw(views, "title")
        assert canvas.stats.tiles_drawn == 0
        first = canvas.read().copy()
        room.step(slots=(1,))                               # a new frame of bea only
        views = room.views()
        assert canvas.pending(views, "title")
        canvas.draw(views, "title")
        assert canvas.stats.tiles_drawn == 1
        now = canvas.read()
        changed = np.abs(now.astype(int) - first.astype(int)).max(axis=2) > 8
        ys, xs = np.nonzero(changed)
        # only bea's tile (top right, 240x180) changed
        assert len(xs) and xs.min() >= 240 and ys.max() < 180, (xs.min(), ys.max())
        assert canvas.pending(views, "title", "2x MSAA") and not canvas.pending(views, "title")
        # someone leaves: a new layout, every tile drawn again, the one gone forgotten
        canvas.draw(views[:2], "title")
        assert canvas.stats.tiles_drawn == 2 and sorted(canvas.faces.names()) == ["ann", "bea"]
        img = canvas.read()
        assert _skin(img[180, 120]) and _skin(img[180, 360])        # two side by side, full height
    finally:
        canvas.release()


def test_a_frame_with_a_tile_limit_draws_the_tiles_that_waited_longest(ctx, room):
    """Within its budget a frame draws at most ``limit`` new tiles, those showing the
    oldest frames first; the others keep their picture, stay pending and are drawn by
    the next frames; only the tiles drawn count as shown.  The poses are computed for
    the tiles drawn only (``Receiver.views(pose=False)`` and ``pose_view``)."""
    rx = room.rx
    canvas = RoomCanvas(ctx, (480, 360), 0, stats_every_s=1e9)
    try:
        first = {v.name: v for v in room.views()}
        canvas.draw(list(first.values()), "t")
        assert canvas.stats.tiles_drawn == 3
        assert sorted(canvas.newly_shown()) == sorted((n, v.frame) for n, v in first.items())
        room.step(slots=(2,))                                  # cal moves on alone
        canvas.draw(room.views(), "t", limit=1)
        assert canvas.stats.tiles_drawn == 1 and canvas.stats.tiles_waiting == 0
        assert [n for n, _ in canvas.newly_shown()] == ["cal"]
        room.step()                                            # then everyone
        # ann and bea show older frames than cal: they go first, the older one first
        order = sorted(("ann", "bea"), key=lambda n: first[n].sent_at)
        views = rx.views(pose=False)
        assert all(v.pose is None for v in views)              # nothing posed yet for these frames
        posed = []

        def pose(view):
            posed.append(view.name)
            return rx.pose_view(view)

        for want, waiting in ((order[0], 2), (order[1], 1), ("cal", 0)):
            assert canvas.pending(views, "t")
            canvas.draw(views, "t", limit=1, pose=pose)
            assert (canvas.stats.tiles_drawn, canvas.stats.tiles_waiting) == (1, waiting)
            shown = canvas.newly_shown()
            assert [n for n, _ in shown] == [want], (want, shown)
            assert shown[0][1] == {v.name: v for v in views}[want].frame
        assert posed == [order[0], order[1], "cal"]            # one pose per tile drawn
        assert not canvas.pending(views, "t")
        # the pose a view is given is the one views() computes for that moment
        full = {v.name: v for v in rx.views()}
        for v in views:
            assert np.array_equal(rx.pose_view(v).pose.positions, full[v.name].pose.positions)
        # a view that cannot be posed (its participant left) keeps its tile's picture
        room.step(slots=(0,))
        views = rx.views(pose=False)
        canvas.draw(views, "t", limit=3, pose=lambda v: v)
        assert canvas.stats.tiles_drawn == 0 and canvas.stats.tiles_waiting == 1
        assert canvas.pending(views, "t")
    finally:
        canvas.release()


def test_the_window_draws_as_many_tiles_a_frame_as_its_budget_holds():
    from mpeg4face.render.room import FrameBudget, RoomWindow

    class Probe:                    # RoomWindow's rule without a window
        _tile_limit = RoomWindow._tile_limit

        def __init__(self, budget_ms, tile_ms):
            self.budget = FrameBudget(LEVELS, budget_ms=budget_ms or 24.0, enabled=budget_ms is not None)
            self.tile_ms = tile_ms

    assert Probe(24.0, [18.0, 17.0, 19.0])._tile_limit() == 1
    assert Probe(24.0, [5.0, 6.0, 5.5, 40.0])._tile_limit() == 4      # the median, not one slow frame
    assert Probe(24.0, [50.0, 60.0, 55.0])._tile_limit() == 1         # never less than one
    assert Probe(24.0, [5.0])._tile_limit() is None                    # too few frames measured yet: all
    assert Probe(None, [5.0, 5.0, 5.0])._tile_limit() is None          # no budget: every tile at once


@pytest.mark.parametrize("level", range(len(LEVELS)))
def test_every_quality_level_shows_the_faces(ctx, room, level):
    samples, scale = LEVELS[level]
    best = RoomCanvas(ctx, (480, 360), 4, stats_every_s=1e9)
    canvas = RoomCanvas(ctx, (480, 360), 4, stats_every_s=1e9)
    try:
        views = room.views()
        best.draw(views)
        canvas.draw(views)
        canvas.set_quality(samples, scale)
        assert canvas.pending(views) == (level > 0)
        canvas.draw(views)
        assert canvas.stats.tiles_drawn == (3 if level else 0)
        img, ref = canvas.read(), best.read()
        for cx, cy in ((120, 95), (360, 95), (120, 275)):            # the three faces
            assert _skin(img[cy, cx]), (level, cx, cy, img[cy, cx])
        assert img[275, 360].max() < 60                              # the empty fourth place
        # the same picture, softer: upscaled tiles differ from the best one at edges only
        diff = np.abs(img.astype(int) - ref.astype(int)).mean()
        assert diff < (2.0 if scale >= 1.0 else 6.0), (level, diff)
    finally:
        best.release()
        canvas.release()


# ---------------------------------------------------------------------- a real window
def _window_run(out: str) -> None:
    """The window part of the test below, in a process of its own (Mesa refuses a GLX
    window in a process that has made an EGL context, as this module's canvas tests
    do): three participants fed at 25 fps, a window at its defaults (960x720, 4x MSAA)
    with an impossible budget, then with room; what it did goes to ``out``/*.json."""
    from mpeg4face.decoder.receiver import Receiver
    from mpeg4face.decoder.stream import protocol as proto
    from mpeg4face.render.room import RoomWindow

    units = _messages(250)
    rx = Receiver(personalise=False)
    start = time.time()
    for slot, name in enumerate(("ann", "bea", "cal")):
        rx.feed(proto.joined(slot, proto.SessionMeta(name, 25.0, 1, 25, start, name), b""))
    done = threading.Event()

    def feed():                                          # three senders at 25 fps
        k = 0
        while not done.is_set():
            u = units[k % len(units)]
            u = u[:1] + (k & 0xFFFF).to_bytes(2, "big") + u[3:]          # frame k, looped
            for slot in range(3):
                rx.feed(proto.relayed_au(slot, u))
            k += 1
            time.sleep(max(0.0, start + k / 25.0 - time.time()))

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    window = RoomWindow(budget_ms=2.0)                   # the defaults: 960x720, 4x MSAA; an impossible budget
    try:
        first = window.run(rx, exit_after=0.4, screenshot=os.path.join(out, "before.png"))
        bottom = len(LEVELS) - 1
        down = window.run(rx, exit_after=60.0, screenshot=os.path.join(out, "after.png"),
                          status_file=os.path.join(out, "down.json"), stop=lambda: window.budget.level == bottom)
        # room to spare: back up, level by level
        window.budget.budget_ms = 10000.0
        window.budget.raise_after = 0.2
        up = window.run(rx, exit_after=60.0, stop=lambda: window.budget.level == 0)
        with open(os.path.join(out, "runs.json"), "w") as fh:
            json.dump({"first": first, "down": down, "up": up}, fh)
    finally:
        done.set()
        feeder.join(5)
        window.close()
        rx.close()


def test_a_room_window_adapts_by_itself(xvfb, tmp_path):
    """A window at its default size with a budget it cannot keep goes down every level;
    given room, it comes back up to 4x MSAA at full resolution."""
    import subprocess

    from conftest import load_png

    p = subprocess.run([sys.executable, __file__, "--window-run", str(tmp_path)], capture_output=True, text=True,
                       timeout=240, env={**os.environ, "DISPLAY": xvfb})
    assert p.returncode == 0, p.stderr[-3000:]
    runs = json.loads((tmp_path / "runs.json").read_text())
    st0, down, up = runs["first"]["quality"], runs["down"], runs["up"]["quality"]
    assert st0["samples"] == 4 or st0["changes"]
    q = json.loads((tmp_path / "down.json").read_text())["quality"]
    assert q == down["quality"]
    bottom = len(LEVELS) - 1
    assert q["adaptive"] and q["level"] == bottom, q
    assert q["text"] == "no MSAA, 50 % resolution"
    assert [c["samples"] for c in q["changes"]][:2] == [2, 0] and q["changes"][-1]["scale"] == 0.5
    assert all(c["why"] == "over budget" for c in q["changes"])
    assert sum(down["frames_shown"].values()) > 15
    for shot in ("before.png", "after.png"):
        img = load_png(tmp_path / shot)
        assert img.shape == (720, 960, 3)
        for cx, cy in ((240, 190), (720, 190), (240, 550)):
            assert _skin(img[cy, cx]), (shot, cx, cy, img[cy, cx])
    assert up["level"] == 0 and up["text"] == "4x MSAA, full resolution", up
    assert [c["why"] for c in up["changes"][len(q["changes"]):]] == ["room to spare"] * (len(LEVELS) - 1)


if __name__ == "__main__" and sys.argv[1:2] == ["--window-run"]:
    import mpeg4face.cli  # noqa: F401  (one BLAS thread, as the command line)

    _window_run(sys.argv[2])
