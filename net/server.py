"""The room server (``mpeg4face serve``): participants publish a session header and
access units, the server relays them to everyone else in the room.

* One connection per URL: ``ws://HOST:PORT/ROOM`` (receive only) or
  ``ws://HOST:PORT/ROOM/NAME`` (send as NAME, and receive unless the hello says not).
  The first message must be a HELLO (protocol version, token) within
  :data:`HELLO_TIMEOUT` seconds.
* A name is bound to its connection: the hello carries a secret key chosen by the
  sender; a second connection for a name in use is refused unless it shows the same
  key (a reconnection, which replaces the old connection) or the name has been silent
  for :data:`TIMEOUT` seconds.
* Fan-out never waits on a receiver: each connection has its own bounded queue and
  writer task.  A receiver that falls :data:`~mpeg4face.decoder.limits.MAX_QUEUED_MESSAGES`
  behind has its queue cut back to what it needs to catch up (each sender's header if
  it never got it, and the planes since the last intra plane); one cut too often in a
  row is closed.
* A receiver joining gets every sender's header and planes since the last intra
  plane at once, so it can show every face without waiting for an intra plane.
* A sender leaving (bye), timing out (no data for :data:`TIMEOUT` s) or reconnecting
  is announced to the room.
* Per connection: message size (WebSocket frames declaring more are refused before they
  are read), messages and bytes per second, session headers per minute; a session
  header's FDP is checked with the file limits and the network's pixel budget in a
  worker process (:mod:`..decoder.workers`: a hard time limit, a bounded address
  space, nothing on the event loop) and refused for that sender only.  Every access
  unit is decoded once here (a :class:`~..decoder.stream.live.LiveDecoder` per
  sender): one that is not a well-formed FBA plane is dropped, never relayed.
* What comes from the bus is checked exactly as what comes from a socket (the bus is
  a trust boundary too, ``docs/protocol.md``): the same message limits and rates per
  sender, the same FDP check, the same plane check, and name ownership: a header is
  taken only from the process that holds the name on the bus, and a sender's planes,
  keep-alives and bye only from the process its header came from.  A bad bus message
  is dropped and counted (``bus_refused``) and harms nobody.
* Failed tokens are throttled per address: after :data:`FREE_TOKEN_FAILURES`, each
  further failure doubles the time that address must wait before it may try again.
* Plain HTTP: GET and HEAD only (HEAD without a body); any other method is answered
  405 with ``Allow``, before the request is parsed further.
"""
from __future__ import annotations

import asyncio
import collections
import hashlib
import hmac
import logging
import secrets
import socket as _socket
import time
from dataclasses import dataclass, field

from ..decoder.errors import InputError
from ..decoder.limits import (MAX_BYTES_PER_SECOND, MAX_FDP_CHECK_SECONDS, MAX_HEADERS_PER_MINUTE, MAX_MESSAGE_BYTES,
                              MAX_MESSAGES_PER_SECOND, MAX_QUEUED_BYTES, MAX_QUEUED_MESSAGES, MAX_ROOM_CONNECTIONS,
                              MAX_ROOM_SENDERS, MAX_WIRE_IMAGE_PIXELS)
from ..decoder.stream import protocol as proto
from ..decoder.stream.live import LiveDecoder
from ..decoder.workers import WorkerError, check_fdp_job, shared_pool
from .bus import LocalBus

log = logging.getLogger("mpeg4face.serve")

HELLO_TIMEOUT = 5.0
#: seconds the bus may take to answer a name claim before this process decides alone
BUS_TIMEOUT = 1.0
#: seconds without data after which a sender is announced as timed out
TIMEOUT = 2.0
#: planes kept per sender since its last intra plane, and their bytes (beyond either,
#: the sender is asked for an intra plane and late joiners wait for it)
MAX_GOP = 4096
MAX_GOP_BYTES = 256 * 1024
#: queue cuts in a row (without the queue emptying) after which a receiver is dropped
MAX_CUTS = 8
MAX_CONNECTIONS = 1024
#: the slot byte of an event about a participant that has no slot (refused)
NO_SLOT = 255
#: the kernel's send buffer per connection (bytes): bounds what a receiver that stops
#: reading holds in the kernel, and lets its queue fill (and be cut) soon
SOCKET_SEND_BUFFER = 256 * 1024
#: failed tokens an address may send before it is throttled; then each failure doubles
#: its wait, from TOKEN_BACKOFF_S up to MAX_TOKEN_BACKOFF_S; addresses remembered
FREE_TOKEN_FAILURES = 3
TOKEN_BACKOFF_S = 0.5
MAX_TOKEN_BACKOFF_S = 60.0
MAX_THROTTLED_ADDRESSES = 4096
#: FDP digests of headers checked and accepted, kept so that a reconnection (or the
#: same face from another server) is not checked again
MAX_CHECKED_FDPS = 256
#: times the bus is asked who holds a name before a header from another process is refused
HOLDER_TRIES = 3
#: messages from the bus kept for a sender whose header is still being checked
MAX_PENDING_BUS_MESSAGES = 256
#: the HTTP methods served (the page and the heads); any other is answered 405
HTTP_METHODS = ("GET", "HEAD")


class Busy(proto.ProtocolError):
    """A refusal worth trying again later (the server or room is full)."""


class TokenBucket:
    def __init__(self, rate: float, burst: float):
        self.rate, self.burst = float(rate), float(burst)
        self.tokens = self.burst
        self.t = time.monotonic()

    def take(self, n: float = 1.0) -> bool:
        now = time.monotonic()
        self.tokens = min(self.burst, self.tokens + (now - self.t) * self.rate)
        self.t = now
        if self.tokens < n:
            return False
        self.tokens -= n
        return True


@dataclass
class _Sender:
    room: str
    name: str
    header: bytes                   # a HEADER's body (meta length, meta, FDP), the name enforced
    origin: str                     # the server the sender is connected to
    key_hash: str = ""
    gop: list = field(default_factory=list)     # AU messages (client form) since the last intra plane
    gop_bytes: int = 0
    last_data: float = 0.0          # monotonic
    conn: "_Connection | None" = None
    version: int = 0                # bumped with each new header
    joined: bytes = b""             # the JOINED message for the sender's slot (the header is a view of it)
    # every plane decoded once: a damaged one is dropped, the others go on
    decoder: LiveDecoder = field(default_factory=lambda: LiveDecoder("relay", drop_damaged=True))
    # a remote sender's rates, as a connection's (the bus is checked as a socket is)
    messages: TokenBucket = field(default_factory=lambda: TokenBucket(MAX_MESSAGES_PER_SECOND,
                                                                      2 * MAX_MESSAGES_PER_SECOND))
    bytes_in: TokenBucket = field(default_factory=lambda: TokenBucket(MAX_BYTES_PER_SECOND, 2 * MAX_BYTES_PER_SECOND))


class _Connection:
    def __init__(self, server: "RoomServer", ws, room: str, name: str | None, peer: str):
        self.server, self.ws, self.room, self.name, self.peer = server, ws, room, name, peer
        self.receive = True
        self.key_hash = ""
        self.queue: collections.deque = collections.deque()
        self.queued_bytes = 0
        self.wake = asyncio.Event()
        self.headers_written: set = set()
        self.cuts = 0
        self.closed = False
        self.header: bytes | None = None        # this sender's accepted header body
        self.messages = TokenBucket(MAX_MESSAGES_PER_SECOND, 2 * MAX_MESSAGES_PER_SECOND)
        self.bytes = TokenBucket(MAX_BYTES_PER_SECOND, 2 * MAX_BYTES_PER_SECOND)
        self.header_times: collections.deque = collections.deque()
        self.writer: asyncio.Task | None = None

    def push(self, message: bytes, stamp: float = 0.0, mark=None) -> None:
        if self.closed:
            return
        if len(self.queue) >= MAX_QUEUED_MESSAGES or self.queued_bytes + len(message) > MAX_QUEUED_BYTES:
            self.cut()
            return
        self.queue.append((message, stamp, mark))
        self.queued_bytes += len(message)
        self.wake.set()

    def cut(self) -> None:
        """The receiver is too slow: drop the planes in its queue (events stay), then
        queue what it needs to catch up."""
        kept = [q for q in self.queue if q[0][0] not in (proto.RELAYED_AU, proto.RELAYED_AU_RAP)]
        self.queue = collections.deque(kept)
        self.queued_bytes = sum(len(q[0]) for q in kept)
        self.cuts += 1
        self.server.stats["cuts"] += 1
        if self.cuts > MAX_CUTS:
            self.server.drop(self, "too slow: the receiver fell behind too often")
            return
        self.server.catch_up(self)

    async def write_loop(self) -> None:
        server = self.server
        try:
            while not self.closed:
                if not self.queue:
                    self.cuts = 0
                    self.wake.clear()
                    await self.wake.wait()
                    continue
                message, stamp, mark = self.queue.popleft()
                self.queued_bytes -= len(message)
                await self.ws.send(message)
                if stamp:
                    server.relay_latency.append(time.perf_counter() - stamp)
                    server.stats["deliveries"] += 1
                if mark is not None:
                    self.headers_written.add(mark)
        except Exception:                          # noqa: BLE001 - the peer went away
            self.closed = True


class RoomServer:
    """Rooms in memory, optionally shared with other processes through a bus."""

    def __init__(self, bus=None, token: str | None = None, server_id: str | None = None, export=None,
                 max_image_pixels: int | None = MAX_WIRE_IMAGE_PIXELS, pool=None):
        """``export(head, rig) -> bytes`` (a head as a ``.glb``) turns on the browser
        viewer (:mod:`.watch`): ``http://HOST:PORT/ROOM`` is a page showing the room.
        ``max_image_pixels``: the pixel budget of each image in an FDP; ``pool``: the
        :class:`~..decoder.workers.WorkerPool` that checks FDPs (default: the
        process's shared one)."""
        self.bus = bus if bus is not None else LocalBus()
        self.token = token
        self.id = server_id or secrets.token_hex(4)
        self.senders: dict[str, dict[str, _Sender]] = collections.defaultdict(dict)
        self.conns: dict[str, set[_Connection]] = collections.defaultdict(set)
        self.slots: dict[str, dict[str, int]] = collections.defaultdict(dict)
        self.relay_latency: collections.deque = collections.deque(maxlen=100_000)
        self.stats = collections.Counter()
        self.max_image_pixels = max_image_pixels
        self._pool = pool if pool is not None else shared_pool()
        self._checked: collections.OrderedDict = collections.OrderedDict()  # FDP digests accepted
        self._throttle: collections.OrderedDict = collections.OrderedDict()  # address -> [failures, until]
        self._bus_headers: collections.OrderedDict = collections.OrderedDict()  # (room, name) -> header times
        self._bus_pending: dict = {}            # (room, name) -> bus messages while its header is checked
        self._server = None
        self._tasks: set[asyncio.Task] = set()
        self._versions = 0                      # header versions, server-wide
        #: (room, name) -> [connection or None, key hash, monotonic time it was last held]
        self.owners: dict[tuple[str, str], list] = {}
        self.port: int | None = None
        self.connections = 0
        self.viewer = None
        if export is not None:
            from .watch import WatchGateway

            self.viewer = WatchGateway(self, export)

    # ---------------------------------------------------------------- lifetime
    async def start(self, host: str = "127.0.0.1", port: int = 8765, ssl=None) -> int:
        from websockets.asyncio.server import serve

        return_large_blocks()
        self._pool.start()
        state = await self.bus.start(self.id, self._on_bus)
        await self._adopt_kept(state)
        self._server = await serve(self._handle, host, port, ssl=ssl, max_size=MAX_MESSAGE_BYTES, max_queue=4,
                                   compression=None, ping_interval=5, ping_timeout=10, close_timeout=2,
                                   write_limit=256 * 1024, process_request=self._http,
                                   create_connection=_connection_class())
        self.port = self._server.sockets[0].getsockname()[1]
        self._spawn(self._watch())
        if self.viewer is not None:
            self.viewer.warm()                  # the generic head's file, ready before the first page
        return self.port

    async def _adopt_kept(self, state: dict) -> None:
        """The bus's kept senders (header, planes since the last intra plane), checked
        as if they had just arrived: a bad one is dropped."""
        for (room, name), (header, gop) in state.items():
            try:
                proto.check_name(room)
                proto.check_name(name)
                msg = proto.parse_client(bytes([proto.HEADER]) + header, "bus (kept state)")
                body = proto.header(msg.meta, msg.payload)[1:]
            except (InputError, ValueError):
                self.stats["bus_refused"] += 1
                continue
            if msg.meta.name != name or name in self.senders[room] or await self._fdp_problem(msg.payload, name):
                self.stats["bus_refused"] += 1
                continue
            s = _Sender(room, name, body, "kept", last_data=time.monotonic())
            for m in gop:
                if not self._plane_ok(s, m):
                    break
                s.gop.append(m)
                s.gop_bytes += len(m)
            self.senders[room][name] = s
            slot = self._slot(room, name)
            if slot is not None:
                self._bind_joined(s, slot)

    async def close(self) -> None:
        if self.viewer is not None:
            self.viewer.close()
        for t in list(self._tasks):
            t.cancel()
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()
        await self.bus.close()

    def _spawn(self, coro) -> asyncio.Task:
        t = asyncio.ensure_future(coro)
        self._tasks.add(t)
        t.add_done_callback(self._tasks.discard)
        return t

    async def _watch(self) -> None:
        """Time out silent senders."""
        while True:
            await asyncio.sleep(0.1)
            now = time.monotonic()
            for room, senders in list(self.senders.items()):
                for name, s in list(senders.items()):
                    if now - s.last_data > TIMEOUT:
                        self._remove(s, "timeout", f"no data for {TIMEOUT:g} s")

    # ---------------------------------------------------------------- in-process readers
    def tap(self, room: str, sink):
        """Receive what a receiver of ``room`` would, in this process: ``sink(bytes)`` is
        called with each server message (through the same bounded queue, cuts and
        catch-up as a connection).  Returns a handle for :meth:`untap`."""
        c = _Connection(self, _TapSocket(sink), room, None, "in-process")
        c.writer = self._spawn(c.write_loop())
        self.conns[room].add(c)
        self.catch_up(c)
        return c

    def untap(self, handle) -> None:
        handle.closed = True
        handle.wake.set()
        self.conns[handle.room].discard(handle)
        self._tidy(handle.room)

    @staticmethod
    def tap_alive(handle) -> bool:
        """False once the tap was dropped (it fell behind too often)."""
        return not handle.closed

    def _http(self, connection, request):
        """Plain HTTP GETs (not WebSocket upgrades): the browser viewer's page, its
        scripts and the participants' glTF heads."""
        if request.headers.get("Upgrade", "").lower() == "websocket":
            return None
        from email.utils import formatdate

        from websockets.datastructures import Headers
        from websockets.http11 import Response

        path, _, query = request.path.partition("?")
        self.stats["http"] += 1
        if request.method not in HTTP_METHODS:
            return method_not_allowed()
        if self.viewer is None:
            status, ctype, body = 404, "text/plain; charset=utf-8", b"this server has no browser viewer\n"
        else:
            status, ctype, body = self.viewer.http(path, query)
        # a head's file never changes under its (random) id: a page opened again keeps it
        cache = "private, max-age=3600, immutable" if status == 200 and path.startswith("/.glb/") else "no-store"
        headers = Headers([("Date", formatdate(usegmt=True)), ("Connection", "close"),
                           ("Content-Length", str(len(body))), ("Content-Type", ctype),
                           ("Cache-Control", cache), ("X-Content-Type-Options", "nosniff"),
                           ("Referrer-Policy", "no-referrer")])
        if self.viewer is not None and ctype.startswith("text/html"):
            headers["Content-Security-Policy"] = self.viewer.csp()
        reason = {200: "OK", 403: "Forbidden", 404: "Not Found"}.get(status, "Error")
        # HEAD: the GET's headers (its Content-Length included), no body
        return Response(status, reason, headers, b"" if request.method == "HEAD" else body)

    # ---------------------------------------------------------------- rooms
    def _slot(self, room: str, name: str) -> int | None:
        """The name's slot in the room (255 is never given: it means "no slot"), or None
        when every slot is taken."""
        slots = self.slots[room]
        if name not in slots:
            used = set(slots.values())
            free = next((i for i in range(NO_SLOT) if i not in used), None)
            if free is None:
                return None
            slots[name] = free
        return slots[name]

    def _announce(self, room: str, message: bytes, skip: _Connection | None = None, stamp: float = 0.0,
                  mark=None) -> None:
        """Queue one message (the same bytes for everyone) for the room's receivers."""
        for c in list(self.conns.get(room, ())):
            if c is not skip and c.receive:
                c.push(message, stamp, mark)

    def _tidy(self, room: str) -> None:
        """Forget a room nobody is in."""
        if not self.conns.get(room) and not self.senders.get(room):
            for table in (self.conns, self.senders, self.slots):
                table.pop(room, None)

    def catch_up(self, c: _Connection) -> None:
        """Queue every sender's header (if ``c`` has not had it) and planes since the
        last intra plane."""
        for s in list(self.senders.get(c.room, {}).values()):
            if s.name == c.name:
                continue
            slot = self.slots[c.room].get(s.name)
            if slot is None:
                continue
            mark = (s.name, s.version)
            if mark not in c.headers_written:
                c.queue.append((self._bind_joined(s, slot), 0.0, mark))     # the same bytes for every joiner
                c.queued_bytes += len(s.joined)
            for m in s.gop:
                c.queue.append((proto.relayed_au(slot, m), 0.0, None))
                c.queued_bytes += len(m)
        c.wake.set()

    def _put_sender(self, s: _Sender, event: str | None) -> None:
        room = s.room
        slot = self._slot(room, s.name)
        if slot is None:
            if s.conn is not None:
                self.drop(s.conn, "the room is full")
            return
        self._versions += 1
        s.version = self._versions
        self.senders[room][s.name] = s
        if event:
            self._announce(room, proto.event(slot, s.name, event), skip=s.conn)
        self._announce(room, self._bind_joined(s, slot), skip=s.conn, mark=(s.name, s.version))
        for m in s.gop:
            self._announce(room, proto.relayed_au(slot, m), skip=s.conn)

    @staticmethod
    def _bind_joined(s: _Sender, slot: int) -> bytes:
        """The sender's JOINED message for ``slot``, made once: the header the sender
        keeps becomes a view of it, so a face costs the server one copy of its FDP
        however many receivers join."""
        if len(s.joined) < 2 or s.joined[1] != slot:
            s.joined = _joined(slot, s.header)
            s.header = memoryview(s.joined)[2:]
        return s.joined

    def _plane_ok(self, s: _Sender, message: bytes) -> bool:
        """Decode an AU message's plane with the sender's decoder: False (counted) if it
        is not a well-formed plane, or cannot be decoded yet (no intra plane before)."""
        before = s.decoder.damaged
        if s.decoder.decode(message[3:]) is not None:
            return True
        if s.decoder.damaged != before:
            self.stats["au_refused"] += 1
        return False

    async def _fdp_problem(self, blob: bytes, name: str) -> str:
        """'' if the FDP blob is a complete FDP within the limits, else why not; checked
        in a worker process (never on this loop), once per distinct FDP."""
        if not blob:
            return ""
        digest = hashlib.sha256(blob).digest()
        if digest in self._checked:
            self._checked.move_to_end(digest)
            return ""
        try:
            problem = await asyncio.wrap_future(self._pool.submit(
                check_fdp_job, bytes(blob), f"the FDP of {name}", self.max_image_pixels,
                timeout=MAX_FDP_CHECK_SECONDS))
        except WorkerError as exc:
            self.stats["fdp_check_failed"] += 1
            problem = f"its check did not finish: {exc}"
        except InputError as exc:
            problem = str(exc)
        if not problem:
            self._checked[digest] = True
            while len(self._checked) > MAX_CHECKED_FDPS:
                self._checked.popitem(last=False)
        return problem

    def _remove(self, s: _Sender, event: str, detail: str = "") -> None:
        room = s.room
        if self.senders.get(room, {}).get(s.name) is not s:
            return
        del self.senders[room][s.name]
        slot = self.slots[room].pop(s.name, None)
        if slot is not None:
            self._announce(room, proto.event(slot, s.name, event, detail), skip=s.conn)
        if s.origin == self.id and event == "left":
            self._spawn(self.bus.publish(room, s.name, proto.bye(detail)))
        if s.origin == self.id or event == "timeout":
            # the sender's own server forgets it; a silence every server sees lets any
            # of them clear the kept state (its server may have died)
            self._spawn(self.bus.release(room, s.name, s.key_hash))
        owner = self.owners.get((room, s.name))
        if owner is not None and (owner[0] is None or owner[0].closed) and event in ("left", "timeout"):
            del self.owners[(room, s.name)]
        self.stats[event] += 1
        self._tidy(room)

    def _access_unit(self, s: _Sender, message: bytes, stamp: float) -> bool:
        """Keep and relay one of ``s``'s planes; False if it was dropped."""
        s.last_data = time.monotonic()
        if not self._plane_ok(s, message):
            return False                        # damaged, or nothing to predict from: nobody could show it
        if message[0] == proto.AU_RAP:
            s.gop, s.gop_bytes = [message], len(message)
        elif s.gop:
            if len(s.gop) >= MAX_GOP or s.gop_bytes + len(message) > MAX_GOP_BYTES:
                s.gop, s.gop_bytes = [], 0      # nothing to join with until the next intra plane
                if s.conn is not None:
                    s.conn.push(proto.intra_request())
            else:
                s.gop.append(message)
                s.gop_bytes += len(message)
        else:
            return False                        # no intra plane yet: nobody could decode it
        slot = self.slots[s.room].get(s.name)
        if slot is not None:
            self._announce(s.room, proto.relayed_au(slot, message), skip=s.conn, stamp=stamp)
        return True

    # ---------------------------------------------------------------- other processes
    def _on_bus(self, room: str, name: str, origin: str, message: bytes) -> None:
        """A message another process published: checked as a socket's would be (module
        notes); what fails is dropped and counted in ``bus_refused``."""
        if not self.bus_message(room, name, origin, message):
            self.stats["bus_refused"] += 1

    def bus_message(self, room: str, name: str, origin: str, message: bytes) -> bool:
        """Handle one message from the bus (``origin``: the 8-hex-digit id of the process
        that published it); False if it was dropped.  Call it on the server's loop."""
        try:
            proto.check_name(room)
            proto.check_name(name)
            if len(origin) != 8 or any(ch not in "0123456789abcdef" for ch in origin) or origin == self.id:
                return False
            msg = proto.parse_client(message, f"bus {origin}")
        except InputError:
            return False
        key = (room, name)
        pending = self._bus_pending.get(key)
        if pending is not None and pending[0] == origin and msg.kind != proto.HEADER:
            if len(pending[1]) >= MAX_PENDING_BUS_MESSAGES:
                return False
            pending[1].append(message)          # its header is being checked: applied after it
            return True
        if msg.kind == proto.HEADER:
            return self._bus_header(room, name, origin, msg)
        s = self.senders.get(room, {}).get(name)
        if s is None or s.origin != origin:
            return False                        # only the process a sender's header came from speaks for it
        if not s.messages.take() or (msg.kind != proto.HEADER and not s.bytes_in.take(len(message))):
            self.stats["rate_limited"] += 1
            return False
        if msg.kind in (proto.AU, proto.AU_RAP):
            return self._access_unit(s, message, time.perf_counter())
        if msg.kind == proto.KEEPALIVE:
            s.last_data = time.monotonic()
            return True
        if msg.kind == proto.BYE:
            self._remove(s, "left", msg.doc.get("reason", ""))
            return True
        return False                            # a hello (or anything else) has no business on the bus

    def _bus_header(self, room: str, name: str, origin: str, msg: proto.Message) -> bool:
        key = (room, name)
        times = self._bus_headers.setdefault(key, collections.deque())
        self._bus_headers.move_to_end(key)
        while len(self._bus_headers) > MAX_THROTTLED_ADDRESSES:
            self._bus_headers.popitem(last=False)
        now = time.monotonic()
        while times and times[0] < now - 60:
            times.popleft()
        if len(times) >= MAX_HEADERS_PER_MINUTE or key in self._bus_pending:
            self.stats["rate_limited"] += 1
            return False
        times.append(now)
        if msg.meta.name != name:
            return False
        try:
            body = proto.header(msg.meta, msg.payload)[1:]
        except ValueError:
            return False
        self._bus_pending[key] = (origin, [])
        self._spawn(self._adopt_bus_header(room, name, origin, body, msg.payload))
        return True

    async def _adopt_bus_header(self, room: str, name: str, origin: str, body: bytes, blob: bytes) -> None:
        """A header from the bus: taken if ``origin`` holds the name on the bus and its
        FDP passes the check; then the messages that came meanwhile are applied."""
        key = (room, name)
        try:
            owner = self.owners.get(key)
            local = owner is not None and owner[0] is not None and not owner[0].closed
            holder = None
            for attempt in range(HOLDER_TRIES):
                try:
                    holder = await asyncio.wait_for(self.bus.holder(room, name), BUS_TIMEOUT)
                except Exception:               # noqa: BLE001 - the bus cannot say now: ask again, then refuse
                    holder = None
                if holder == origin:
                    break
                await asyncio.sleep(0.1 * 2 ** attempt)   # a claim may still be on its way to the bucket
            if holder != origin:
                self.stats["bus_refused"] += 1
                self.stats["bus_name_refused"] += 1
                return
            problem = await self._fdp_problem(blob, name)
            if problem:
                self.stats["bus_refused"] += 1
                self.stats["fdp_refused"] += 1
                return
            s = self.senders.get(room, {}).get(name)
            if s is None and len(self.senders.get(room, {})) >= MAX_ROOM_SENDERS:
                self.stats["bus_refused"] += 1
                return
            if local:
                # the sender reconnected to another process (the bus says so): ours is stale
                self.drop(owner[0], "replaced by a connection to another server")
            elif s is not None and s.conn is not None:
                self.drop(s.conn, "replaced by a connection to another server")
            new = _Sender(room, name, body, origin, last_data=time.monotonic())
            self._put_sender(new, "reconnected" if s is not None else None)
        finally:
            _, later = self._bus_pending.pop(key, (None, []))
        for m in later:
            self._on_bus(room, name, origin, m)

    # ---------------------------------------------------------------- connections
    def drop(self, c: _Connection, why: str) -> None:
        if c.closed:
            return
        c.closed = True
        c.queue.clear()
        self.stats["dropped"] += 1
        self._spawn(_close(c.ws, why))

    async def _handle(self, ws) -> None:
        peer = str(ws.remote_address[0]) if ws.remote_address else "?"
        path = (ws.request.path if ws.request is not None else "/").split("?", 1)[0]
        parts = [p for p in path.split("/") if p]
        self.connections += 1
        sock = ws.transport.get_extra_info("socket") if ws.transport is not None else None
        if sock is not None:
            try:
                sock.setsockopt(_socket.SOL_SOCKET, _socket.SO_SNDBUF, SOCKET_SEND_BUFFER)
            except OSError:
                pass
        try:
            if self.connections > MAX_CONNECTIONS:
                raise Busy("the server is full")
            if parts and parts[0] == ".watch" and self.viewer is not None and 2 <= len(parts) <= 3:
                room = proto.check_name(parts[1], "room")
                only = proto.check_name(parts[2], "participant name") if len(parts) == 3 else None
                await self.viewer.page(ws, room, only)
                return
            if not 1 <= len(parts) <= 2:
                raise proto.ProtocolError(f"the path must be /ROOM or /ROOM/NAME, not {path[:80]!r}")
            room = proto.check_name(parts[0], "room")
            name = proto.check_name(parts[1], "participant name") if len(parts) == 2 else None
            c = _Connection(self, ws, room, name, peer)
            await self._session(c)
        except proto.ProtocolError as exc:
            self.stats["refused"] += 1
            await _close(ws, str(exc), retry=isinstance(exc, Busy))
        except Exception as exc:                    # noqa: BLE001 - one peer never harms another
            if not _is_disconnect(exc):
                log.warning("connection from %s failed: %s", peer, exc)
        finally:
            self.connections -= 1

    async def _session(self, c: _Connection) -> None:
        try:
            first = await asyncio.wait_for(c.ws.recv(), HELLO_TIMEOUT)
        except asyncio.TimeoutError:
            raise proto.ProtocolError(f"no hello within {HELLO_TIMEOUT:g} s") from None
        if isinstance(first, str):
            raise proto.ProtocolError("text messages are not part of the protocol")
        msg = proto.parse_client(first, c.peer)
        if msg.kind != proto.HELLO:
            raise proto.ProtocolError("the first message must be a hello")
        token = msg.doc.get("token")
        if self.token is not None:
            self.check_throttle(c.peer)
            if not (isinstance(token, str) and hmac.compare_digest(token.encode(), self.token.encode())):
                self.stats["bad_token"] += 1
                self.token_failed(c.peer)
                raise proto.ProtocolError("wrong or missing token")
            self._throttle.pop(c.peer, None)
        c.receive = bool(msg.doc.get("receive", True))
        sending = bool(msg.doc.get("send", False))
        if sending and c.name is None:
            raise proto.ProtocolError("sending needs a name: connect to /ROOM/NAME")
        if len(self.conns[c.room]) >= MAX_ROOM_CONNECTIONS:
            raise Busy("the room is full")
        if sending:
            c.key_hash = hashlib.sha256(str(msg.doc.get("key", "")).encode()).hexdigest()
            await self._claim(c)
        else:
            c.name = None                       # a receiver only: its name plays no part
        await c.ws.send(proto.welcome(c.room, c.name if sending else None, self.id,
                                      {"max_message_bytes": MAX_MESSAGE_BYTES,
                                       "messages_per_second": MAX_MESSAGES_PER_SECOND,
                                       "bytes_per_second": MAX_BYTES_PER_SECOND}))
        c.writer = self._spawn(c.write_loop())
        self.conns[c.room].add(c)
        if c.receive:
            self.catch_up(c)
        left = None
        try:
            async for data in c.ws:
                if c.closed:
                    break
                left = await self._message(c, data, sending)
                data = None                     # a header's raw bytes are not kept while the peer is quiet
                if left is not None:
                    break
        finally:
            c.closed = True
            c.wake.set()
            self.conns[c.room].discard(c)
            s = self.senders.get(c.room, {}).get(c.name) if c.name else None
            if s is not None and s.conn is c:
                if left is not None:
                    self._remove(s, "left", left)
                else:
                    s.conn = None               # a drop without a bye: times out unless it reconnects
            owner = self.owners.get((c.room, c.name)) if c.name else None
            if owner is not None and owner[0] is c:
                owner[0], owner[2] = None, time.monotonic()
                if left is not None or c.header is None:    # gone for good, or never sent a face
                    self._release(c.room, c.name, c.key_hash)
            self._tidy(c.room)

    async def _claim(self, c: _Connection) -> None:
        """Bind the name to this connection, or refuse it.  The name is free, or held by
        a connection with the same key (a reconnection: that one is replaced), or it
        has been silent for TIMEOUT seconds; across processes the bus decides too."""
        room, name = c.room, c.name
        now = time.monotonic()
        owner = self.owners.get((room, name))
        s = self.senders.get(room, {}).get(name)
        alive = s is not None and now - s.last_data <= TIMEOUT
        if owner is not None and not hmac.compare_digest(owner[1], c.key_hash):
            held = owner[0] is not None and not owner[0].closed
            if held or alive or now - owner[2] <= TIMEOUT:
                self.stats["name_in_use"] += 1
                raise proto.ProtocolError(f"the name {name!r} is in use in room {room!r}")
        if owner is None and sum(1 for r, _ in self.owners if r == room) >= MAX_ROOM_SENDERS:
            raise Busy("the room has as many senders as it takes")
        try:
            ok = await asyncio.wait_for(self.bus.claim(room, name, c.key_hash, alive), BUS_TIMEOUT)
        except (asyncio.TimeoutError, Exception):      # noqa: BLE001 - the bus is away: this process decides
            ok = True
        if not ok:
            self.stats["name_in_use"] += 1
            raise proto.ProtocolError(f"the name {name!r} is in use in room {room!r}")
        if owner is not None and owner[0] is not None and owner[0] is not c:
            self.drop(owner[0], "replaced by a new connection")
        self.owners[(room, name)] = [c, c.key_hash, now]

    def _release(self, room: str, name: str, key_hash: str) -> None:
        owner = self.owners.get((room, name))
        if owner is not None and owner[1] == key_hash:
            del self.owners[(room, name)]
        self._spawn(self.bus.release_owner(room, name, key_hash))

    def check_throttle(self, address: str) -> None:
        """Refuse ``address`` while it waits after failed tokens (:class:`Busy`: the
        refusal says when it may try again)."""
        got = self._throttle.get(address)
        if got is not None:
            wait = got[1] - time.monotonic()
            if wait > 0:
                self.stats["throttled"] += 1
                raise Busy(f"too many wrong tokens from this address: try again in {wait:.1f} s")

    def token_failed(self, address: str) -> None:
        """Count a failed token from ``address``: after FREE_TOKEN_FAILURES, each one
        doubles its wait (the viewer's page hello counts too)."""
        got = self._throttle.pop(address, None) or [0, 0.0]
        got[0] += 1
        if got[0] > FREE_TOKEN_FAILURES:
            got[1] = time.monotonic() + min(MAX_TOKEN_BACKOFF_S,
                                            TOKEN_BACKOFF_S * 2.0 ** (got[0] - FREE_TOKEN_FAILURES - 1))
        self._throttle[address] = got
        while len(self._throttle) > MAX_THROTTLED_ADDRESSES:
            self._throttle.popitem(last=False)

    def _owns(self, c: _Connection) -> bool:
        owner = self.owners.get((c.room, c.name))
        return owner is not None and owner[0] is c and not c.closed

    async def _message(self, c: _Connection, data, sending: bool) -> str | None:
        """Handle one message; returns the bye's reason when the peer says bye."""
        if isinstance(data, str):
            raise proto.ProtocolError("text messages are not part of the protocol")
        if not c.messages.take():
            self.stats["rate_limited"] += 1
            raise proto.ProtocolError(f"more than {MAX_MESSAGES_PER_SECOND} messages/s")
        kind = data[0] if data else 0
        if kind != proto.HEADER and not c.bytes.take(len(data)):
            self.stats["rate_limited"] += 1
            raise proto.ProtocolError(f"more than {MAX_BYTES_PER_SECOND:,} bytes/s")
        stamp = time.perf_counter()
        msg = proto.parse_client(data, c.peer)
        if msg.kind == proto.BYE:
            return msg.doc.get("reason", "") or "bye"
        if msg.kind == proto.KEEPALIVE:
            s = self.senders.get(c.room, {}).get(c.name) if c.name else None
            if s is not None and s.conn is c:
                s.last_data = time.monotonic()
                self._spawn(self.bus.publish(c.room, c.name, bytes(data)))
            return None
        if not sending:
            raise proto.ProtocolError("this connection did not say it sends")
        if msg.kind == proto.HELLO:
            raise proto.ProtocolError("a second hello")
        if msg.kind == proto.HEADER:
            await self._header(c, msg)
            return None
        # an access unit
        if not self._owns(c):
            raise proto.ProtocolError(f"the name {c.name!r} now belongs to another connection")
        s = self.senders.get(c.room, {}).get(c.name)
        if s is None or s.conn is not c:
            if c.header is None:
                return None                     # no accepted header (refused, or not yet): ignored
            s = _Sender(c.room, c.name, c.header, self.id, c.key_hash, conn=c, last_data=time.monotonic())
            self._put_sender(s, "reconnected")  # back after a timeout
            # the timeout released the name and the header on the bus: take them back, so
            # that the other processes (which check who holds a name) follow again
            try:
                await asyncio.wait_for(self.bus.claim(c.room, c.name, c.key_hash, False), BUS_TIMEOUT)
            except (asyncio.TimeoutError, Exception):      # noqa: BLE001 - the bus is away: it learns on its return
                pass
            self.bus.keep(c.room, c.name, bytes(s.header), [])
            await self.bus.publish(c.room, c.name, bytes([proto.HEADER]) + s.header)
        data = bytes(data)
        self._access_unit(s, data, stamp)
        self.bus.keep(c.room, c.name, None, s.gop)
        await self.bus.publish(c.room, c.name, data)
        return None

    async def _header(self, c: _Connection, msg: proto.Message) -> None:
        now = time.monotonic()
        while c.header_times and c.header_times[0] < now - 60:
            c.header_times.popleft()
        if len(c.header_times) >= MAX_HEADERS_PER_MINUTE:
            raise proto.ProtocolError(f"more than {MAX_HEADERS_PER_MINUTE} session headers a minute")
        c.header_times.append(now)
        if not self._owns(c):
            raise proto.ProtocolError(f"the name {c.name!r} now belongs to another connection")
        msg.meta.name = c.name                  # nobody can send as someone else
        try:
            body = proto.header(msg.meta, msg.payload)[1:]
        except ValueError as exc:               # fields that do not survive being written again
            raise proto.ProtocolError(f"session header: {exc}") from None
        problem = ""
        limit = self.bus.max_message
        if limit is not None and len(body) + 32 > limit:
            problem = (f"{len(body):,} bytes: more than this cluster's bus carries ({limit:,} bytes; raise "
                       "max_payload in the NATS server's configuration, or send a smaller texture)")
        elif msg.payload:
            problem = await self._fdp_problem(msg.payload, c.name)
            if not self._owns(c):               # replaced or gone while the FDP was checked
                return
        if problem:
            self.stats["fdp_refused"] += 1
            c.header = None
            await c.ws.send(proto.error(f"session header refused: {problem}", fatal=False))
            self._announce(c.room, proto.event(NO_SLOT, c.name, "refused", problem[:300]), skip=c)
            old = self.senders[c.room].get(c.name)
            if old is not None and old.conn is c:
                self._remove(old, "left", "its new session header was refused")
            return
        c.header = body
        old = self.senders[c.room].get(c.name)
        s = _Sender(c.room, c.name, body, self.id, c.key_hash, conn=c, last_data=now)
        self._put_sender(s, "reconnected" if old is not None else None)
        c.header = s.header                     # the view of the JOINED message, not a second copy
        self.bus.keep(c.room, c.name, bytes(s.header), [])
        await self.bus.publish(c.room, c.name, bytes([proto.HEADER]) + s.header)

    def summary(self) -> dict:
        lat = sorted(self.relay_latency)
        pick = (lambda q: lat[min(len(lat) - 1, int(q * len(lat)))] * 1000.0) if lat else (lambda q: None)
        return {"server": self.id, "bus": self.bus.kind, "rooms": {r: sorted(s) for r, s in self.senders.items() if s},
                "connections": sum(len(c) for c in self.conns.values()), "relay_p50_ms": pick(0.5),
                "relay_p95_ms": pick(0.95), **self.stats}


class _TapSocket:
    """What a connection writes to, for an in-process reader (:meth:`RoomServer.tap`)."""

    remote_address = ("in-process", 0)

    def __init__(self, sink):
        self.sink = sink

    async def send(self, message) -> None:
        if isinstance(message, (bytes, bytearray)):
            self.sink(bytes(message))

    async def close(self, code: int = 1000, reason: str = "") -> None:
        pass


def _joined(slot: int, header_body: bytes) -> bytes:
    return bytes([proto.JOINED, slot]) + header_body


#: allocations from this size up are mapped on their own and given back when freed
LARGE_BLOCK_BYTES = 1 << 20


def return_large_blocks() -> None:
    """Have the C allocator map every block of LARGE_BLOCK_BYTES or more on its own
    (``mallopt(M_MMAP_THRESHOLD)``), so that the transient copies of a large session
    header go back to the system when freed: by default glibc raises that threshold
    to the largest block freed, and a few 12 MB headers would then stay in the heap."""
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.mallopt(-3, LARGE_BLOCK_BYTES)     # M_MMAP_THRESHOLD (glibc); elsewhere a no-op or absent
    except (OSError, AttributeError):
        pass


def method_not_allowed():
    """The answer to an HTTP method this server does not serve."""
    from email.utils import formatdate

    from websockets.datastructures import Headers
    from websockets.http11 import Response

    body = b"method not allowed: GET or HEAD\n"
    return Response(405, "Method Not Allowed", Headers([
        ("Date", formatdate(usegmt=True)), ("Connection", "close"), ("Allow", ", ".join(HTTP_METHODS)),
        ("Content-Length", str(len(body))), ("Content-Type", "text/plain; charset=utf-8")]), body)


def _connection_class():
    from websockets.asyncio.server import ServerConnection

    class MethodCheckedConnection(ServerConnection):
        """A connection that answers an HTTP method other than GET or HEAD with 405
        from its request line, before websockets parses the rest (which closes the
        connection without an answer when a request has a body, as a POST does)."""

        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.request_start = b""
            self.method_checked = False

        def data_received(self, data: bytes) -> None:
            if self.method_checked:
                super().data_received(data)
                return
            self.request_start += data
            method, space, _ = self.request_start[:16].partition(b" ")
            if not space and len(self.request_start) < 16:
                return                          # the rest of the method is still to come
            self.method_checked = True
            held, self.request_start = self.request_start, b""
            if not space or method.decode("latin-1") not in HTTP_METHODS:
                self.transport.write(method_not_allowed().serialize())
                self.transport.close()
                return
            super().data_received(held)

    return MethodCheckedConnection


async def _close(ws, why: str, retry: bool = False) -> None:
    try:
        await ws.send(proto.error(why, fatal=True, retry=retry))
    except Exception:                               # noqa: BLE001
        pass
    try:
        await ws.close(1008, why[:100])
    except Exception:                               # noqa: BLE001
        pass


def _is_disconnect(exc: Exception) -> bool:
    from websockets.exceptions import ConnectionClosed

    return isinstance(exc, (ConnectionClosed, ConnectionError, asyncio.IncompleteReadError))
