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
  header's FDP is checked with the file limits (in a worker thread) and refused for
  that sender only.
"""
from __future__ import annotations

import asyncio
import collections
import concurrent.futures
import hashlib
import hmac
import logging
import secrets
import socket as _socket
import time
from dataclasses import dataclass, field

from ..decoder.errors import InputError
from ..decoder.limits import (MAX_BYTES_PER_SECOND, MAX_HEADERS_PER_MINUTE, MAX_MESSAGE_BYTES,
                              MAX_MESSAGES_PER_SECOND, MAX_QUEUED_BYTES, MAX_QUEUED_MESSAGES, MAX_ROOM_CONNECTIONS,
                              MAX_ROOM_SENDERS)
from ..decoder.stream import protocol as proto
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

    def __init__(self, bus=None, token: str | None = None, server_id: str | None = None, export=None):
        """``export(head, rig) -> bytes`` (a head as a ``.glb``) turns on the browser
        viewer (:mod:`.watch`): ``http://HOST:PORT/ROOM`` is a page showing the room."""
        self.bus = bus if bus is not None else LocalBus()
        self.token = token
        self.id = server_id or secrets.token_hex(4)
        self.senders: dict[str, dict[str, _Sender]] = collections.defaultdict(dict)
        self.conns: dict[str, set[_Connection]] = collections.defaultdict(set)
        self.slots: dict[str, dict[str, int]] = collections.defaultdict(dict)
        self.relay_latency: collections.deque = collections.deque(maxlen=100_000)
        self.stats = collections.Counter()
        self._pool = concurrent.futures.ThreadPoolExecutor(2, "fdp-check")
        self._check = asyncio.Semaphore(1)      # one FDP checked at a time (an image may take 200 MB)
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

        state = await self.bus.start(self.id, self._on_bus)
        now = time.monotonic()
        for (room, name), (header, gop) in state.items():
            if name not in self.senders[room]:
                self.senders[room][name] = _Sender(room, name, header, "kept", gop=list(gop), last_data=now)
                self._slot(room, name)
        self._server = await serve(self._handle, host, port, ssl=ssl, max_size=MAX_MESSAGE_BYTES, max_queue=4,
                                   compression=None, ping_interval=5, ping_timeout=10, close_timeout=2,
                                   write_limit=256 * 1024, process_request=self._http)
        self.port = self._server.sockets[0].getsockname()[1]
        self._spawn(self._watch())
        self._pool.submit(_warm_fdp_reader)
        return self.port

    async def close(self) -> None:
        if self.viewer is not None:
            self.viewer.close()
        for t in list(self._tasks):
            t.cancel()
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()
        await self.bus.close()
        self._pool.shutdown(wait=False, cancel_futures=True)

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
        if self.viewer is None:
            status, ctype, body = 404, "text/plain; charset=utf-8", b"this server has no browser viewer\n"
        else:
            status, ctype, body = self.viewer.http(path, query)
        self.stats["http"] += 1
        headers = Headers([("Date", formatdate(usegmt=True)), ("Connection", "close"),
                           ("Content-Length", str(len(body))), ("Content-Type", ctype),
                           ("Cache-Control", "no-store"), ("X-Content-Type-Options", "nosniff"),
                           ("Referrer-Policy", "no-referrer")])
        if self.viewer is not None and ctype.startswith("text/html"):
            headers["Content-Security-Policy"] = self.viewer.csp()
        reason = {200: "OK", 403: "Forbidden", 404: "Not Found"}.get(status, "Error")
        return Response(status, reason, headers, body)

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
                c.queue.append((_joined(slot, s.header), 0.0, mark))
                c.queued_bytes += len(s.header)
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
        self._announce(room, _joined(slot, s.header), skip=s.conn, mark=(s.name, s.version))
        for m in s.gop:
            self._announce(room, proto.relayed_au(slot, m), skip=s.conn)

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

    def _access_unit(self, s: _Sender, message: bytes, stamp: float) -> None:
        s.last_data = time.monotonic()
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
            return                              # no intra plane yet: nobody could decode it
        slot = self.slots[s.room].get(s.name)
        if slot is not None:
            self._announce(s.room, proto.relayed_au(slot, message), skip=s.conn, stamp=stamp)

    # ---------------------------------------------------------------- other processes
    def _on_bus(self, room: str, name: str, origin: str, message: bytes) -> None:
        try:
            proto.check_name(room)
            proto.check_name(name)
            msg = proto.parse_client(message, f"bus {origin}")
        except InputError:
            return
        s = self.senders.get(room, {}).get(name)
        if msg.kind == proto.HEADER:
            if s is not None and s.conn is not None:
                # the sender reconnected to another process: this connection is stale
                self.drop(s.conn, "replaced by a connection to another server")
            new = _Sender(room, name, message[1:], origin, last_data=time.monotonic())
            self._put_sender(new, "reconnected" if s is not None else None)
        elif s is None:
            return
        elif msg.kind in (proto.AU, proto.AU_RAP):
            self._access_unit(s, message, time.perf_counter())
        elif msg.kind == proto.KEEPALIVE:
            s.last_data = time.monotonic()
        elif msg.kind == proto.BYE:
            self._remove(s, "left", msg.doc.get("reason", ""))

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
        if self.token is not None and not (isinstance(token, str) and
                                           hmac.compare_digest(token.encode(), self.token.encode())):
            self.stats["bad_token"] += 1
            raise proto.ProtocolError("wrong or missing token")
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
        limit = getattr(self.bus, "max_message", None)
        if limit is not None and len(body) + 32 > limit:
            problem = (f"{len(body):,} bytes: more than this cluster's bus carries ({limit:,} bytes; raise "
                       "max_payload in the NATS server's configuration, or send a smaller texture)")
        elif msg.payload:
            async with self._check:
                problem = await asyncio.get_running_loop().run_in_executor(self._pool, _check_fdp, msg.payload,
                                                                           f"the FDP of {c.name}")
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
        self.bus.keep(c.room, c.name, body, [])
        await self.bus.publish(c.room, c.name, bytes([proto.HEADER]) + body)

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


def _check_fdp(blob: bytes, source: str) -> str:
    """'' if the FDP blob reads as a complete FDP within the limits, else why not."""
    from ..decoder.fdp.wire import unpack_fdp

    try:
        unpack_fdp(blob, source)
        return ""
    except InputError as exc:
        return str(exc)
    except Exception as exc:                        # noqa: BLE001 - a hostile FDP never stops the server
        return f"unreadable ({type(exc).__name__})"


def _warm_fdp_reader() -> None:
    from ..decoder.fdp import wire  # noqa: F401 - imported once, before the first header needs it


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
