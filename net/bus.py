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

The NATS connection (:class:`NatsOptions`) authenticates as nats-py does: user and
password or a token in the URL, an NKey seed file, a ``.creds`` file, TLS.  Nothing
this module logs or raises shows a credential (:meth:`NatsOptions.redact`).  A lost
connection is retried for ever with a back-off (:data:`RETRY_FIRST` doubling to
:data:`RETRY_MAX` seconds), logged once per attempt; meanwhile the local rooms go on,
publishing drops its messages and the kept state waits to be written on reconnection.
"""
from __future__ import annotations

import asyncio
import json
import logging
import os
import ssl
import stat
import struct
import time
import urllib.parse
from dataclasses import dataclass
from typing import Callable

from ..decoder.errors import InputError
from ..decoder.stream import protocol as proto

log = logging.getLogger("mpeg4face.serve")

SUBJECT = "mpeg4face"
BUCKET = "mpeg4face"

#: reconnection back-off (seconds): the first wait, doubling up to the last
RETRY_FIRST, RETRY_MAX = 0.2, 5.0
#: seconds one connection attempt may take (TCP, TLS, the CONNECT handshake)
CONNECT_TIMEOUT = 3.0
#: seconds closing may spend flushing and closing the connection
CLOSE_TIMEOUT = 1.0
#: seconds of outage after which the other processes have forgotten this one's senders
#: (the server's sender TIMEOUT, net/server.py): on reconnection their headers are
#: published again, and the others' taken from the bucket (a shorter outage re-announces
#: nothing: the receivers just resume at the next intra plane)
FORGOTTEN_AFTER = 2.0
#: seconds after a reconnection before the others' headers are read from the bucket (the
#: processes back at the same moment have written theirs by then)
RELOAD_AFTER = 0.5
#: seconds between two warnings of the same kind (failed publishes, state writes)
WARN_EVERY = 5.0
#: the largest credential, key or certificate file read (bytes)
MAX_CREDENTIAL_FILE_BYTES = 256 * 1024
#: URL schemes of a NATS server
NATS_SCHEMES = ("nats", "tls")


class BusError(InputError):
    """The bus cannot be used as configured (a bad URL or file, refused credentials,
    JetStream off); the message names the file or the redacted URL."""


def redact_url(url: str) -> str:
    """``url`` with its userinfo (user:password, or a token) replaced by ``***``."""
    u = urllib.parse.urlsplit(url)
    if "@" not in u.netloc:
        return url
    return urllib.parse.urlunsplit((u.scheme, "***@" + u.netloc.rpartition("@")[2], u.path, u.query, u.fragment))


def _read_file(path: str, what: str) -> bytes:
    try:
        st = os.stat(path)
        if not stat.S_ISREG(st.st_mode):
            raise BusError(f"{what} is not a regular file", path)
        if st.st_size > MAX_CREDENTIAL_FILE_BYTES:
            raise BusError(f"{what} of {st.st_size:,} bytes: more than {MAX_CREDENTIAL_FILE_BYTES:,}", path)
        with open(path, "rb") as fh:
            return fh.read(MAX_CREDENTIAL_FILE_BYTES + 1)
    except OSError as exc:
        raise BusError(f"cannot read the {what} ({exc.strerror or exc})", path) from None


#: NKey prefixes (the first base32 character of a seed is S, the second its role)
_NKEY_SEED, _NKEY_USER = 18 << 3, 20 << 3
_NKEY_ROLES = {14 << 3: "operator", 0: "account", 20 << 3: "user", 13 << 3: "server", 2 << 3: "cluster"}


def _crc16(data: bytes) -> int:
    """CRC-16/XMODEM, as NKeys checksum their keys."""
    crc = 0
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


def _seed_role(seed: bytes) -> str | None:
    """The role of an NKey seed ('user', 'account', ...), or None if it is not one."""
    import base64
    import binascii

    text = seed.strip().upper()
    try:
        raw = base64.b32decode(text + b"=" * (-len(text) % 8))
    except (binascii.Error, ValueError):
        return None
    if len(raw) != 36 or _crc16(raw[:34]) != int.from_bytes(raw[34:], "little"):
        return None
    if raw[0] & 248 != _NKEY_SEED:
        return None
    return _NKEY_ROLES.get((raw[0] & 7) << 5 | (raw[1] & 248) >> 3)


def _check_seed(seed: bytes, path: str, what: str) -> None:
    import importlib.util

    role = _seed_role(seed)
    if role is None:
        raise BusError(f"not a valid {what} (an NKey user seed, SU...)", path)
    if role != "user":
        raise BusError(f"not an NKey *user* seed (SU...): this one is an {role} seed", path)
    if importlib.util.find_spec("nkeys") is None:
        raise BusError(f"a {what} needs the nkeys package (pip install nkeys)", path)


def _creds_section(text: bytes, begin: bytes) -> bytes | None:
    """The body between a ``-----BEGIN ...-----`` line containing ``begin`` and the next
    ``------END``/``-----END`` line of a .creds file."""
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if begin in line and line.lstrip().startswith(b"-"):
            body = []
            for other in lines[i + 1:]:
                if other.lstrip().startswith(b"-") and b"END" in other:
                    return b"".join(x.strip() for x in body)
                body.append(other)
    return None


@dataclass(frozen=True)
class NatsOptions:
    """How to reach and authenticate to NATS: ``servers`` are ``nats://`` or ``tls://``
    URLs (``nats://user:password@host:4222``, ``nats://token@host:4222``); ``nkey_seed``
    is an NKey user seed file, ``creds`` a ``.creds`` file (a user JWT and its seed);
    ``ca`` the certificate authority to trust, ``cert`` / ``key`` a client certificate
    for TLS.  :meth:`check` reads every file once and says which one is wrong."""

    servers: tuple[str, ...]
    nkey_seed: str | None = None
    creds: str | None = None
    ca: str | None = None
    cert: str | None = None
    key: str | None = None

    @classmethod
    def parse(cls, url: str, **files) -> "NatsOptions":
        """``url``: one URL or several, comma-separated (the servers of one cluster)."""
        servers = tuple(s.strip() for s in url.split(",") if s.strip())
        if not servers:
            raise BusError("no NATS server URL", "--nats")
        for s in servers:
            u = urllib.parse.urlsplit(s)
            if u.scheme not in NATS_SCHEMES or not u.hostname:
                raise BusError(f"{redact_url(s)!r} is not a nats:// or tls:// URL (nats://[USER:PASSWORD@]HOST:4222)",
                               "--nats")
            try:
                u.port
            except ValueError:
                raise BusError(f"{redact_url(s)!r}: the port is not a number in 0..65535", "--nats") from None
        return cls(servers, **files)

    @property
    def tls(self) -> bool:
        return bool(self.ca or self.cert) or any(s.startswith("tls://") for s in self.servers)

    def display(self) -> str:
        """The servers, credentials hidden: for every message."""
        return ",".join(redact_url(s) for s in self.servers)

    def redact(self, text: str) -> str:
        """``text`` with every credential of the URLs replaced by ``***``."""
        for s in self.servers:
            u = urllib.parse.urlsplit(s)
            for secret in (u.netloc.rpartition("@")[0] if "@" in u.netloc else "", u.password or "",
                           u.username or ""):
                if secret:
                    text = text.replace(secret, "***")
                    text = text.replace(urllib.parse.unquote(secret), "***")
        return text

    def check(self) -> list[str]:
        """Read every file named: a :class:`BusError` naming the first that is wrong.
        Returns warnings (a secret file that others may read)."""
        warnings = []
        if self.nkey_seed and self.creds:
            raise BusError("give an NKey seed or a .creds file, not both", "--nats-nkey")
        if self.key and not self.cert:
            raise BusError("a client key needs its certificate (--nats-cert)", "--nats-key")
        if self.nkey_seed:
            _check_seed(_read_file(self.nkey_seed, "NKey seed file").strip(), self.nkey_seed, "NKey seed file")
        if self.creds:
            data = _read_file(self.creds, ".creds file")
            jwt = _creds_section(data, b"NATS USER JWT")
            seed = _creds_section(data, b"USER NKEY SEED")
            if not jwt or jwt.count(b".") != 2:
                raise BusError("no user JWT (-----BEGIN NATS USER JWT-----) in the .creds file", self.creds)
            if not seed:
                raise BusError("no user seed (-----BEGIN USER NKEY SEED-----) in the .creds file", self.creds)
            _check_seed(seed, self.creds, ".creds file's seed")
        for path in (self.nkey_seed, self.creds, self.key):
            if path:
                try:
                    if os.stat(path).st_mode & 0o077:
                        warnings.append(f"{path}: other users may read this secret (chmod 600 it)")
                except OSError:
                    pass
        if self.tls:
            self.ssl_context()
        return warnings

    def ssl_context(self) -> ssl.SSLContext:
        for path, what in ((self.ca, "certificate authority"), (self.cert, "client certificate"),
                           (self.key, "client key")):
            if path:
                _read_file(path, what)
        try:
            ctx = ssl.create_default_context(cafile=self.ca)
        except (OSError, ssl.SSLError, ValueError) as exc:
            raise BusError(f"cannot use this file as a certificate authority ({exc})", self.ca) from None
        if self.cert:
            try:
                ctx.load_cert_chain(self.cert, self.key)
            except (OSError, ssl.SSLError, ValueError) as exc:
                which = self.cert if self.key is None else f"{self.cert} with {self.key}"
                raise BusError(f"cannot use the client certificate and key ({exc})", which) from None
        return ctx

    def connect_kwargs(self) -> dict:
        """nats-py's ``connect`` arguments for these credentials."""
        kw: dict = {}
        if self.tls:
            kw["tls"] = self.ssl_context()
        if self.nkey_seed:
            kw["nkeys_seed"] = self.nkey_seed
        if self.creds:
            kw["user_credentials"] = self.creds
        return kw


def _is_refusal(exc: BaseException | None) -> bool:
    """An error that trying again will not mend: credentials, TLS verification."""
    if exc is None:
        return False
    text = str(exc).lower()
    return (isinstance(exc, (ssl.SSLCertVerificationError, PermissionError))
            or any(w in text for w in ("authorization", "authentication", "certificate verify failed",
                                       "tls required", "secure connection")))


def _is_connection_loss(exc: BaseException) -> bool:
    return isinstance(exc, (OSError, asyncio.TimeoutError, EOFError)) or type(exc).__name__ in (
        "UnexpectedEOF", "StaleConnectionError", "ConnectionClosedError", "NoServersError")


def _why(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text if type(exc).__name__ in text else f"{type(exc).__name__}: {text}"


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

    async def holder(self, room: str, name: str) -> str | None:
        return None                                  # no other process holds anything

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

    def __init__(self, options: NatsOptions | str, max_gop: int = 4096):
        self.options = options if isinstance(options, NatsOptions) else NatsOptions.parse(options)
        self.url = self.options.display()                # for messages: no credentials
        self.max_gop = max_gop
        self._nc = None
        self._kv = None
        self._id = ""
        self._dirty: dict[tuple[str, str], tuple[bytes | None, list[bytes] | None]] = {}
        #: what this process last wrote per sender, written again when NATS comes back empty
        self._written: dict[tuple[str, str], tuple[bytes | None, list[bytes] | None]] = {}
        self._wake = asyncio.Event()
        self._up = asyncio.Event()                       # connected (cleared while reconnecting)
        self._writer: asyncio.Task | None = None
        self._resuming: asyncio.Task | None = None
        #: names this process's connections hold: (room, name) -> key hash
        self._claims: dict[tuple[str, str], str] = {}
        self._max_payload = 0
        self._away = 0.0                                 # seconds the last outage lasted
        self._pending: list | None = []                  # messages that arrived while loading
        self._closing = False
        self._attempts = 0                               # reconnection attempts since the connection was lost
        self._down_since: float | None = None
        self._last_error = ""
        self._last_exc: BaseException | None = None
        self._warned: dict[str, float] = {}
        self.on_message: Callable | None = None
        self.published = 0
        self.received = 0
        self.dropped = 0                                 # messages not published: NATS was away
        self._dropped_before = 0
        self.reconnections = 0

    # ---------------------------------------------------------------- connecting
    async def start(self, server_id: str, on_message: Callable) -> dict:
        """Connect (trying again with the back-off until NATS answers; cancel to give
        up), subscribe, load the kept state; returns it:
        {(room, name): (header body, [AU messages])}.  Refused credentials, a failed
        TLS verification or JetStream off raise :class:`BusError`."""
        self._id = server_id
        self.on_message = on_message
        await self._first_connection()
        nc = self._nc
        await nc.subscribe(f"{SUBJECT}.>", cb=self._on_nats)
        try:
            await self._bucket()
        except Exception as exc:                         # noqa: BLE001 - JetStream off, or not allowed
            raise BusError(f"NATS at {self.url} has no JetStream key-value store for us "
                           f"({self.options.redact(_why(exc))}); run nats-server with JetStream (-js) and let "
                           "these credentials use it", "--nats") from None
        self._up.set()
        await asyncio.sleep(0.05)                        # let the state written just before us arrive live
        state = await self._load()
        pending, self._pending = self._pending, None
        self._writer = asyncio.create_task(self._write_loop())
        for args in pending:
            self.on_message(*args)
        return state

    async def _first_connection(self) -> None:
        """A probe connection (no reconnection: every failure comes back here, and is
        logged once, with the back-off), then the connection that stays."""
        import nats

        delay = RETRY_FIRST
        attempt = 0
        while True:
            attempt += 1
            self._last_error, self._last_exc = "", None
            try:
                probe = await nats.connect(list(self.options.servers), name=f"mpeg4face-serve-{self._id}-probe",
                                           connect_timeout=CONNECT_TIMEOUT, allow_reconnect=False,
                                           max_reconnect_attempts=1, reconnect_time_wait=0,
                                           error_cb=self._quiet_error, **self.options.connect_kwargs())
                await probe.close()
                break
            except asyncio.CancelledError:
                raise
            except Exception as exc:                     # noqa: BLE001 - unreachable, refused, TLS
                why = self.options.redact(self._last_error or _why(exc))
                if _is_refusal(exc) or _is_refusal(self._last_exc):
                    raise BusError(f"NATS at {self.url} refused us ({why}): check the credentials "
                                   "(--nats URL, --nats-nkey, --nats-creds) and TLS (--nats-ca)", "--nats") from None
                log.warning("NATS at %s: not reachable (%s); attempt %d, trying again in %.1f s",
                            self.url, why, attempt, delay)
                await asyncio.sleep(delay)
                delay = min(RETRY_MAX, delay * 2)
        self._nc = await nats.connect(list(self.options.servers), name=f"mpeg4face-serve-{self._id}",
                                      connect_timeout=CONNECT_TIMEOUT, allow_reconnect=True,
                                      max_reconnect_attempts=-1, reconnect_time_wait=RETRY_FIRST,
                                      reconnect_to_server_handler=self._next_attempt,
                                      error_cb=self._on_error, disconnected_cb=self._on_disconnected,
                                      reconnected_cb=self._on_reconnected, max_outstanding_pings=3,
                                      ping_interval=5, **self.options.connect_kwargs())

    async def _bucket(self) -> None:
        from nats.js.api import KeyValueConfig, StorageType

        js = self._nc.jetstream(timeout=CONNECT_TIMEOUT)
        try:
            self._kv = await js.key_value(BUCKET)
        except asyncio.CancelledError:
            raise
        except Exception:                                # noqa: BLE001 - not there (yet, or any more): create it
            self._kv = await js.create_key_value(KeyValueConfig(bucket=BUCKET, history=1,
                                                                storage=StorageType.MEMORY))

    def _next_attempt(self, servers, info) -> tuple:
        """nats-py asks before every reconnection attempt: which server, after how long
        (the back-off); each attempt is logged once."""
        delay = min(RETRY_MAX, RETRY_FIRST * 2 ** min(self._attempts, 16))
        chosen = servers[self._attempts % len(servers)] if servers else None
        self._attempts += 1
        away = time.monotonic() - self._down_since if self._down_since is not None else 0.0
        if not self._closing:
            last = f" (last error: {self.options.redact(self._last_error)})" if self._last_error else ""
            log.warning("NATS at %s: reconnection attempt %d in %.1f s, away for %.1f s%s",
                        self.url, self._attempts, delay, away, last)
        return chosen, delay

    async def _quiet_error(self, exc: Exception) -> None:
        self._last_error, self._last_exc = _why(exc), exc

    async def _on_error(self, exc: Exception) -> None:
        """nats-py's errors: a connection attempt's is told with the next attempt (once);
        others at most once every WARN_EVERY seconds per kind, never with a traceback."""
        self._last_error = _why(exc)
        if self._closing or self._down_since is not None or _is_connection_loss(exc):
            return                                       # told by the connection-lost line
        self._warn(type(exc).__name__, "NATS at %s: %s", self.url, self.options.redact(_why(exc)))

    async def _on_disconnected(self) -> None:
        self._up.clear()
        if self._closing or self._down_since is not None:
            return
        self._down_since = time.monotonic()
        self._dropped_before = self.dropped
        self._attempts = 0
        why = f" ({self.options.redact(self._last_error)})" if self._last_error else ""
        log.warning("NATS at %s: connection lost%s; the local rooms go on, reconnecting (%.1f s doubling to %.0f s "
                    "between attempts)", self.url, why, RETRY_FIRST, RETRY_MAX)

    async def _on_reconnected(self) -> None:
        away = time.monotonic() - self._down_since if self._down_since is not None else 0.0
        self._away = away
        self._down_since = None
        self.reconnections += 1
        log.warning("NATS at %s: reconnected after %.1f s (%d attempt(s)); %d message(s) were not published "
                    "meanwhile", self.url, away, self._attempts, self.dropped - self._dropped_before)
        self._attempts = 0
        self._last_error = ""
        if self._resuming is not None:
            self._resuming.cancel()
        self._resuming = asyncio.ensure_future(self._resume(self._away))

    async def _resume(self, away: float = 0.0) -> None:
        """After a reconnection: the bucket again (a restarted NATS lost it: memory
        storage), this process's names claimed again where nobody else took them, its
        senders' headers published again (the other processes forgot them while they
        heard nothing), and the kept state written again."""
        try:
            await asyncio.wait_for(self._bucket(), CONNECT_TIMEOUT)
        except asyncio.CancelledError:
            raise
        except Exception as exc:                         # noqa: BLE001 - retried by the state writes
            self._warn("bucket", "NATS at %s: the key-value bucket: %s", self.url, self.options.redact(_why(exc)))
        for (room, name), key_hash in list(self._claims.items()):
            try:
                if await self.owner(room, name) is None:
                    await self._kv.create(f"{room}.{name}.owner",
                                          json.dumps({"key": key_hash, "server": self._id}).encode())
            except asyncio.CancelledError:
                raise
            except Exception:                            # noqa: BLE001 - taken meanwhile: the other one has it
                pass
        forgotten = away >= FORGOTTEN_AFTER            # the others timed our senders out, and we theirs
        for (room, name), (header, _) in list(self._written.items()):
            if forgotten and header and (room, name) in self._claims and self.connected:
                try:
                    await self._nc.publish(f"{SUBJECT}.{room}.{name}",
                                           b"\x08" + self._id.encode() + bytes([proto.HEADER]) + header)
                except Exception:                        # noqa: BLE001 - away again: the next reconnection
                    pass
        for key, value in self._written.items():          # written again (the newest change wins)
            old = self._dirty.get(key)
            self._dirty[key] = value if old is None else (old[0] if old[0] is not None else value[0],
                                                          old[1] if old[1] is not None else value[1])
        self._up.set()
        self._wake.set()
        if forgotten:
            # the processes that came back before us published their headers while we could
            # not hear them: take them from the bucket, as if published by their holders
            # (checked by the server as every bus message is)
            await asyncio.sleep(RELOAD_AFTER)
            await self._reload_others()

    async def _reload_others(self) -> None:
        if not self.connected or self._kv is None:
            return
        try:
            state = await self._load()
        except Exception:                                # noqa: BLE001 - away again
            return
        for (room, name), (header, _) in state.items():
            if (room, name) in self._claims:
                continue
            holder = await self.holder(room, name)
            if holder is None or holder == self._id or self.on_message is None:
                continue
            self.on_message(room, name, holder, bytes([proto.HEADER]) + header)

    def _warn(self, kind: str, fmt: str, *args) -> None:
        now = time.monotonic()
        if now - self._warned.get(kind, -1e9) >= WARN_EVERY:
            self._warned[kind] = now
            log.warning(fmt, *args)

    @property
    def connected(self) -> bool:
        return self._nc is not None and self._nc.is_connected and not self._closing

    # ---------------------------------------------------------------- the kept state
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
        """Publish now, or drop the message while NATS is away (a live stream does not
        queue the past; the kept state is written again on reconnection)."""
        if not self.connected:
            self.dropped += 1
            return
        try:
            await self._nc.publish(f"{SUBJECT}.{room}.{name}", b"\x08" + self._id.encode() + message)
            self.published += 1
        except Exception as exc:                     # noqa: BLE001 - NATS away: local rooms go on
            self.dropped += 1
            self._warn("publish", "NATS at %s: publishing failed (%s)", self.url, self.options.redact(_why(exc)))

    def keep(self, room: str, name: str, header: bytes | None, gop: list[bytes] | None) -> None:
        """Write the kept state (the newest wins; written in the background, in order)."""
        old = self._dirty.get((room, name))
        if old is not None:
            header = header if header is not None else old[0]
        self._dirty[(room, name)] = (header, gop)
        self._wake.set()

    async def _write_loop(self) -> None:
        """Write what changed, newest first wins; while NATS is away, wait for it (the
        changes pile up as one entry per sender); a failed write is tried again after
        RETRY_FIRST seconds at the earliest, so nothing spins."""
        while True:
            await self._wake.wait()
            self._wake.clear()
            while self._dirty:
                if not self.connected:
                    await self._up.wait()
                    continue
                (room, name), (header, gop) = next(iter(self._dirty.items()))
                del self._dirty[(room, name)]
                try:
                    if header == b"":                # the sender is gone: forget it everywhere
                        self._written.pop((room, name), None)
                        for part in ("header", "gop", "owner"):
                            await self._kv.delete(f"{room}.{name}.{part}")
                        continue
                    if header is not None:
                        await self._kv.put(f"{room}.{name}.header", header)
                    if gop is not None:
                        await self._kv.put(f"{room}.{name}.gop", pack_gop(gop))
                    old = self._written.get((room, name), (None, None))
                    self._written[(room, name)] = (header if header is not None else old[0],
                                                   gop if gop is not None else old[1])
                except asyncio.CancelledError:
                    raise
                except Exception as exc:             # noqa: BLE001 - NATS away: tried again
                    if type(exc).__name__ == "MaxPayloadError":     # never fits: not tried again
                        self._warn("payload", "NATS at %s: the kept state of %s in %s is larger than NATS "
                                   "carries; late joiners on other processes wait for its next header",
                                   self.url, name, room)
                        continue
                    newer = self._dirty.get((room, name))
                    if newer is None:
                        self._dirty[(room, name)] = (header, gop)
                    elif newer[0] is None and header is not None:
                        self._dirty[(room, name)] = (header, newer[1])
                    self._warn("state", "NATS at %s: writing the kept state failed (%s); trying again",
                               self.url, self.options.redact(_why(exc)))
                    await asyncio.sleep(RETRY_FIRST)

    # ---------------------------------------------------------------- names
    async def claim(self, room: str, name: str, key_hash: str, alive: bool) -> bool:
        if not self.connected:
            self._claims[(room, name)] = key_hash    # NATS away: this process decides (claimed on reconnection)
            return True
        ok = await self._claim(room, name, key_hash, alive)
        if ok:
            self._claims[(room, name)] = key_hash
        return ok

    async def _claim(self, room: str, name: str, key_hash: str, alive: bool) -> bool:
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

    async def owner(self, room: str, name: str) -> dict | None:
        """The owner entry of a name (``{"key": key hash, "server": server id}``), or None
        (free, or NATS away)."""
        if not self.connected:
            return None
        try:
            entry = await self._kv.get(f"{room}.{name}.owner")
            doc = json.loads(entry.value) if entry.value else None
        except Exception:                            # noqa: BLE001 - none, or NATS away
            return None
        return doc if isinstance(doc, dict) else None

    async def holder(self, room: str, name: str) -> str | None:
        """The id of the serve process whose connection holds the name (its owner
        entry), or None: free, or NATS away."""
        doc = await self.owner(room, name)
        server = doc.get("server") if doc is not None else None
        return server if isinstance(server, str) else None

    async def release(self, room: str, name: str, key_hash: str) -> None:
        """Forget a sender everywhere (header, planes and owner), unless it is another
        process's and NATS is away: then it timed out here only because nothing was
        heard, and its own process, still there, speaks for it on reconnection."""
        ours = self._claims.pop((room, name), None) is not None
        if ours or self.connected:
            self.keep(room, name, b"", None)

    async def release_owner(self, room: str, name: str, key_hash: str) -> None:
        """Free the name if this key holds it (a connection that never sent a face)."""
        if self._claims.get((room, name)) == key_hash:
            del self._claims[(room, name)]
        if not self.connected:
            return
        try:
            entry = await self._kv.get(f"{room}.{name}.owner")
            if entry.value and json.loads(entry.value).get("key") == key_hash:
                await self._kv.delete(f"{room}.{name}.owner")
        except Exception:                            # noqa: BLE001 - gone already, or NATS away
            pass

    @property
    def max_message(self) -> int | None:
        """The largest message NATS carries (its max_payload), less our 9-byte prefix
        (the last one known while NATS is away)."""
        if self._nc is not None and self._nc.is_connected:
            self._max_payload = int(self._nc.max_payload)
        return self._max_payload - 9 if self._max_payload else None

    async def close(self) -> None:
        """Stop: flush what was published and close, in at most CLOSE_TIMEOUT seconds
        together; never waits for NATS to come back."""
        self._closing = True
        for task in (self._writer, self._resuming):
            if task is not None:
                task.cancel()
                try:
                    await task
                except BaseException:                # noqa: BLE001 - cancelled
                    pass
        nc = self._nc
        if nc is None:
            return
        if nc.is_connected:                          # what was published reaches NATS, if it answers soon
            try:
                await nc.flush(timeout=CLOSE_TIMEOUT / 2)
            except Exception:                        # noqa: BLE001 - NATS away, or frozen
                pass
        if not nc.is_closed:
            try:
                await asyncio.wait_for(nc.close(), CLOSE_TIMEOUT / 2)
            except Exception:                        # noqa: BLE001
                pass
