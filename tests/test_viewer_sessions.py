"""The browser viewer remembers (issue: "the viewer forgets"): a watched room keeps its
tap and Receiver for LINGER seconds after its last page, and the glTF heads are cached
by FDP digest and look, so a page opened on a running call shows every face at once,
personalised within a second when the server has seen the face before, also after the
room was dropped and a fresh Receiver is personalising again.  Rendered in headless
Chromium; the times are the page's own clock (performance.now())."""
import asyncio
import json
import os
import time

from callkit import Sender, fdp_blob, speech, until
from mpeg4face.net import watch
from test_viewer import LiveRoom, Page, chromium

#: a page shows every face this soon after its WebSocket opened (ms, the page's clock)
PERSONALISED_WITHIN_MS = 1000
#: ... and is told of every participant this soon (the events follow the welcome at once)
INTRODUCED_WITHIN_MS = 250
#: after the room was dropped: the faces' files are cached, but the fresh Receiver
#: personalises both faces again meanwhile (two worker processes on the same cores)
AFTER_DROP_WITHIN_MS = 3000

BOTH_PERSONALISED = ("(() => { const m = window.mpeg4face; if (!m || m.stats.connectedAt === null) return null; "
                     "const f = m.faces(); return f.length === 2 && f.every(x => x.personalised && "
                     "x.personalisedAt !== null) ? {faces: f.map(x => ({name: x.name, introducedAt: x.introducedAt, "
                     "shownAt: x.shownAt, personalisedAt: x.personalisedAt, fetchMs: x.fetchMs, parseMs: x.parseMs, "
                     "glbBytes: x.glbBytes, cards: x.cards, programs: m.programs()})), connectedAt: m.stats.connectedAt} "
                     ": null })()")


def _session(b, url, timeout):
    """Open the page, wait until both faces are drawn personalised; the page's timings."""
    b.open(url)
    state = b.wait_for(BOTH_PERSONALISED, timeout, every=0.05)
    t0 = state["connectedAt"]
    return {f["name"]: {k: (f[k] - t0 if k.endswith("At") else f[k]) for k in f if k != "name"}
            for f in state["faces"]}


def _close_page(b):
    b.open("about:blank")


#: page loads tried per check when only the times miss (the machine is shared: a load
#: that another process starved of CPU is measured once more)
TRIES = 2
#: runnable processes per core beyond which the machine counts as oversubscribed, and the
#: time bounds grow with its load (software WebGL's draw and the file's parse are CPU)
BUSY_PER_CORE = 2.0


def _slowdown() -> float:
    """1 on a machine with cores to spare, else the factor by which it is oversubscribed."""
    try:
        load = os.getloadavg()[0]
    except OSError:
        return 1.0
    return max(1.0, load / (BUSY_PER_CORE * (os.cpu_count() or 1)))


def _timely(b, url, label, within, introduced=None):
    """Open a page on the running call and check it: both faces drawn first as their own
    (never the generic head first), in their look, within ``within`` ms of the page's
    connection (and told of within ``introduced`` ms); the page is closed after."""
    for attempt in range(TRIES):
        slowdown = _slowdown()
        got = _session(b, url, 30)
        print(label, f"(time bounds x {slowdown:.2f} for the machine's load)", json.dumps(got))
        _close_page(b)
        for name, t in got.items():
            assert t["shownAt"] == t["personalisedAt"], (name, t)      # never the generic head first
            assert t["cards"] == 3, (name, t)                          # hair, brows, lashes
            assert t["programs"] <= 2, (name, t)                       # one- and two-sided: compiled once
        slow = {n: t for n, t in got.items() if t["personalisedAt"] > within * slowdown
                or (introduced is not None and t["introducedAt"] > introduced * slowdown)}
        if not slow:
            return got
        print(f"{label}: slow on try {attempt + 1}: {slow}")
    raise AssertionError(f"{label}: not within {within} ms in {TRIES} tries: {slow}")


def test_a_page_on_a_running_call_shows_every_face_personalised_at_once(monkeypatch):
    assert watch.LINGER >= 60.0
    room = LiveRoom()
    try:
        room.sender("alice", speech(), fdp=fdp_blob("person.wrl"))
        room.sender("astro", speech(), fdp=fdp_blob("astronaut.json"))
        url = f"{room.http}/r?hud=0"
        with chromium() as b:
            # the first page: the server personalises both faces and builds their files
            first = _session(b, url, 240)
            print("first page", json.dumps(first))
            w = room.srv.viewer.rooms["r"]
            _close_page(b)
            # a second page at once, and a third after the time the room used to be
            # dropped (at the last page's leaving): the room lingers, its faces ready
            for pause in (0.2, 3.0):
                time.sleep(pause)
                _timely(b, url, f"page after {pause:g} s", PERSONALISED_WITHIN_MS, INTRODUCED_WITHIN_MS)
                assert room.srv.viewer.rooms.get("r") is w, "the room was dropped when its page left"
            # once LINGER has passed without a page the room is dropped (tap, Receiver) ...
            monkeypatch.setattr(watch, "LINGER", 0.5)
            assert room.run(until(lambda: "r" not in room.srv.viewer.rooms, 10)), "the room lingers for ever"
            # ... and a page then gets a fresh Receiver, which personalises again; the
            # files, cached by FDP digest, show both faces as their own meanwhile
            _timely(b, url, "page after the room was dropped", AFTER_DROP_WITHIN_MS)
            assert room.srv.viewer.rooms["r"] is not w
            assert not [c for c in b.console if c.startswith("exception")], b.console
    finally:
        room.close()


# ---------------------------------------------------------------------- without a browser
def test_watched_rooms_are_capped_and_lingering_ones_give_way(monkeypatch):
    monkeypatch.setattr(watch, "MAX_WATCHED_ROOMS", 2)
    room = LiveRoom()
    gw = room.srv.viewer

    async def hello(page):
        await page.ws.send("{}")
        return await page.next("welcome", 5)

    async def main():
        async with Page(room.ws, "/.watch/a") as a:
            await hello(a)
        assert await until(lambda: not gw.rooms["a"].pages, 5)
        async with Page(room.ws, "/.watch/b") as b, Page(room.ws, "/.watch/c") as c:
            await hello(b)
            # c needs a watch: a, lingering, gives way; b has a page and stays
            await hello(c)
            assert sorted(gw.rooms) == ["b", "c"]
            async with Page(room.ws, "/.watch/d") as d:
                await d.ws.send("{}")
                err = await d.next("error", 5)
                assert "as many rooms" in err["error"] and err["retry"]
            assert sorted(gw.rooms) == ["b", "c"]
        # both linger now (LINGER seconds), still capped
        assert await until(lambda: all(not w.pages for w in gw.rooms.values()), 5)
        assert sorted(gw.rooms) == ["b", "c"]

    try:
        room.run(main())
    finally:
        room.close()


def test_the_files_are_cached_by_face_not_by_head_object():
    """Two rooms with the same FDP: one file (one URL) for the face, built once; and the
    generic head's file, shared by every participant without an FDP."""
    built = []

    def export(head, rig):
        from mpeg4face.gltf_export import head_glb

        built.append(id(head))
        return head_glb(head, rig)

    room = LiveRoom(export=export)
    blob = fdp_blob("person.wrl")

    async def personalised(page, names):
        """The participant events that show ``names`` personalised (the page read
        throughout: a page left unread would miss the server's keep-alive pings)."""
        got = {}
        while set(got) != names:
            who = await page.next("participant", 120)
            if who["personalised"]:
                got[who["name"]] = who
        return got

    async def main():
        async with Page(room.ws, "/.watch/r") as p1, Page(room.ws, "/.watch/s") as p2:
            for p in (p1, p2):
                await p.ws.send("{}")
                await p.next("welcome")
            senders = [await Sender(room.ws, "r", "alice", speech(), fdp=blob).start(loop=True),
                       await Sender(room.ws, "s", "bob", speech(), fdp=blob).start(loop=True),
                       await Sender(room.ws, "s", "carol", speech()).start(loop=True)]
            a, got = await asyncio.gather(personalised(p1, {"alice"}), personalised(p2, {"bob", "carol"}))
            for s in senders:
                s.sending.cancel()
                await s.client.aclose(s.task)
            return a["alice"], got

    try:
        a, got = room.run(main(), timeout=300)
        assert a["glb"] == got["bob"]["glb"], "the same face was built twice"
        assert got["carol"]["glb"] != a["glb"]
        # three heads personalised (alice's, bob's: two Receivers) or generic, two files
        assert len(built) == 2, built
    finally:
        room.close()


def test_the_cache_is_bounded(monkeypatch):
    monkeypatch.setattr(watch, "MAX_GLBS", 1)
    gw = watch.WatchGateway(server=None, export=lambda head, rig: bytes(1000))

    async def main():
        g1 = await gw.glb_for(("d1", None), object(), None)
        g2 = await gw.glb_for(("d2", None), object(), None)
        assert not gw.has_glb(g1) and gw.has_glb(g2)
        assert gw.cached(("d1", None)) is None and gw.cached_face("d2") == g2
        assert await gw.glb_for(("d2", None), object(), None) == g2          # cached: not built again

    try:
        asyncio.run(main())
    finally:
        gw.close()


def test_after_its_room_was_dropped_a_face_is_introduced_as_its_own(monkeypatch):
    """The first event a page gets about a face the server has seen is its own file,
    even from a fresh Receiver that still has the generic head standing in."""
    room = LiveRoom()

    async def first_personalised(page):
        while True:
            who = await page.next("participant", 120)
            if who["personalised"]:
                return who

    async def main():
        s = await Sender(room.ws, "r", "alice", speech(), fdp=fdp_blob("person.wrl")).start(loop=True)
        async with Page(room.ws) as page:
            await page.ws.send("{}")
            await page.next("welcome")
            own = await first_personalised(page)
        w = room.srv.viewer.rooms["r"]
        monkeypatch.setattr(watch, "LINGER", 0.3)
        assert await until(lambda: "r" not in room.srv.viewer.rooms, 10)
        async with Page(room.ws) as page:
            await page.ws.send("{}")
            await page.next("welcome")
            again = await page.next("participant", 10)
            fresh = room.srv.viewer.rooms["r"]
            personalised_there = fresh.rx.health("alice").personalised
        s.sending.cancel()
        await s.client.aclose(s.task)
        return own, again, fresh is not w, personalised_there

    try:
        own, again, fresh, personalised_there = room.run(main(), timeout=240)
        assert fresh
        assert again["personalised"] and again["glb"] == own["glb"], (own, again)
        print("the fresh Receiver had personalised the face by then:", personalised_there)
    finally:
        room.close()
