"""How `serve` processes share rooms: in memory (one process) or through NATS.

A bus carries what one process's senders publish to every process (headers, access
units, byes), keeps what a late joiner needs (each sender's session header and its
planes since the last intra plane) and arbitrates names (one connection per name in a
room, cluster-wide).

* :class:`LocalBus`: one process; nothing leaves it.
* :class:`NatsBus`: every process publishes its senders' messages on
  ``mpeg4face.<room>.<name>`` (core NATS: lowest latency) and subscribes to
  ``mpeg4face.>``, so each process sees every sender.  The kept state lives in a
  JetStream key-value bucket (``mpeg4face``, memory storage, one revision per key):
  ``<room>.<name>.header``, ``<room>.<name>.gop`` and ``<room>.<name>.owner``, written
  by the process the sender is connected to.  A process that starts (or restarts)
  subscribes first, then loads the bucket, then applies what arrived meanwhile, so it
  can serve a late joiner at once.
"""
from __future__ import annotations

import asyncio
import json
import logging
import struct
from typing import Callable

log = logging.getLogger("mpeg4face.serve")

SUBJECT = "mpeg4face"
BUCKET = "mpeg4face"


def pack_gop(units: list[bytes]) -> bytes:
    """Access-unit messages as one value: each preceded by its length (u16)."""
    return b"".join(struct.pack(">H", len(u)) + u for u in units)


def unpack_gop(data: bytes, limit: int) -> list[bytes]:
    out, pos = [], 0
    while pos + 2 <= len(data) and len(out) < limit:
        (n,) = struct.unpack_from(">H", data, pos)
        out.append(bytes(data[pos + 2:pos + 2 + n]))
        pos += 2 + n
    return out


class LocalBus:
    """Rooms in this process only (the server's own table of names decides)."""

    kind = "memory"
    max_message = None                               # no limit beyond the server's own

    def __init__(self):
        self.on_message: Callable | None = None      # (room, name, origin, message) for remote messages

    async def start(self, server_id: str, on_message: Callable) -> dict:
        self.on_message = on_message
        return {}

    async def publish(self, room: str, name: str, message: bytes) -> None:
        pass                                         # nobody else to tell

    async def claim(self, room: str, name: str, key_hash: str, alive: bool) -> bool:
        return True

    async def release(self, room: str, name: str, key_hash: str) -> None:
        pass

    async def release_owner(self, room: str, name: str, key_hash: str) -> None:
        pass

    def keep(self, room: str, name: str, header: bytes | None, gop: list[bytes]) -> None:
        pass                                         # the server's own memory is the state

    async def close(self) -> None:
        pass


class NatsBus:
    """Rooms shared through a NATS server with JetStream (see the module notes)."""

    kind = "nats"

    def __init__(self, url: str, max_gop: int = 4096):
        self.url = url
        self.max_gop = max_gop
        self._nc = None
        self._kv = None
        self._id = ""
        self._dirty: dict[tuple[str, str], tuple[bytes | None, list[bytes] | None]] = {}
        self._wake = asyncio.Event()
        self._writer: asyncio.Task | None = None
        self._pending: list | None = []              # messages that arrived while loading
        self.on_message: Callable | None = None
        self.published = 0
        self.received = 0

    async def start(self, server_id: str, on_message: Callable) -> dict:
        """Connect, subscribe, load the kept state; returns it:
        {(room, name): (header body, [AU messages])}."""
        import nats
        from nats.js.api import KeyValueConfig, StorageType

        self._id = server_id
        self.on_message = on_message
        self._nc = await nats.connect(self.url, name=f"mpeg4face-serve-{server_id}", connect_timeout=5,
                                      reconnect_time_wait=0.2, max_reconnect_attempts=-1,
                                      allow_reconnect=True, max_outstanding_pings=3, ping_interval=5)
        await self._nc.subscribe(f"{SUBJECT}.>", cb=self._on_nats)
        js = self._nc.jetstream()
        try:
            self._kv = await js.key_value(BUCKET)
        except Exception:                            # noqa: BLE001 - not there yet: create it
            self._kv = await js.create_key_value(KeyValueConfig(bucket=BUCKET, history=1,
                                                                storage=StorageType.MEMORY))
        await asyncio.sleep(0.05)                    # let the state written just before us arrive live
        state = await self._load()
        pending, self._pending = self._pending, None
        self._writer = asyncio.create_task(self._write_loop())
        for args in pending:
            self.on_message(*args)
        return state

    async def _load(self) -> dict:
        from nats.js.errors import NoKeysError

        try:
            keys = await self._kv.keys()
        except NoKeysError:
            return {}
        state: dict = {}
        for key in keys:
            parts = key.split(".")
            if len(parts) != 3 or parts[2] not in ("header", "gop"):
                continue
            try:
                entry = await self._kv.get(key)
            except Exception:                        # noqa: BLE001 - deleted meanwhile
                continue
            if entry.value is None:
                continue
            header, gop = state.get((parts[0], parts[1]), (None, []))
            if parts[2] == "header":
                header = bytes(entry.value)
            else:
                gop = unpack_gop(entry.value, self.max_gop)
            state[(parts[0], parts[1])] = (header, gop)
        return {k: v for k, v in state.items() if v[0] is not None}

    async def _on_nats(self, msg) -> None:
        data = msg.data
        if len(data) < 9 or data[0] != 8:
            return
        origin = data[1:9].decode("ascii", errors="replace")
        if origin == self._id:
            return
        parts = msg.subject.split(".")
        if len(parts) != 3:
            return
        self.received += 1
        args = (parts[1], parts[2], origin, bytes(data[9:]))
        if self._pending is not None:
            self._pending.append(args)
        else:
            self.on_message(*args)

    async def publish(self, room: str, name: str, message: bytes) -> None:
        if self._nc is None or self._nc.is_closed:
            return
        try:
            await self._nc.publish(f"{SUBJECT}.{room}.{name}", b"\x08" + self._id.encode() + message)
            self.published += 1
        except Exception as exc:                     # noqa: BLE001 - NATS away: local rooms go on
            log.warning("NATS publish failed: %s", exc)

    def keep(self, room: str, name: str, header: bytes | None, gop: list[bytes] | None) -> None:
        """Write the kept state (the newest wins; written in the background, in order)."""
        old = self._dirty.get((room, name))
        if old is not None:
            header = header if header is not None else old[0]
        self._dirty[(room, name)] = (header, gop)
        self._wake.set()

    async def _write_loop(self) -> None:
        while True:
            await self._wake.wait()
            self._wake.clear()
            while self._dirty:
                (room, name), (header, gop) = next(iter(self._dirty.items()))
                del self._dirty[(room, name)]
                try:
                    if header == b"":                # the sender is gone: forget it everywhere
                        for part in ("header", "gop", "owner"):
                            await self._kv.delete(f"{room}.{name}.{part}")
                        continue
                    if header is not None:
                        await self._kv.put(f"{room}.{name}.header", header)
                    if gop is not None:
                        await self._kv.put(f"{room}.{name}.gop", pack_gop(gop))
                except Exception as exc:             # noqa: BLE001 - NATS away: retried with the next change
                    log.warning("NATS state write failed: %s", exc)

    async def claim(self, room: str, name: str, key_hash: str, alive: bool) -> bool:
        key = f"{room}.{name}.owner"
        value = json.dumps({"key": key_hash, "server": self._id}).encode()
        try:
            await self._kv.create(key, value)
            return True
        except Exception:                            # noqa: BLE001 - it exists (or was deleted: a tombstone)
            pass
        try:
            entry = await self._kv.get(key)
            owner = json.loads(entry.value)["key"] if entry.value else None
            revision = entry.revision
        except Exception:                            # noqa: BLE001 - deleted: take it
            owner, revision = None, None
        if owner is not None and owner != key_hash and alive:
            return False
        try:
            await self._kv.update(key, value, last=revision) if revision else await self._kv.put(key, value)
            return True
        except Exception:                            # noqa: BLE001 - someone else claimed it first
            return False

    async def release(self, room: str, name: str, key_hash: str) -> None:
        self.keep(room, name, b"", None)             # header, planes and owner go

    async def release_owner(self, room: str, name: str, key_hash: str) -> None:
        """Free the name if this key holds it (a connection that never sent a face)."""
        try:
            entry = await self._kv.get(f"{room}.{name}.owner")
            if entry.value and json.loads(entry.value).get("key") == key_hash:
                await self._kv.delete(f"{room}.{name}.owner")
        except Exception:                            # noqa: BLE001 - gone already, or NATS away
            pass

    @property
    def max_message(self) -> int | None:
        """The largest message NATS carries (its max_payload), less our 9-byte prefix."""
        if self._nc is None or not self._nc.is_connected:
            return None
        return int(self._nc.max_payload) - 9

    async def close(self) -> None:
        if self._writer is not None:
            self._writer.cancel()
        if self._nc is not None:
            try:
                await self._nc.drain()
            except Exception:                        # noqa: BLE001
                pass
