"""The live-call protocol's messages (``docs/protocol.md``): building them and parsing
them, with every bound checked before anything is allocated.

Every message is one binary WebSocket message; its first byte is its kind.  Integers
are big-endian.  A sender's access units (one FBA plane each, :mod:`.live`) carry the
low 16 bits of their frame number; a receiver unwraps them against the frame it expects
(frames only increase).  JSON parts are UTF-8 objects of at most
:data:`~..limits.MAX_CONTROL_BYTES`.

========  =====================  ==================================================
kind      name                   body
========  =====================  ==================================================
``0x01``  HELLO (client)         JSON: version, token, receive, send, key
``0x02``  HEADER (client)        meta length u32, meta JSON, FDP blob (may be empty)
``0x20``  AU (client)            frame u16, plane bytes (``0x21``: random access)
``0x04``  KEEPALIVE (both)       next frame u32 (or nothing)
``0x05``  BYE (both)             reason, UTF-8 (at most 200 bytes)
``0x11``  WELCOME (server)       JSON: version, room, name, server, limits
``0x12``  JOINED (server)        slot u8, then a HEADER's body
``0x30``  AU (server)            slot u8, frame u16, plane bytes (``0x31``: random access)
``0x13``  EVENT (server)         slot u8, JSON: name, event, detail
``0x14``  ERROR (server)         JSON: error, fatal
``0x15``  INTRA_REQUEST (server) nothing: the sender's next plane should be intra
========  =====================  ==================================================
"""
from __future__ import annotations

import json
import math
import re
import struct
from dataclasses import dataclass, field

from ..errors import InputError
from ..limits import (MAX_AU_BYTES, MAX_CONTROL_BYTES, MAX_FDP_WIRE_BYTES, MAX_MESSAGE_BYTES, MAX_NAME_CHARS,
                      MAX_NESTING)

__all__ = ["PROTOCOL_VERSION", "Message", "SessionMeta", "ProtocolError", "parse_client", "parse_server",
           "hello", "header", "au", "keepalive", "bye", "welcome", "joined", "relayed_au", "event", "error",
           "intra_request", "check_name", "unwrap_frame", "EVENTS"]

PROTOCOL_VERSION = 1
HELLO, HEADER, KEEPALIVE, BYE = 0x01, 0x02, 0x04, 0x05
AU, AU_RAP = 0x20, 0x21
WELCOME, JOINED, EVENT, ERROR, INTRA_REQUEST = 0x11, 0x12, 0x13, 0x14, 0x15
RELAYED_AU, RELAYED_AU_RAP = 0x30, 0x31
CLIENT_KINDS = {HELLO, HEADER, AU, AU_RAP, KEEPALIVE, BYE}
SERVER_KINDS = {WELCOME, JOINED, RELAYED_AU, RELAYED_AU_RAP, EVENT, ERROR, INTRA_REQUEST, KEEPALIVE, BYE}
#: what an EVENT announces about a participant
EVENTS = ("left", "timeout", "reconnected", "refused")
MAX_REASON_BYTES = 200
_NAME = re.compile(r"^[A-Za-z0-9_-]+$")


class ProtocolError(InputError):
    """A malformed, oversized or out-of-place message."""


@dataclass
class SessionMeta:
    """A sender's session: who it is and how its stream is coded."""

    name: str
    fps: float                        # frames/s
    quant: int = 1                    # fap_quant
    intra_every: int = 25             # planes between intra planes
    start: float = 0.0                # the sender's clock (Unix seconds) at frame 0
    session: str = ""                 # a random id of this run of the sender
    extra: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {"name": self.name, "fps": self.fps, "quant": self.quant, "intra_every": self.intra_every,
                "start": self.start, "session": self.session, **self.extra}


@dataclass
class Message:
    kind: int
    slot: int | None = None           # server messages about a participant
    frame: int | None = None          # AU: the low 16 bits; KEEPALIVE: the next frame
    random_access: bool = False
    payload: bytes = b""              # AU: the plane; HEADER/JOINED: the FDP blob
    doc: dict | None = None           # the JSON part
    meta: SessionMeta | None = None   # HEADER / JOINED


def check_name(name: str, what: str = "name") -> str:
    if not isinstance(name, str) or not 1 <= len(name) <= MAX_NAME_CHARS or not _NAME.match(name):
        raise ProtocolError(f"{what} {str(name)[:40]!r} must be 1 to {MAX_NAME_CHARS} letters, digits, '_' or '-'")
    return name


def unwrap_frame(low16: int, expected: int) -> int:
    """The frame number with low 16 bits ``low16`` nearest at or after ``expected - 32768``."""
    base = expected - 32768
    return base + ((low16 - base) & 0xFFFF)


# ------------------------------------------------------------------ building
def _json(doc: dict) -> bytes:
    data = json.dumps(doc, separators=(",", ":"), allow_nan=False).encode()
    if len(data) > MAX_CONTROL_BYTES:
        raise ValueError(f"a control message of {len(data)} bytes (at most {MAX_CONTROL_BYTES})")
    return data


def hello(token: str | None = None, receive: bool = True, send: bool = False, key: str = "") -> bytes:
    return bytes([HELLO]) + _json({"version": PROTOCOL_VERSION, "token": token, "receive": bool(receive),
                                   "send": bool(send), "key": key})


def _header_body(meta: SessionMeta, fdp_blob: bytes) -> bytes:
    m = _json(meta.to_json())
    return struct.pack(">I", len(m)) + m + bytes(fdp_blob)


def header(meta: SessionMeta, fdp_blob: bytes = b"") -> bytes:
    return bytes([HEADER]) + _header_body(meta, fdp_blob)


def au(frame: int, payload: bytes, random_access: bool) -> bytes:
    return bytes([AU_RAP if random_access else AU]) + struct.pack(">H", frame & 0xFFFF) + payload


def keepalive(frame: int | None = None) -> bytes:
    return bytes([KEEPALIVE]) + (b"" if frame is None else struct.pack(">I", frame & 0xFFFFFFFF))


def bye(reason: str = "") -> bytes:
    return bytes([BYE]) + reason.encode()[:MAX_REASON_BYTES]


def welcome(room: str, name: str | None, server: str, limits: dict) -> bytes:
    return bytes([WELCOME]) + _json({"version": PROTOCOL_VERSION, "room": room, "name": name, "server": server,
                                     "limits": limits})


def joined(slot: int, meta: SessionMeta, fdp_blob: bytes) -> bytes:
    return bytes([JOINED, slot]) + _header_body(meta, fdp_blob)


def relayed_au(slot: int, client_au: bytes) -> bytes:
    """A sender's AU message as the server passes it on (its slot added)."""
    return bytes([RELAYED_AU_RAP if client_au[0] == AU_RAP else RELAYED_AU, slot]) + client_au[1:]


def event(slot: int, name: str, what: str, detail: str = "") -> bytes:
    return bytes([EVENT, slot]) + _json({"name": name, "event": what, "detail": detail[:300]})


def error(message: str, fatal: bool = True, retry: bool = False) -> bytes:
    """``retry``: a refusal worth trying again later (the server or room is full)."""
    return bytes([ERROR]) + _json({"error": message[:500], "fatal": bool(fatal), "retry": bool(retry)})


def intra_request() -> bytes:
    return bytes([INTRA_REQUEST])


# ------------------------------------------------------------------ parsing
def _parse_json(data: bytes, source: str, what: str) -> dict:
    if len(data) > MAX_CONTROL_BYTES:
        raise ProtocolError(f"{what}: {len(data):,} bytes of JSON (at most {MAX_CONTROL_BYTES:,})", source)
    depth = 0
    for c in data:                     # brackets inside strings only make this stricter
        if c in b"[{":
            depth += 1
            if depth > MAX_NESTING:
                raise ProtocolError(f"{what}: JSON nested more than {MAX_NESTING} deep", source)
        elif c in b"]}":
            depth -= 1
    try:
        doc = json.loads(data.decode("utf-8"), parse_constant=_no_constant)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise ProtocolError(f"{what}: not JSON ({str(exc)[:100]})", source) from None
    if not isinstance(doc, dict):
        raise ProtocolError(f"{what}: the JSON is not an object", source)
    return doc


def _no_constant(name: str):
    raise ValueError(f"{name} is not a number")


def _finite_number(v) -> bool:
    """A JSON number that is finite and not absurd (integers of hundreds of digits too)."""
    if isinstance(v, bool):
        return False
    if isinstance(v, int):
        return abs(v) < 1 << 53
    return isinstance(v, float) and math.isfinite(v)


def _meta(doc: dict, source: str) -> SessionMeta:
    def number(key, lo, hi, default=None, integer=False):
        v = doc.get(key, default)
        if not _finite_number(v) or not lo <= v <= hi or (integer and v != int(v)):
            raise ProtocolError(f"session header: {key} {str(v)[:40]!r} must be a number from {lo} to {hi}", source)
        return int(v) if integer else float(v)

    name = doc.get("name")
    check_name(name, "session header: name")
    session = doc.get("session", "")
    if not isinstance(session, str) or len(session) > 64:
        raise ProtocolError("session header: session must be a string of at most 64 characters", source)
    known = {"name", "fps", "quant", "intra_every", "start", "session"}
    extra = {k: v for k, v in doc.items() if k not in known and isinstance(k, str) and len(k) <= 40
             and (isinstance(v, bool) or _finite_number(v) or (isinstance(v, str) and len(v) <= 200))}
    return SessionMeta(name, number("fps", 1.0, 255.94), number("quant", 1, 31, 1, True),
                       number("intra_every", 1, 100_000, 25, True), number("start", 0.0, 1e11, 0.0),
                       session, extra)


def _header(body: bytes, source: str) -> tuple[SessionMeta, bytes]:
    if len(body) < 4:
        raise ProtocolError("a truncated session header", source)
    (n,) = struct.unpack_from(">I", body)
    if n > MAX_CONTROL_BYTES:
        raise ProtocolError(f"session header: {n:,} bytes of fields declared (at most {MAX_CONTROL_BYTES:,})",
                            source)
    if n > len(body) - 4:
        raise ProtocolError("session header: the fields run past the end of the message", source)
    meta = _meta(_parse_json(body[4:4 + n], source, "session header"), source)
    blob = body[4 + n:]
    if len(blob) > MAX_FDP_WIRE_BYTES:
        raise ProtocolError("session header: the FDP is too large", source)
    return meta, blob


def _check_size(data: bytes, source: str) -> None:
    if not data:
        raise ProtocolError("an empty message", source)
    if len(data) > MAX_MESSAGE_BYTES:
        raise ProtocolError(f"a message of {len(data):,} bytes (at most {MAX_MESSAGE_BYTES:,})", source)


def _au_body(data: bytes, at: int, source: str) -> tuple[int, bytes]:
    if len(data) < at + 3:
        raise ProtocolError("a truncated access unit", source)
    payload = data[at + 2:]
    if len(payload) > MAX_AU_BYTES:
        raise ProtocolError(f"an access unit of {len(payload):,} bytes (at most {MAX_AU_BYTES:,})", source)
    return struct.unpack_from(">H", data, at)[0], payload


def _keepalive(data: bytes, source: str) -> Message:
    if len(data) not in (1, 5):
        raise ProtocolError("a keep-alive is 1 or 5 bytes", source)
    return Message(KEEPALIVE, frame=struct.unpack_from(">I", data, 1)[0] if len(data) == 5 else None)


def _bye(data: bytes, source: str) -> Message:
    if len(data) > 1 + MAX_REASON_BYTES:
        raise ProtocolError(f"a bye with more than {MAX_REASON_BYTES} bytes of reason", source)
    return Message(BYE, doc={"reason": data[1:].decode("utf-8", errors="replace")})


def parse_client(data: bytes, source: str = "<peer>") -> Message:
    """A message from a client (a sender or receiver) to the server."""
    data = bytes(data)
    _check_size(data, source)
    kind = data[0]
    if kind == HELLO:
        doc = _parse_json(data[1:], source, "hello")
        if doc.get("version") != PROTOCOL_VERSION:
            raise ProtocolError(f"protocol version {str(doc.get('version'))[:20]} (this server speaks "
                                f"{PROTOCOL_VERSION})", source)
        token, key = doc.get("token"), doc.get("key", "")
        if token is not None and (not isinstance(token, str) or len(token) > 256):
            raise ProtocolError("hello: the token must be a string of at most 256 characters", source)
        if not isinstance(key, str) or len(key) > 128:
            raise ProtocolError("hello: the key must be a string of at most 128 characters", source)
        for flag in ("receive", "send"):
            if not isinstance(doc.get(flag, False), bool):
                raise ProtocolError(f"hello: {flag} must be true or false", source)
        return Message(HELLO, doc=doc)
    if kind == HEADER:
        meta, blob = _header(data[1:], source)
        return Message(HEADER, payload=blob, meta=meta)
    if kind in (AU, AU_RAP):
        frame, payload = _au_body(data, 1, source)
        return Message(kind, frame=frame, random_access=kind == AU_RAP, payload=payload)
    if kind == KEEPALIVE:
        return _keepalive(data, source)
    if kind == BYE:
        return _bye(data, source)
    raise ProtocolError(f"unknown message kind 0x{kind:02X}", source)


def parse_server(data: bytes, source: str = "<server>") -> Message:
    """A message from the server to a client."""
    data = bytes(data)
    _check_size(data, source)
    kind = data[0]
    if kind == WELCOME:
        doc = _parse_json(data[1:], source, "welcome")
        if doc.get("version") != PROTOCOL_VERSION:
            raise ProtocolError(f"the server speaks protocol version {str(doc.get('version'))[:20]} (this client "
                                f"speaks {PROTOCOL_VERSION})", source)
        return Message(WELCOME, doc=doc)
    if kind in (JOINED, RELAYED_AU, RELAYED_AU_RAP, EVENT):
        if len(data) < 2:
            raise ProtocolError("a truncated message", source)
        slot = data[1]
        if kind == JOINED:
            meta, blob = _header(data[2:], source)
            return Message(JOINED, slot=slot, payload=blob, meta=meta)
        if kind == EVENT:
            doc = _parse_json(data[2:], source, "event")
            if doc.get("event") not in EVENTS or not isinstance(doc.get("name"), str):
                raise ProtocolError(f"event: unknown event {str(doc.get('event'))[:20]!r}", source)
            return Message(EVENT, slot=slot, doc=doc)
        frame, payload = _au_body(data, 2, source)
        return Message(kind, slot=slot, frame=frame, random_access=kind == RELAYED_AU_RAP, payload=payload)
    if kind == ERROR:
        doc = _parse_json(data[1:], source, "error")
        return Message(ERROR, doc=doc)
    if kind == INTRA_REQUEST:
        if len(data) != 1:
            raise ProtocolError("an intra request has no body", source)
        return Message(INTRA_REQUEST)
    if kind == KEEPALIVE:
        return _keepalive(data, source)
    if kind == BYE:
        return _bye(data, source)
    raise ProtocolError(f"unknown message kind 0x{kind:02X}", source)
