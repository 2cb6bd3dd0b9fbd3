"""The browser viewer's side of the room server: ``http://HOST:PORT/ROOM`` is a page
(three.js, ``net/web/``) that shows every participant of ROOM as a glTF head, animated
live.

Why the server decodes and the page does not: the FBA planes are arithmetic-coded and
predictive, and a frame only becomes what the rig plays after the high-level decoder
(held FAPs, interpolation of the FAPs not sent, visemes and expressions, the FDP's own
Face Interpolation Table).  Doing that once, here, with the decoder every other player
of the project uses, keeps one implementation of the standard; the page only applies
the 66 low-level values to the glTF through the file's own description of its morph
targets and joints (``mesh.extras.mpeg4face``).  The cost is bytes: a frame is about
100 to 300 bytes instead of 10 to 40, which is nothing for a browser on a LAN or the
internet, and the server decodes each sender once per room however many pages watch.

How it fits the room server:

* a room that has at least one page gets a *tap*: an in-process receiver of the room
  (the same queue, cuts and catch-up as a connection), whose messages feed a
  :class:`~..decoder.receiver.Receiver`; both stay for :data:`LINGER` seconds after the
  last page leaves (a page that comes back finds its faces personalised and their files
  built), and at most :data:`MAX_WATCHED_ROOMS` rooms are watched at once;
* each participant's head (the generic head while its FDP is personalised, then its
  own) is exported to glTF (by the ``export`` function the command line passes:
  :func:`mpeg4face.gltf_export.head_glb`, in a worker thread), once per face: the files
  are cached by :func:`glb_key` (the FDP's digest and the look), not by head object, so
  a face seen again (in another room, or after its room was dropped and a fresh
  Receiver personalises it again) is shown as its own at once; served at
  ``/.glb/ID.glb`` (ID: 128 random bits, the server's token still asked for);
* a page connects to ``ws://HOST:PORT/.watch/ROOM`` (or ``/.watch/ROOM/NAME`` for one
  participant), says hello (a JSON text: ``{"token": ...}``) and then receives
  JSON texts for participants (``participant``: name, slot, glb URL; ``left``) and one
  binary message per decoded frame, coalesced: a page that falls behind gets each
  participant's newest frame, never a backlog.

Frame message (little-endian): ``u8 1, u8 slot, u32 frame number, 9 bytes mask (bit
i: FAP i + 1 present, LSB first), float32 value per set bit`` (FAP units, clamped to
the rig's ranges; FAPs 1 and 2 are already resolved into the others).
"""
from __future__ import annotations

import asyncio
import collections
import concurrent.futures
import hmac
import json
import logging
import secrets
import struct
import threading
import time
from importlib import resources

import numpy as np

from ..decoder.face.tables import FAP_COUNT
from ..decoder.receiver import Receiver
from ..decoder.workers import shared_pool

log = logging.getLogger("mpeg4face.serve")

FRAME = 1
#: pages per room, and on the whole server
MAX_ROOM_WATCHERS = 64
MAX_WATCHERS = 256
#: glTF heads kept (each 2 to 5 MB), by count and by their bytes together
MAX_GLBS = 32
MAX_GLB_BYTES = 160 * 1024 * 1024
#: seconds a head's glTF may take to build in a worker process
MAX_GLB_SECONDS = 60.0
#: seconds a watched room keeps its tap, Receiver and heads after its last page leaves
#: (a page that comes back finds every face personalised and its glTF built)
LINGER = 60.0
#: rooms watched at once (with pages, or lingering after them): beyond it the room that
#: has had no page the longest is dropped, and with none such a page is refused
MAX_WATCHED_ROOMS = 32
#: JSON events queued for one page beyond which it is closed as too slow
MAX_EVENTS = 256
#: a page's own messages: size (bytes), and how many a second
MAX_PAGE_MESSAGE = 4096
MAX_PAGE_MESSAGES_PER_SECOND = 20
HELLO_TIMEOUT = 5.0
#: seconds between checks for heads that changed and participants that left
POLL = 0.2
#: seconds a page's send may take before it counts as stuck and is closed
SEND_TIMEOUT = 10.0

_STATIC_TYPES = {".js": "text/javascript; charset=utf-8", ".html": "text/html; charset=utf-8",
                 ".css": "text/css; charset=utf-8", "": "text/plain; charset=utf-8"}


def pack_frame(slot: int, frame: int, values: np.ndarray) -> bytes:
    """One frame message (module notes) of ``values`` (68,) FAP units."""
    v = np.asarray(values, np.float32)[:FAP_COUNT]
    present = v != 0
    mask = np.packbits(np.r_[present, np.zeros(72 - FAP_COUNT, bool)], bitorder="little")
    return struct.pack("<BBI", FRAME, slot, frame & 0xFFFFFFFF) + mask.tobytes() + v[present].astype("<f4").tobytes()


def unpack_frame(data: bytes) -> tuple[int, int, np.ndarray]:
    """``(slot, frame, values (68,))`` of a frame message (for tests and tools)."""
    kind, slot, frame = struct.unpack_from("<BBI", data)
    if kind != FRAME:
        raise ValueError("not a frame message")
    present = np.unpackbits(np.frombuffer(data, np.uint8, 9, 6), bitorder="little")[:FAP_COUNT].astype(bool)
    values = np.zeros(FAP_COUNT, np.float32)
    values[present] = np.frombuffer(data, "<f4", int(present.sum()), 15)
    return slot, frame, values


class _Page:
    """One browser page watching a room."""

    def __init__(self, ws, only: str | None):
        self.ws, self.only = ws, only
        self.events: collections.deque = collections.deque()
        self.frames: dict[int, bytes] = {}             # slot -> its newest frame message
        self.wake = asyncio.Event()
        self.closed = False

    def event(self, doc: dict) -> None:
        if self.closed:
            return
        if len(self.events) >= MAX_EVENTS:
            self.closed = True
            self.wake.set()
            return
        self.events.append(json.dumps(doc, separators=(",", ":")))
        self.wake.set()

    def frame(self, slot: int, message: bytes) -> None:
        if not self.closed:
            self.frames[slot] = message
            self.wake.set()

    async def write_loop(self) -> None:
        try:
            while not self.closed:
                if not self.events and not self.frames:
                    self.wake.clear()
                    await self.wake.wait()
                    continue
                if self.events:
                    await asyncio.wait_for(self.ws.send(self.events.popleft()), SEND_TIMEOUT)
                    continue
                frames, self.frames = self.frames, {}
                for message in frames.values():
                    await asyncio.wait_for(self.ws.send(message), SEND_TIMEOUT)
        except Exception:                              # noqa: BLE001 - the page went away or is stuck
            self.closed = True


class _Participant:
    def __init__(self, name: str, slot: int):
        self.name, self.slot = name, slot
        self.key = None                 # the Receiver's head key last dealt with
        self.glb: str | None = None     # the id of the glTF announced
        self.digest = ""                # ... the FDP digest it shows ('' for the generic head)
        self.rig = None                 # the rig the Receiver decodes with (its clamp)
        self.building = False
        self.personalised = False       # the head announced is the participant's own
        self.frame = None               # the newest frame message


class _RoomWatch:
    """A room's tap, its decoded participants and the pages watching it."""

    def __init__(self, gateway: WatchGateway, room: str, rx: Receiver):
        self.gateway, self.room = gateway, room
        self.rx = rx
        self.pages: set[_Page] = set()
        self.people: dict[str, _Participant] = {}
        self.tap = None
        self.poller: asyncio.Task | None = None
        self.idle_since = time.monotonic()             # when its last page left (monotonic seconds)
        self.stopped = False

    def start(self) -> None:
        self.tap = self.gateway.server.tap(self.room, self.feed)
        self.poller = asyncio.ensure_future(self._poll())

    def stop(self) -> None:
        self.stopped = True
        if self.tap is not None:
            self.gateway.server.untap(self.tap)
        if self.poller is not None:
            self.poller.cancel()
        self.rx.close()

    def feed(self, message: bytes) -> None:
        self.rx.feed(message)
        self.update()

    async def _poll(self) -> None:
        while True:
            await asyncio.sleep(POLL)
            if not self.pages and time.monotonic() - self.idle_since >= LINGER:
                self.gateway.forget(self)                  # cancels this task
                return
            if self.tap is not None and not self.gateway.server.tap_alive(self.tap):
                # dropped as too slow: a fresh tap catches up from the last intra planes
                self.tap = self.gateway.server.tap(self.room, self.feed)
            self.update()

    def _slot(self) -> int:
        used = {p.slot for p in self.people.values()}
        return next(i for i in range(256) if i not in used)

    def update(self) -> None:
        """Announce new heads and departures, and pass each participant's newest frame on."""
        names = set(self.rx.names())
        for name in list(self.people):
            if name not in names:
                p = self.people.pop(name)
                for page in self.pages:
                    page.event({"type": "left", "name": name, "slot": p.slot})
        for name in sorted(names):
            p = self.people.get(name)
            if p is None:
                if len(self.people) >= 255:
                    continue
                p = self.people[name] = _Participant(name, self._slot())
            got = self.rx.head_of(name)
            if got is None:
                continue
            if p.glb is not None and self.pages and not self.gateway.has_glb(p.glb):
                p.key = None                               # its file was dropped from the cache: again
            if got[2] != p.key and not p.building:
                self._choose(p, *got)
            frames = self.rx.take(name)
            if frames and p.rig is not None:
                number, _, values = frames[-1]
                v = np.asarray(p.rig.clamp(np.asarray(values[:FAP_COUNT], float)), np.float32)
                p.frame = pack_frame(p.slot, number, v)
                for page in self.pages:
                    if page.only in (None, name):
                        page.frame(p.slot, p.frame)

    def _choose(self, p: _Participant, head, rig, key) -> None:
        """The best file for ``p``'s current head: its own, built already (by any room,
        any earlier page: the cache is by FDP digest), else a file of its own face built
        before while this Receiver still has the generic head standing in, else the file
        of the head it has, built now (the one shown meanwhile stays)."""
        name = p.name
        digest = self.rx.fdp_digest(name)
        h = self.rx.health(name)
        again = self.rx.head_of(name)
        if again is None or again[2] != key:
            return                                         # it changed meanwhile: next round
        # the head read is personalised if the receiver said so with the same head key
        # read before and after (a new head, personalised or after a rejoin, has a new key)
        own = bool(h is not None and h.personalised)
        p.rig = rig
        want = glb_key(digest if own else "", head)
        gid = None
        if not own and digest:                         # the generic head stands in: its own file, if built
            gid = self.gateway.cached_face(digest)
            own = gid is not None
        if gid is None:
            gid = self.gateway.cached(want)
        if gid is not None:
            p.key = key
            self._show(p, gid, own, digest if own else "")
            return
        p.key, p.building = key, True
        asyncio.ensure_future(self._export(p, head, rig, want, own, digest if own else ""))

    async def _export(self, p: _Participant, head, rig, want, own: bool, digest: str) -> None:
        try:
            gid = await self.gateway.glb_for(want, head, rig)
        except Exception as exc:                       # noqa: BLE001 - one face that cannot be exported
            log.warning("cannot export the head of %s to glTF: %s", p.name, exc)
            gid = None
        p.building = False
        if self.stopped or self.people.get(p.name) is not p:
            return                                     # (the file stays cached for the next page)
        if gid is None:
            for page in self.pages:
                page.event({"type": "error", "name": p.name, "error": "this face cannot be shown in the browser"})
            return
        self._show(p, gid, own, digest)
        self.update()                                  # the head may have changed meanwhile

    def _show(self, p: _Participant, gid: str, own: bool, digest: str) -> None:
        if p.glb == gid:
            return
        if not own and p.personalised and self.gateway.has_glb(p.glb) and p.digest == self.rx.fdp_digest(p.name):
            return                                     # never the generic head over the face's own
        p.glb, p.personalised, p.digest = gid, own, digest
        for page in self.pages:
            self.introduce(page, p)

    def introduce(self, page: _Page, p: _Participant) -> None:
        if p.glb is None or page.only not in (None, p.name):
            return
        page.event({"type": "participant", "name": p.name, "slot": p.slot, "glb": f"/.glb/{p.glb}.glb",
                    "personalised": p.personalised})
        if p.frame is not None:
            page.frame(p.slot, p.frame)


def glb_key(digest: str, head) -> tuple:
    """What a viewer's glTF of ``head`` is cached by: the FDP digest of a personalised head
    ('' for the generic head, standing in or the participant's own) and the look it wears
    (``head.look``: the FDP's, None for the default): the same key, the same file."""
    return (digest, getattr(head, "look", None))


class WatchGateway:
    """Pages, taps and glTF heads of one :class:`~.server.RoomServer`."""

    def __init__(self, server, export):
        """``export(head, rig) -> bytes``: a head as a ``.glb``, built in a worker process
        when it is a function of this package (writing a glTF holds the GIL for a second:
        in a thread it would stall the relay), else in a worker thread."""
        self.server = server
        self.export = export
        self._export_in_worker = getattr(export, "__module__", "").startswith("mpeg4face.")
        self.rooms: dict[str, _RoomWatch] = {}
        self.pages = 0
        self._pool = concurrent.futures.ThreadPoolExecutor(1, "gltf")
        self._glbs: collections.OrderedDict = collections.OrderedDict()     # id -> (key, bytes), oldest first
        self._ids: dict[tuple, str] = {}               # key (glb_key) -> id
        self._bytes = 0
        self._building: dict[tuple, asyncio.Future] = {}
        self._warming: asyncio.Future | None = None
        self._static = _static_files()

    def close(self) -> None:
        for w in list(self.rooms.values()):
            w.stop()
        self.rooms.clear()
        if self._warming is not None:
            self._warming.cancel()
        self._pool.shutdown(wait=False, cancel_futures=True)

    def forget(self, w: _RoomWatch) -> None:
        """Drop a watched room: its tap, Receiver and participants (its files stay cached)."""
        w.stop()
        if self.rooms.get(w.room) is w:
            del self.rooms[w.room]

    # ---------------------------------------------------------------- glTF heads
    def warm(self) -> None:
        """Build the generic head's file now (once, in the worker thread), when a viewer
        page is first asked for: by the time its WebSocket says hello, the file every
        participant shows while its FDP is personalised may be ready."""
        if self._warming is not None:
            return
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:                           # not on the server's loop (a tool, the fuzzer)
            return
        self._warming = loop.create_task(self._warm())

    async def _warm(self) -> None:
        try:
            head, rig = await asyncio.get_running_loop().run_in_executor(self._pool, _generic_head_and_rig)
            await self.glb_for(glb_key("", head), head, rig)
        except Exception as exc:                       # noqa: BLE001 - the pages build it again when needed
            log.warning("cannot build the generic head's glTF: %s", exc)

    def has_glb(self, gid: str | None) -> bool:
        return gid is not None and gid in self._glbs

    def cached(self, key: tuple) -> str | None:
        """The id of the file for ``key`` (:func:`glb_key`) if it is built."""
        gid = self._ids.get(key)
        if gid is None or gid not in self._glbs:
            return None
        self._glbs.move_to_end(gid)
        return gid

    def cached_face(self, digest: str) -> str | None:
        """The newest file of the personalised face of FDP ``digest``, in whatever look."""
        for gid in reversed(self._glbs):
            if self._glbs[gid][0][0] == digest:
                return self.cached(self._glbs[gid][0])
        return None

    async def glb_for(self, key: tuple, head, rig) -> str:
        """The id of ``head``'s glTF, cached by ``key`` (:func:`glb_key`): built once (one at
        a time, in the worker thread), kept for the last MAX_GLBS / MAX_GLB_BYTES."""
        gid = self.cached(key)
        if gid is not None:
            return gid
        pending = self._building.get(key)
        if pending is not None:
            await pending
            gid = self.cached(key)
            if gid is None:
                raise RuntimeError("built, then dropped at once")
            return gid
        if self._export_in_worker:
            pending = asyncio.wrap_future(shared_pool().submit(self.export, head, rig, timeout=MAX_GLB_SECONDS))
        else:
            pending = asyncio.get_running_loop().run_in_executor(self._pool, self.export, head, rig)
        self._building[key] = pending
        try:
            data = await pending
        finally:
            self._building.pop(key, None)
        gid = secrets.token_hex(16)
        self._glbs[gid] = (key, data)
        self._ids[key] = gid
        self._bytes += len(data)
        while len(self._glbs) > 1 and (len(self._glbs) > MAX_GLBS or self._bytes > MAX_GLB_BYTES):
            _, (old_key, old) = self._glbs.popitem(last=False)
            self._bytes -= len(old)
            if self._ids.get(old_key) is not None and self._ids[old_key] not in self._glbs:
                del self._ids[old_key]
        return gid

    # ---------------------------------------------------------------- HTTP
    def http(self, path: str, query: str) -> tuple[int, str, bytes]:
        """``(status, content type, body)`` for a plain HTTP GET."""
        parts = [p for p in path.split("/") if p]
        if not parts:
            return 200, _STATIC_TYPES[".html"], self._static["index.html"]
        if parts[0] == ".static":
            body = self._static.get("/".join(parts[1:]))
            if body is None:
                return 404, _STATIC_TYPES[""], b"no such file\n"
            suffix = "." + parts[-1].rsplit(".", 1)[-1] if "." in parts[-1] else ""
            return 200, _STATIC_TYPES.get(suffix, "application/octet-stream"), body
        if parts[0] == ".glb" and len(parts) == 2 and parts[1].endswith(".glb"):
            if not self.token_ok(_query_value(query, "token")):
                return 403, _STATIC_TYPES[""], b"wrong or missing token\n"
            got = self._glbs.get(parts[1][:-4])
            if got is None:
                return 404, _STATIC_TYPES[""], b"no such head (gone, or not built yet)\n"
            return 200, "model/gltf-binary", got[1]
        from ..decoder.stream import protocol as proto

        try:
            if len(parts) > 2:
                raise proto.ProtocolError("too long")
            for p in parts:
                proto.check_name(p)
        except proto.ProtocolError:
            return 404, _STATIC_TYPES[""], b"the viewer is at /ROOM or /ROOM/NAME\n"
        self.warm()
        return 200, _STATIC_TYPES[".html"], self._static["viewer.html"]

    def token_ok(self, token) -> bool:
        want = self.server.token
        return want is None or (isinstance(token, str) and hmac.compare_digest(token.encode(), want.encode()))

    def csp(self) -> str:
        """The pages' Content-Security-Policy (the viewer's import map by its hash)."""
        return self._static[".csp"].decode()

    # ---------------------------------------------------------------- pages
    async def page(self, ws, room: str, only: str | None) -> None:
        """Serve one page's WebSocket until it goes (``room`` and ``only`` checked)."""
        if self.pages >= MAX_WATCHERS:
            await _refuse(ws, "the server has as many viewers as it takes", retry=True)
            return
        try:
            first = await asyncio.wait_for(ws.recv(), HELLO_TIMEOUT)
        except asyncio.TimeoutError:
            await _refuse(ws, f"no hello within {HELLO_TIMEOUT:g} s")
            return
        hello = page_hello(first)
        if hello is None:
            await _refuse(ws, "the first message must be a JSON hello")
            return
        if not self.token_ok(hello.get("token")):
            self.server.stats["bad_token"] += 1
            await _refuse(ws, "wrong or missing token")
            return
        self.warm()
        w = self.rooms.get(room)
        if w is None:
            # made in a thread: the first Receiver loads the generic head and its rig (a
            # second or two) while the loop relays everyone's streams
            rx = await asyncio.get_running_loop().run_in_executor(None, _new_receiver)
            w = self.rooms.get(room)                   # another page's, made meanwhile
            if w is not None:
                rx.close()
            elif len(self.rooms) >= MAX_WATCHED_ROOMS and all(x.pages for x in self.rooms.values()):
                rx.close()
                await _refuse(ws, "the server watches as many rooms as it takes", retry=True)
                return
            else:
                if len(self.rooms) >= MAX_WATCHED_ROOMS:
                    self.forget(min((x for x in self.rooms.values() if not x.pages), key=lambda x: x.idle_since))
                w = self.rooms[room] = _RoomWatch(self, room, rx)
                w.start()
        if len(w.pages) >= MAX_ROOM_WATCHERS:
            await _refuse(ws, "the room has as many viewers as it takes", retry=True)
            return
        page = _Page(ws, only)
        w.pages.add(page)
        self.pages += 1
        self.server.stats["viewers"] += 1
        writer = asyncio.ensure_future(page.write_loop())
        try:
            page.event({"type": "welcome", "room": room, "only": only, "server": self.server.id})
            for p in list(w.people.values()):
                w.introduce(page, p)
            w.update()
            budget = _Budget(MAX_PAGE_MESSAGES_PER_SECOND)
            while not page.closed:
                try:
                    data = await asyncio.wait_for(ws.recv(), 1.0)
                except asyncio.TimeoutError:
                    continue
                if len(data) > MAX_PAGE_MESSAGE or not budget.take():
                    await _refuse(ws, "a viewer sends hellos and keep-alives only")
                    break
        except Exception:                              # noqa: BLE001 - the page went away
            pass
        finally:
            page.closed = True
            page.wake.set()
            writer.cancel()
            w.pages.discard(page)
            self.pages -= 1
            if not w.pages:
                w.idle_since = time.monotonic()    # it lingers LINGER seconds (its poller drops it)


#: the generic head and its rig are loaded once (functools.cache), by whichever thread
#: comes first: the lock keeps two threads from loading two of them
_GENERIC_LOCK = threading.Lock()


def _new_receiver() -> Receiver:
    with _GENERIC_LOCK:
        return Receiver(personalise=True, background=True)


def _generic_head_and_rig() -> tuple:
    from ..decoder.face.head import load_generic_head
    from ..decoder.face.rig import generic_rig

    with _GENERIC_LOCK:
        return load_generic_head(), generic_rig()


class _Budget:
    def __init__(self, per_second: float):
        self.rate, self.tokens, self.t = float(per_second), float(per_second), time.monotonic()

    def take(self) -> bool:
        now = time.monotonic()
        self.tokens = min(self.rate, self.tokens + (now - self.t) * self.rate)
        self.t = now
        if self.tokens < 1:
            return False
        self.tokens -= 1
        return True


def page_hello(first) -> dict | None:
    """A page's first message as a JSON object, or None when it is not one."""
    if isinstance(first, bytes) or len(first) > MAX_PAGE_MESSAGE:
        return None
    try:
        doc = json.loads(first)
    except (ValueError, RecursionError):        # not JSON, or nested beyond the decoder's stack
        return None
    return doc if isinstance(doc, dict) else None


async def _refuse(ws, why: str, retry: bool = False) -> None:
    try:
        await ws.send(json.dumps({"type": "error", "error": why, "fatal": True, "retry": retry}))
        await ws.close(1008, why[:100])
    except Exception:                                  # noqa: BLE001
        pass


def _query_value(query: str, key: str) -> str | None:
    import urllib.parse

    try:
        values = urllib.parse.parse_qs(query, max_num_fields=16).get(key)
    except ValueError:                                 # more fields than any page sends
        return None
    return values[0] if values else None


def _static_files() -> dict[str, bytes]:
    """The page and the vendored three.js, read once (package data, net/web/), and the
    Content-Security-Policy that admits the viewer's inline import map."""
    import base64
    import hashlib
    import re

    root = resources.files(__package__).joinpath("web")
    out = {}

    def walk(node, prefix=""):
        for child in node.iterdir():
            if child.is_dir():
                walk(child, prefix + child.name + "/")
            elif child.name.endswith((".js", ".html", ".css")) or child.name == "LICENSE":
                out[prefix + child.name] = child.read_bytes()

    walk(root)
    hashes = []
    for m in re.finditer(rb'<script type="importmap">(.*?)</script>', out.get("viewer.html", b""), re.DOTALL):
        hashes.append("'sha256-" + base64.b64encode(hashlib.sha256(m.group(1)).digest()).decode() + "'")
    out[".csp"] = ("default-src 'none'; script-src 'self' " + " ".join(hashes) + "; connect-src 'self' ws: wss: blob:; "
                   "img-src 'self' blob: data:; style-src 'self' 'unsafe-inline'; base-uri 'none'; "
                   "form-action 'self'").encode()
    return out
