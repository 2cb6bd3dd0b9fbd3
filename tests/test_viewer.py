"""The browser viewer (issue 18, part 4): ``serve`` also serves a page that joins a room
and shows each participant as a glTF head animated live.  Rendered for real in headless
Chromium (SwiftShader WebGL) and compared with the project's own render of the same
frame; and the page's protocol and HTTP routes, hostile pages included, without a
browser."""
import asyncio
import json
import threading
import urllib.error
import urllib.request
from dataclasses import replace

import numpy as np
import pytest
from callkit import Listener, Sender, fdp_blob, speech, until
from mpeg4face.net import watch
from mpeg4face.net.server import RoomServer

from mpeg4face.browser import HeadlessBrowser, find_chromium
from mpeg4face.gltf_export import head_glb, viewer_look

SIZE = (512, 512)
GREEN = np.array([0, 255, 0])


class LiveRoom:
    """A room server (with the viewer) and call participants on an event loop in a
    thread, so that the test's own thread may drive a browser."""

    def __init__(self, **kw):
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.thread.start()
        self.token = kw.get("token")
        self.srv = RoomServer(export=kw.pop("export", head_glb), **kw)
        port = self.run(self.srv.start("127.0.0.1", 0))
        self.ws, self.http = f"ws://127.0.0.1:{port}", f"http://127.0.0.1:{port}"
        self.people = []

    def run(self, coro, timeout=90):
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout)

        self.people = []

    def sender(self, name, seq, fdp=b"", loop=True):
        async def go():
            return await Sender(self.ws, "r", name, seq, fdp=fdp, token=self.token).start(loop=loop)
        self.people.append(self.run(go()))
        return self.people[-1]

    def listener(self):
        async def go():
            return await Listener(self.ws, "r", personalise=True, token=self.token).connected()
        self.people.append(self.run(go()))
        return self.people[-1]

    def leave(self, p, bye=True):
        async def go():
            if isinstance(p, Listener):
                await p.close()
                return
            if p.sending is not None:
                p.sending.cancel()
            if bye:
                await p.client.bye("done", p.task)
            else:
                await p.client.aclose(p.task)
        self.run(go())

    def close(self):
        for p in self.people:
            self.leave(p, bye=False)
        self.run(self.srv.close())
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(10)


@pytest.fixture
def room():
    r = LiveRoom()
    yield r
    r.close()


def posed_speech():
    """The speech sample with the head turned and the jaw never closed: whichever frame
    the page holds is a pose worth comparing."""
    seq = speech()
    masks, values = seq.masks.copy(), seq.values.copy()
    masks[:, [2, 48]] = True                              # open_jaw, head_yaw
    values[:, 2] = np.maximum(values[:, 2], 250)
    values[:, 48] = 14000                                 # 0.14 rad
    return replace(seq, masks=masks, values=values)


def chromium():
    assert find_chromium(), "Chromium is missing: run scripts/test.sh (it installs Debian's chromium)"
    return HeadlessBrowser(SIZE)


def test_the_page_shows_a_frame_as_the_project_renders_it(room, tmp_path):
    from mpeg4face.render.camera import frame_head
    from mpeg4face.render.offscreen import OffscreenRenderer
    from PIL import Image

    ear = room.listener()
    with chromium() as b:
        b.open(f"{room.http}/r?hud=0&background=00ff00&hold=30")
        b.wait_for("window.mpeg4face && window.mpeg4face.stats.connects >= 1", 30)
        room.sender("astro", posed_speech(), fdp=fdp_blob("astronaut.json"))
        # the generic head stands in, then the astronaut's own (textured) head; the page
        # holds the first frame numbered 30 or later
        face = b.wait_for("(() => { const f = window.mpeg4face.faces().find(f => f.name === 'astro'); "
                          "return f && f.held && f.personalised && f.viewport ? f : null })()", 120)
        b.evaluate("new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")
        shot = b.screenshot()
        points = b.evaluate("window.mpeg4face.featurePoints('astro')")
        assert face["cards"] == 3, face                    # hair, brows and lashes came with the file
        assert not [c for c in b.console if c.startswith("exception")], b.console
    Image.fromarray(shot).save(tmp_path / "page.png")
    frame = face["frame"]
    # the same frame decoded by a participant of the call, on its personalised head
    assert room.run(until(lambda: ear.rx.health("astro") and ear.rx.health("astro").frames > frame + 1, 30))
    assert ear.rx.wait_personalised(60)
    decoded = {n: v for n, _, v in ear.rx.take("astro")}
    head, rig, _ = ear.rx.head_of("astro")
    values = rig.clamp(np.asarray(decoded[frame][:68], float))
    assert head.texture is not None and values[2] >= 200
    assert np.allclose(face["values"], values, atol=1e-3), "the page shows other values than were decoded"
    pose = rig.pose(values)
    camera = frame_head(head.positions)
    # in the look the viewer's file carries (hair, brows, lashes), as the room window draws it
    r = OffscreenRenderer(SIZE, head=head, look=viewer_look(head))
    ours = r.render(pose.positions, camera=camera)
    ours_mask = r.read_depth() < 1.0
    r.release()
    Image.fromarray(ours).save(tmp_path / "project.png")
    page_mask = np.abs(shot.astype(int) - GREEN).sum(axis=2) > 90
    iou = (page_mask & ours_mask).sum() / (page_mask | ours_mask).sum()
    print(f"silhouette IoU {iou:.4f}")
    assert iou >= 0.95, iou
    # the face is drawn, lit and textured, not a flat silhouette
    inside = shot[page_mask & ours_mask].astype(float)
    assert inside.std(axis=0).min() > 10
    # feature points of the held pose, on the page and in the project's projection
    fp = head.feature_points
    rows = np.flatnonzero(ours_mask.any(axis=1))
    height_px = rows[-1] - rows[0]
    ref = camera.project(np.einsum("pk,pkc->pc", fp.weights, pose.positions[fp.vertices]) + fp.offsets, SIZE)
    errors = {label: float(np.hypot(*(np.asarray(points[label]) - ref[fp.index(label), :2])))
              for label in points}
    worst = max(errors, key=errors.get)
    print(f"feature points: worst {worst} {errors[worst] / height_px * 100:.2f} % of head height")
    assert len(errors) >= 80 and errors[worst] <= 0.02 * height_px, (worst, errors[worst], height_px)
    # the jaw is open and the head turned in that frame: the points moved
    rest = camera.project(fp.positions(head.positions), SIZE)
    moved = np.hypot(*(ref[:, :2] - rest[:, :2]).T)
    assert moved.max() > 0.03 * height_px


def test_the_page_follows_participants_joining_and_leaving():
    room = LiveRoom(token="s3cret")
    with chromium() as b:
        # a server with a token: the page's hello and its glTF requests carry it
        b.open(f"{room.http}/r#token=s3cret")
        b.wait_for("window.mpeg4face && window.mpeg4face.stats.connects >= 1", 30)
        alice = room.sender("alice", speech())
        bob = room.sender("bob", speech())
        b.wait_for("window.mpeg4face.faces().filter(f => f.loaded && f.frame !== null).length === 2", 60)
        names = sorted(f["name"] for f in b.evaluate("window.mpeg4face.faces()"))
        assert names == ["alice", "bob"]
        ports = b.evaluate("window.mpeg4face.faces().map(f => f.viewport)")
        assert ports[0] != ports[1]                       # side by side
        # frames keep coming (live, not a replay)
        first = b.evaluate("window.mpeg4face.stats.frames")
        b.wait_for(f"window.mpeg4face.stats.frames > {first + 10}", 10)
        room.leave(bob)
        b.wait_for("window.mpeg4face.faces().length === 1", 20)
        assert b.evaluate("window.mpeg4face.faces()[0].name") == "alice"
        # one participant only: /ROOM/NAME
        b.open(f"{room.http}/r/alice?hud=0#token=s3cret")
        b.wait_for("window.mpeg4face && window.mpeg4face.faces().some(f => f.loaded)", 30)
        assert [f["name"] for f in b.evaluate("window.mpeg4face.faces()")] == ["alice"]
        room.leave(alice)
        # without the token the page is refused and says so
        b.open(f"{room.http}/r")
        b.wait_for("document.getElementById('status').textContent.includes('token')", 20)
    room.close()


# ---------------------------------------------------------------------- without a browser
def _get(url):
    try:
        with urllib.request.urlopen(url, timeout=30) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers), e.read()


class Page:
    """A viewer page's WebSocket, without the page."""

    def __init__(self, ws_base, path="/.watch/r"):
        self.url = ws_base + path

    async def __aenter__(self):
        from websockets.asyncio.client import connect

        self.ws = await connect(self.url, proxy=None, max_size=None)
        return self

    async def __aexit__(self, *exc):
        await self.ws.close()

    async def next(self, kind, timeout=30):
        end = asyncio.get_running_loop().time() + timeout
        while True:
            m = await asyncio.wait_for(self.ws.recv(), end - asyncio.get_running_loop().time())
            if isinstance(m, bytes):
                if kind == "frame":
                    return watch.unpack_frame(m)
            elif json.loads(m)["type"] == kind:
                return json.loads(m)


def test_the_http_routes():
    room = LiveRoom(token="s3cret")
    try:
        status, headers, body = _get(room.http + "/")
        assert status == 200 and b"/ROOM" in body and headers["Content-Type"].startswith("text/html")
        status, headers, body = _get(room.http + "/r")
        assert status == 200 and b"importmap" in body
        csp = headers["Content-Security-Policy"]
        assert "sha256-" in csp and "default-src 'none'" in csp and headers["X-Content-Type-Options"] == "nosniff"
        status, headers, body = _get(room.http + "/.static/three/three.module.js")
        assert status == 200 and headers["Content-Type"].startswith("text/javascript") and b"three.core.js" in body
        assert _get(room.http + "/.static/three/LICENSE")[2].startswith(b"The MIT License")
        for bad in ("/.static/../server.py", "/.static/nothing.js", "/a/b/c", "/no.dots", "/.glb/x.glb?token=s3cret"):
            assert _get(room.http + bad)[0] == 404, bad
        assert _get(room.http + "/.glb/x.glb")[0] == 403                 # no token
        assert _get(room.http + "/.glb/x.glb?" + "a=1&" * 100 + "token=s3cret")[0] == 403
    finally:
        room.close()
    plain = LiveRoom(export=None)
    try:
        status, _, body = _get(plain.http + "/r")
        assert status == 404 and b"no browser viewer" in body
    finally:
        plain.close()


def test_a_page_gets_the_heads_and_the_decoded_frames(room):
    ear = room.listener()

    async def main():
        async with Page(room.ws) as page:
            await page.ws.send(json.dumps({"token": None}))
            assert (await page.next("welcome"))["room"] == "r"
            s = await Sender(room.ws, "r", "alice", speech()).start(loop=True)
            who = await page.next("participant")
            # no FDP: the generic head is the participant's own at once
            assert who["name"] == "alice" and who["glb"].startswith("/.glb/") and who["personalised"]
            glb = await asyncio.get_running_loop().run_in_executor(None, _get, room.http + who["glb"])
            assert glb[0] == 200 and glb[2][:4] == b"glTF" and glb[1]["Content-Type"] == "model/gltf-binary"
            got = [await page.next("frame") for _ in range(20)]
            assert all(slot == who["slot"] for slot, _, _ in got)
            s.sending.cancel()
            await s.client.aclose(s.task)
            return got

    got = room.run(main())
    decoded = {n: v for n, _, v in ear.rx.take("alice")}
    _, rig, _ = ear.rx.head_of("alice")
    for _, frame, values in got:
        assert np.allclose(values, rig.clamp(np.asarray(decoded[frame][:68], float)), atol=1e-4)
    assert len({frame for _, frame, _ in got}) == len(got)           # each frame once, in order
    assert [f for _, f, _ in got] == sorted(f for _, f, _ in got)


def test_hostile_pages_are_refused_and_never_harm_another(room, monkeypatch):
    monkeypatch.setattr(watch, "HELLO_TIMEOUT", 0.3)

    async def refusal(first=None, path="/.watch/r"):
        async with Page(room.ws, path) as page:
            if first is not None:
                await page.ws.send(first)
            return await page.next("error", 5)

    async def main():
        async with Page(room.ws) as good:
            await good.ws.send(json.dumps({}))
            await good.next("welcome")
            s = await Sender(room.ws, "r", "alice", speech()).start(loop=True)
            await good.next("participant")
            assert "no hello" in (await refusal())["error"]
            assert "JSON hello" in (await refusal(b"\x00" * 10))["error"]
            assert "JSON hello" in (await refusal("[" * 100000))["error"]
            assert "JSON hello" in (await refusal("{nope"))["error"]
            async with Page(room.ws) as spam:                  # a page that talks too much
                await spam.ws.send("{}")
                await spam.next("welcome")
                for _ in range(50):
                    try:
                        await spam.ws.send("x")
                    except Exception:                         # noqa: BLE001 - closed on us
                        break
                assert "hellos and keep-alives" in (await spam.next("error", 5))["error"]
            # a page that never reads: its frames are coalesced, it costs nothing
            async with Page(room.ws) as sleepy:
                await sleepy.ws.send("{}")
                await asyncio.sleep(1.0)
                frames = [await good.next("frame") for _ in range(10)]
                assert len(frames) == 10
            s.sending.cancel()
            await s.client.aclose(s.task)

    room.run(main())
    assert room.srv.summary()["viewers"] >= 3


def test_a_wrong_token_is_refused():
    room = LiveRoom(token="s3cret")
    try:
        async def main():
            async with Page(room.ws) as page:
                await page.ws.send(json.dumps({"token": "guess"}))
                assert "token" in (await page.next("error", 5))["error"]
            async with Page(room.ws) as page:
                await page.ws.send(json.dumps({"token": "s3cret"}))
                await page.next("welcome", 5)
        room.run(main())
    finally:
        room.close()


def test_frame_messages_round_trip():
    rng = np.random.default_rng(3)
    v = np.zeros(68, np.float32)
    v[rng.choice(68, 20, replace=False)] = rng.normal(0, 500, 20)
    m = watch.pack_frame(7, 123456, v)
    assert len(m) == 15 + 4 * 20
    slot, frame, back = watch.unpack_frame(m)
    assert slot == 7 and frame == 123456 and np.array_equal(back, v)


def test_serve_says_where_the_viewer_is_and_no_viewer_turns_it_off():
    import subprocess
    import sys

    for extra, status in (((), 200), (("--no-viewer",), 404)):
        proc = subprocess.Popen([sys.executable, "-m", "mpeg4face", "serve", "--listen", "127.0.0.1:0", "--token",
                                 "tok", "--exit-after", "30", *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        try:
            url = proc.stdout.readline().strip()
            assert url.startswith("ws://127.0.0.1:"), proc.stderr.read()
            http = url.replace("ws://", "http://")
            assert _get(http + "/room1")[0] == status
        finally:
            proc.terminate()
            _, err = proc.communicate(timeout=10)
        assert ("browser viewer of room ROOM is http://127.0.0.1:" in err and "#token=" in err) == (not extra), err
