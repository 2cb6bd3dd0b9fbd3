"""The client side of a call: one WebSocket connection to a room server that comes back
by itself (the next server in the list at once, then the same ones with a short
back-off), a sender that paces a FAP stream in real time, and a receiving loop that
feeds a :class:`~mpeg4face.decoder.receiver.Receiver`.
"""
from __future__ import annotations

import asyncio
import logging
import secrets
import time
import urllib.parse
from dataclasses import dataclass, field
from typing import Callable

from ..decoder.errors import InputError
from ..decoder.limits import MAX_MESSAGE_BYTES, MAX_MESSAGES_PER_SECOND
from ..decoder.stream import protocol as proto

log = logging.getLogger("mpeg4face.call")

#: seconds between keep-alives when nothing else is sent
KEEPALIVE_EVERY = 0.5
#: seconds between frames "as fast as possible": three quarters of the server's message rate
FAST_GAP = 1.0 / (0.75 * MAX_MESSAGES_PER_SECOND)
#: reconnection back-off (seconds): first, then doubling up to the last
RETRY_FIRST, RETRY_MAX = 0.05, 0.2


class CallError(InputError):
    """The server refused us for good (wrong token, name in use, wrong version, bad URL)."""


@dataclass
class Endpoint:
    """``ws://HOST:PORT/ROOM[/NAME]`` taken apart."""

    base: str                       # ws://HOST:PORT or wss://HOST:PORT
    room: str
    name: str | None

    @classmethod
    def parse(cls, url: str, need_name: bool | None = None) -> "Endpoint":
        u = urllib.parse.urlsplit(url)
        if u.scheme not in ("ws", "wss") or not u.netloc:
            raise CallError(f"{url!r} is not a ws:// or wss:// URL", "the server URL")
        parts = [p for p in u.path.split("/") if p]
        if not 1 <= len(parts) <= 2:
            raise CallError(f"{url!r}: the path must be /ROOM or /ROOM/NAME", "the server URL")
        try:
            room = proto.check_name(parts[0], "room")
            name = proto.check_name(parts[1], "participant name") if len(parts) == 2 else None
        except proto.ProtocolError as exc:
            raise CallError(str(exc), "the server URL") from None
        if need_name is True and name is None:
            raise CallError(f"{url!r}: sending needs a name: ws://HOST:PORT/ROOM/NAME", "the server URL")
        if need_name is False and name is not None:
            raise CallError(f"{url!r}: receiving takes ws://HOST:PORT/ROOM (use --from NAME for one participant)",
                            "the server URL")
        return cls(f"{u.scheme}://{u.netloc}", room, name)

    def url(self, base: str | None = None) -> str:
        return f"{base or self.base}/{self.room}" + (f"/{self.name}" if self.name else "")


def _base(url: str) -> str:
    """``ws://HOST:PORT`` of a fallback server's URL (its path, if any, is ignored)."""
    u = urllib.parse.urlsplit(url)
    if u.scheme not in ("ws", "wss") or not u.netloc:
        raise CallError(f"{url!r} is not a ws:// or wss:// URL", "--fallback")
    return f"{u.scheme}://{u.netloc}"


@dataclass
class ClientStats:
    connects: int = 0
    sent_messages: int = 0
    sent_bytes: int = 0
    received_messages: int = 0
    received_bytes: int = 0
    dropped_while_away: int = 0
    sent_frames: int = 0                           # access units the connection took
    sent_frame_bytes: int = 0                      # ... their bytes (the AU framing included)
    gaps: list = field(default_factory=list)       # (disconnected at, connected again at), monotonic


class CallClient:
    """One logical connection: ``run()`` connects, reconnects and stops when told.

    ``header``: the HEADER message to send after every (re)connection (a sender);
    ``on_message(bytes)``: every server message (a receiver); ``on_intra_request()``:
    the server (or a reconnection) asks for an intra plane next."""

    def __init__(self, endpoint: Endpoint, *, fallbacks: tuple[str, ...] = (), token: str | None = None,
                 send: bool = False, receive: bool = True, header: bytes | None = None,
                 on_message: Callable[[bytes], None] | None = None,
                 on_intra_request: Callable[[], None] | None = None, ssl=None):
        self.endpoint = endpoint
        self.bases = [endpoint.base] + [_base(f) for f in fallbacks]
        self.token = token
        self.sending = send
        self.receiving = receive
        self.header = header
        self.key = secrets.token_hex(16)            # proves a reconnection is us
        self.on_message = on_message
        self.on_intra_request = on_intra_request
        self.ssl = ssl
        self.stats = ClientStats()
        self.connected = asyncio.Event()
        self.welcome: dict | None = None
        self.fatal: CallError | None = None
        self._ws = None
        self._last_send = 0.0
        self._stop = asyncio.Event()
        self._down_since: float | None = None

    def stop(self) -> None:
        """Stop (from the loop's own thread; :meth:`aclose` also waits)."""
        self._stop.set()
        if self._ws is not None:
            asyncio.ensure_future(self._ws.close())

    async def aclose(self, task: asyncio.Task | None = None) -> None:
        """Stop and wait until ``task`` (the one running :meth:`run`) has ended."""
        self.stop()
        if task is not None:
            try:
                await asyncio.wait_for(task, 3)
            except BaseException:                   # noqa: BLE001 - ended one way or another
                pass

    async def send(self, message: bytes) -> bool:
        """Send now if connected (False if not: a live stream does not queue the past)."""
        ws = self._ws
        if ws is None or not self.connected.is_set():
            self.stats.dropped_while_away += 1
            return False
        try:
            await ws.send(message)
        except Exception:                           # noqa: BLE001 - the connection broke: run() reconnects
            self.stats.dropped_while_away += 1
            return False
        self._last_send = time.monotonic()
        self.stats.sent_messages += 1
        self.stats.sent_bytes += len(message)
        if message and message[0] in (proto.AU, proto.AU_RAP):
            self.stats.sent_frames += 1
            self.stats.sent_frame_bytes += len(message)
        return True

    async def bye(self, reason: str = "bye", task: asyncio.Task | None = None) -> None:
        """Say bye (if connected), close and wait for ``task`` (running :meth:`run`)."""
        if self._ws is not None and self.connected.is_set():
            try:
                await self._ws.send(proto.bye(reason))
            except Exception:                       # noqa: BLE001
                pass
        await self.aclose(task)

    async def run(self) -> None:
        """Connect and stay connected until :meth:`stop`; raises :class:`CallError` if
        the server refuses us for good."""
        from websockets.asyncio.client import connect

        delay = RETRY_FIRST
        turn = 0
        while not self._stop.is_set():
            base = self.bases[turn % len(self.bases)]
            turn += 1
            try:
                async with connect(self.endpoint.url(base), max_size=MAX_MESSAGE_BYTES, compression=None,
                                   open_timeout=3, ping_interval=5, ping_timeout=10, close_timeout=1,
                                   ssl=self.ssl if base.startswith("wss") else None, proxy=None) as ws:
                    await self._session(ws)
                    delay = RETRY_FIRST
            except CallError as exc:
                self.fatal = exc
                raise
            except Exception as exc:                # noqa: BLE001 - refused, reset, timed out: try again
                log.debug("connection to %s: %s", base, exc)
            finally:
                if self.connected.is_set():
                    self._down_since = time.monotonic()
                self.connected.clear()
                self._ws = None
            if self._stop.is_set():
                break
            if turn % len(self.bases) == 0:          # tried every server: wait a little
                try:
                    await asyncio.wait_for(self._stop.wait(), delay)
                except asyncio.TimeoutError:
                    pass
                delay = min(RETRY_MAX, delay * 2)

    async def _session(self, ws) -> None:
        await ws.send(proto.hello(self.token, receive=self.receiving, send=self.sending, key=self.key))
        first = await asyncio.wait_for(ws.recv(), 5)
        msg = proto.parse_server(first) if isinstance(first, bytes) else None
        if msg is not None and msg.kind == proto.ERROR and msg.doc.get("retry"):
            raise ConnectionError(f"the server is busy: {msg.doc.get('error', '')}")     # tried again shortly
        if msg is None or msg.kind == proto.ERROR:
            why = msg.doc.get("error", "refused") if msg is not None else "not a mpeg4face server"
            raise CallError(f"the server refused the connection: {why}", self.endpoint.url())
        if msg.kind != proto.WELCOME:
            raise CallError("the server did not welcome us", self.endpoint.url())
        self.welcome = msg.doc
        if self.header is not None:
            await ws.send(self.header)
        if self.on_intra_request is not None:
            self.on_intra_request()                 # a new server has nothing to join with yet
        self._ws = ws
        self.stats.connects += 1
        if self._down_since is not None:
            self.stats.gaps.append((self._down_since, time.monotonic()))
            self._down_since = None
        self.connected.set()
        keep = asyncio.ensure_future(self._keepalive(ws))
        try:
            async for data in ws:                  # ends when either side closes
                if self._stop.is_set():
                    break
                if isinstance(data, str):
                    continue
                self.stats.received_messages += 1
                self.stats.received_bytes += len(data)
                kind = data[0] if data else 0
                if kind == proto.INTRA_REQUEST and self.on_intra_request is not None:
                    self.on_intra_request()
                    continue
                if kind == proto.ERROR:
                    try:
                        doc = proto.parse_server(data).doc
                    except proto.ProtocolError:
                        doc = {}
                    log.warning("server: %s", doc.get("error", "?"))
                if self.on_message is not None:
                    self.on_message(data)
        finally:
            keep.cancel()
            try:
                await keep
            except BaseException:                   # noqa: BLE001 - cancelled
                pass

    async def _keepalive(self, ws) -> None:
        while True:
            await asyncio.sleep(KEEPALIVE_EVERY / 2)
            if time.monotonic() - self._last_send >= KEEPALIVE_EVERY:
                try:
                    await ws.send(proto.keepalive())
                    self._last_send = time.monotonic()
                except Exception:                   # noqa: BLE001
                    return


# ------------------------------------------------------------------ sending a stream
@dataclass
class SendReport:
    frames: int = 0
    sent: int = 0
    payload_bytes: int = 0
    wire_bytes: int = 0
    intra: int = 0
    seconds: float = 0.0


def plan_units(seq=None, fba: bytes | None = None, source: str = "", quant: int = 1,
               intra_every: int | None = None, max_error: float | None = None):
    """How a stream goes out: ``(fps, units, encoder)`` where either ``units`` is the
    list of a file stream's access units (sent as they are) or ``encoder`` codes the
    sequence's frames live.  ``max_error`` (% of the head's height): a sequence known in
    advance is coded by the rate control (:func:`~.decoder.stream.rate.encode_rd`, intra
    at most every ``intra_every`` frames) and sent plane by plane."""
    from ..decoder.stream.live import LiveEncoder, split_fba

    if fba is not None:
        fps, units = split_fba(fba, source)
        return fps, units, None
    if max_error is not None:
        from ..decoder.stream.rate import encode_rd

        fps, units = split_fba(encode_rd(seq, max_error, max_intra_period=intra_every).data, source)
        return fps, units, None
    enc = LiveEncoder(seq.fps, quant, intra_every)
    return enc.fps, None, enc


async def send_stream(client: CallClient, meta: proto.SessionMeta, seq=None, units=None, encoder=None,
                      loop: bool = False, fast: bool = False, stop: asyncio.Event | None = None,
                      on_frame: Callable[[int], None] | None = None, start_at: float | None = None) -> SendReport:
    """Send a FAP sequence (coded live by ``encoder``) or a file's access units, paced
    at the stream's frame rate from ``meta.start`` (or as fast as possible)."""
    rep = SendReport()
    fps = meta.fps
    if units is not None:
        frames = [u.frame for u in units]
    else:
        frames = [int(f) for f in seq.frame_numbers]
    if not frames:
        return rep
    period = frames[-1] + 1
    t0 = time.monotonic()
    start_mono = t0 + ((meta.start - time.time()) if start_at is None else start_at - time.time())
    lap = 0
    if encoder is not None:
        client.on_intra_request = lambda: encoder.request_intra()
    while True:
        for i, f in enumerate(frames):
            if stop is not None and stop.is_set():
                rep.seconds = time.monotonic() - t0
                return rep
            number = f + lap * period
            if fast:                                     # as fast as the server's rate limit lets through
                delay = t0 + rep.frames * FAST_GAP - time.monotonic()
            else:
                delay = start_mono + number / fps - time.monotonic()
            await asyncio.sleep(max(0.0, delay))         # always yields: a fast sender never starves the loop
            if units is not None:
                au = units[i]
                if lap and i == 0 and not au.random_access:
                    raise InputError("the stream does not start with an intra plane; it cannot loop")
                payload, rap = au.payload, au.random_access
            else:
                au, _ = encoder.encode(number, seq.masks[i], seq.values[i], seq.visemes[i], seq.expressions[i])
                payload, rap = au.payload, au.random_access
            message = proto.au(number, payload, rap)
            rep.frames += 1
            rep.intra += bool(rap)
            if await client.send(message):
                rep.sent += 1
                rep.payload_bytes += len(payload)
                rep.wire_bytes += len(message)
            if on_frame is not None:
                on_frame(number)
        if not loop:
            break
        lap += 1
    rep.seconds = time.monotonic() - t0
    return rep
