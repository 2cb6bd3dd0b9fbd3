"""The fuzzer's bus cases (``bench --fuzz``, targets ``net-client`` and ``net-receiver``):
what a process holding the bus's credentials could publish, run through a room server's
bus handler (:meth:`~.net.server.RoomServer.bus_message`) and on to a receiver.

An input is a run of bus records, each framed as the server's byte stream frames
messages (u32 length, then the record): ``u8 room length, room, u8 name length, name,
8 bytes origin, message`` (the message as a sender writes it).  The server has no
network and no worker processes here: the bus is a stand-in that says the publisher
holds every name, and FDPs are checked inline (the same function the workers run).
What must hold: the handler never raises, whatever it relays decodes at a receiver
without an exception, and the faces it shows stay finite.
"""
from __future__ import annotations

import asyncio
import concurrent.futures
import struct

import numpy as np

ORIGIN = b"0badc0de"


class Failure(Exception):
    """An invariant of the bus path broken (the fuzzer reports it)."""


class _InlinePool:
    """Runs a job at once in this process (the fuzzer's parsers run in their own)."""

    @staticmethod
    def start():
        return None

    @staticmethod
    def submit(fn, *args, timeout: float = 10.0):
        future: concurrent.futures.Future = concurrent.futures.Future()
        try:
            future.set_result(fn(*args))
        except BaseException as exc:            # noqa: BLE001 - handed to the server as a worker's failure
            future.set_exception(exc)
        return future


class _Bus:
    kind = "fuzz"
    max_message = None

    def __init__(self):
        self.on_message = None

    async def start(self, server_id, on_message):
        self.on_message = on_message
        return {}

    async def publish(self, room, name, message):
        pass

    async def claim(self, room, name, key_hash, alive):
        return True

    async def holder(self, room, name):
        return ORIGIN.decode()

    async def release(self, room, name, key_hash):
        pass

    async def release_owner(self, room, name, key_hash):
        pass

    def keep(self, room, name, header, gop):
        pass

    async def close(self):
        pass


def record(room: str, name: str, message: bytes, origin: bytes = ORIGIN) -> bytes:
    """One bus record of an input (module notes), framed."""
    body = bytes([len(room)]) + room.encode() + bytes([len(name)]) + name.encode() + origin + message
    return struct.pack(">I", len(body)) + body


def records(data: bytes, limit: int = 4096) -> list[tuple[str, str, str, bytes]]:
    """The records of an input, as far as they can be read."""
    out, pos = [], 0
    while pos + 4 <= len(data) and len(out) < limit:
        (n,) = struct.unpack_from(">I", data, pos)
        body = data[pos + 4:pos + 4 + n]
        pos += 4 + n
        if len(body) < n or n < 2:
            break
        a = body[0]
        room = body[1:1 + a]
        b = body[1 + a] if len(body) > 1 + a else 0
        name = body[2 + a:2 + a + b]
        origin = body[2 + a + b:10 + a + b]
        message = body[10 + a + b:]
        out.append((room.decode("utf-8", "replace"), name.decode("utf-8", "replace"),
                    origin.decode("ascii", "replace"), bytes(message)))
    return out


def corpus() -> list[bytes]:
    """A remote sender's header, planes, keep-alives and bye; a second sender; junk."""
    import json
    import zlib

    from .decoder.stream import protocol as proto
    from .decoder.stream.fap_file import read_fap
    from .decoder.stream.live import LiveEncoder
    import os

    seq = read_fap(os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "samples",
                                "speech.fap"))
    enc = LiveEncoder(seq.fps, intra_every=10)
    points = json.dumps({"feature_points": {"2.1": [0, -1, 0], "3.5": [0.3, 0.5, 0], "3.6": [-0.3, 0.5, 0],
                                            "9.3": [0, 0, 0.3], "11.1": [0, 1.2, 0.1]}}).encode()
    blob = zlib.compress(struct.pack(">BI", 1, len(points)) + points)
    session = [record("r", "alice", proto.header(proto.SessionMeta("alice", seq.fps, 1, 10, 1.8e9, "s1"), blob)),
               record("r", "bob", proto.header(proto.SessionMeta("bob", seq.fps, 1, 10, 1.8e9, "s2"), b""))]
    for i in range(min(24, len(seq))):
        u, _ = enc.encode(seq.frame_numbers[i], seq.masks[i], seq.values[i], seq.visemes[i], seq.expressions[i])
        for name in ("alice", "bob"):
            session.append(record("r", name, proto.au(u.frame, u.payload, u.random_access)))
    session += [record("r", "alice", proto.keepalive(5)), record("r", "bob", proto.bye("x")),
                record("r", "mallory", proto.au(0, b"\x80\x00", True), b"deadbeef")]
    return [b"".join(session)]


def run_case(data: bytes, rng) -> None:
    """Publish the input's records to a server and feed a receiver what it relays."""
    asyncio.run(_case(data, rng))


async def _case(data: bytes, rng) -> None:
    from .decoder.receiver import Receiver
    from .net.server import RoomServer

    srv = RoomServer(bus=_Bus(), server_id="5e1f5e1f", pool=_InlinePool())
    await srv.bus.start(srv.id, srv.bus_message)
    relayed: list[bytes] = []
    tap = srv.tap("r", relayed.append)
    clock = [1.8e9]
    rx = Receiver(clock=lambda: clock[0], personalise=False)
    try:
        for room, name, origin, message in records(data):
            srv.bus_message(room, name, origin, message)
            if rng.random() < 0.3:
                await asyncio.sleep(0)          # let header checks and the tap's writer run
        for _ in range(8):
            await asyncio.sleep(0)
        for m in relayed:
            rx.feed(m)
            clock[0] += 0.04
        views = rx.views()
        rx.health()
    finally:
        srv.untap(tap)
        await srv.close()
        rx.close()
    for v in views:
        if not np.all(np.isfinite(v.positions)):
            raise Failure(f"participant {v.name}: a mesh with a coordinate that is not finite")
