"""The receiving end of a live call, for any transport: feed it the server's messages
(or a byte stream of them), ask it for each participant's face at a presentation time.

    rx = Receiver()
    rx.feed(message)                      # from a network thread: bytes of one message
    for view in rx.views():               # from the render loop
        view.positions, view.normals      # (N, 3) float32 model units, the deformed head
        view.head.texture                 # atlas + UVs when the FDP was textured
        view.health.latency_p95_ms

Thread-safe: :meth:`feed` and the readers may be called from different threads (one
lock).  Personalising a new participant's head runs in a worker *process*
(:mod:`.workers`: a hard time limit, a bounded address space, the network's pixel
budget; the texture reduced to what a call draws; the face's measured memory within
:data:`~.limits.MAX_RECEIVER_PARTICIPANT_BYTES`), so that neither the network thread
nor the render loop waits on it, not even for the GIL; the generic head stands in until
it is ready.  The renderer draws a view
with :mod:`..render.embed` or :mod:`..render.room`.

What the receiver does with a stream:

* frames are decoded as their access unit arrives (:class:`.stream.live.LiveDecoder`)
  and turned into the 68 low-level values by the high-level decoder (held FAPs,
  visemes, expressions, interpolation), exactly as a file is played;
* with ``delay`` 0 the newest frame is shown (loopback and LAN); a ``delay`` in
  seconds shows the frame whose send time is that much in the past (a jitter buffer,
  for lossy paths);
* after :data:`LOST_AFTER` seconds without data a participant is "lost": its face
  returns smoothly to neutral over :data:`NEUTRAL_RETURN` seconds, and comes back when
  data does;
* health per participant: frames received and lost, resynchronisations, wire bit rate,
  end-to-end latency (the sender's frame time to decoding, and to presentation when the
  renderer reports it with :meth:`presented`).
"""
from __future__ import annotations

import collections
import dataclasses
import hashlib
import struct
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError
from .face.tables import FAP_COUNT
from .limits import (MAX_MESSAGE_BYTES, MAX_PERSONALISE_SECONDS, MAX_RECEIVER_PARTICIPANT_BYTES,
                     MAX_RECEIVER_TEXTURE_SIDE, MAX_STREAM_FRAMES, MAX_WIRE_IMAGE_PIXELS)
from .stream import protocol as proto
from .stream.high_level import HighLevelDecoder
from .stream.live import LiveDecoder
from .workers import WorkerError, personalise_job, shared_pool

__all__ = ["Receiver", "ParticipantView", "StreamHealth", "MessageSplitter", "LOST_AFTER", "NEUTRAL_RETURN"]

#: seconds without data after which a participant is shown as lost
LOST_AFTER = 0.5
#: seconds a lost participant's face takes to return to neutral
NEUTRAL_RETURN = 0.5
#: how often a participant's latency percentiles are taken again (s)
PERCENTILES_EVERY = 0.25
#: seconds of history for the bit rate and the latency percentiles
WINDOW = 5.0
#: FAP 3 (open_jaw) beyond this (FAP units) counts as talking
TALKING_JAW = 60.0
#: frames kept for a jitter delay (and for take()): 10 s at 100 fps
MAX_KEPT_FRAMES = 1024
#: seconds without any data after which a participant is dropped here even if the
#: server never says so (its "left" may have been lost with a connection)
GONE_AFTER = 10.0
#: names of departed participants whose health, head and recording are kept
MAX_REMEMBERED = 64
#: personalised heads kept by FDP digest, for every Receiver of this process that starts
#: from the package's generic head (a face seen again, in any room, is not personalised
#: again)
MAX_KEPT_HEADS = 16


class _HeadCache:
    """(FDP digest, pixel budget) -> (head, rig), the newest MAX_KEPT_HEADS, thread-safe."""

    def __init__(self, size: int = MAX_KEPT_HEADS):
        self.size = size
        self.items: collections.OrderedDict = collections.OrderedDict()
        self.lock = threading.Lock()

    def get(self, digest: str):
        with self.lock:
            got = self.items.get(digest)
            if got is not None:
                self.items.move_to_end(digest)
            return got

    def put(self, digest: str, value) -> None:
        with self.lock:
            self.items[digest] = value
            self.items.move_to_end(digest)
            while len(self.items) > self.size:
                self.items.popitem(last=False)


_SHARED_HEADS = _HeadCache()


@dataclass
class StreamHealth:
    """One participant's stream, as the receiver sees it."""

    name: str
    state: str = "joining"          # joining, live, lost, left, timeout, refused
    frames: int = 0                 # frames decoded
    lost: int = 0                   # frames never decoded (gaps, undecodable planes)
    resyncs: int = 0                # times the decoder had to wait for a random-access point
    damaged: int = 0                # access units that failed to decode
    bit_rate: float = 0.0           # wire bits/s over the last WINDOW seconds (AU messages, framing included)
    payload_bit_rate: float = 0.0   # ... of the planes alone
    latency_p50_ms: float | None = None    # the sender's frame time to decoding
    latency_p95_ms: float | None = None
    presented_p50_ms: float | None = None  # ... to presentation (reported by the renderer)
    presented_p95_ms: float | None = None
    idle_s: float = 0.0             # seconds since the last data
    talking: bool = False
    personalised: bool = False      # the participant's own head is ready (else the generic one)
    detail: str = ""                # why it was refused, or left

    def to_json(self) -> dict:
        return dict(self.__dict__)


@dataclass
class ParticipantView:
    """What a renderer needs for one participant at one moment."""

    name: str
    head: object                    # HeadModel (its texture, if any, is head.texture)
    pose: object                    # rig Pose: positions (N, 3) float32, pupil scales
    values: np.ndarray              # (68,) low-level FAP values shown (FAP units)
    frame: int | None               # the frame shown (None before the first)
    sent_at: float | None           # the sender's clock at that frame (Unix seconds)
    health: StreamHealth
    key: tuple = ()                 # changes whenever the head changes (for GPU caches)
    moment: tuple = ()              # what the pose depends on: equal moments, equal poses

    @property
    def positions(self) -> np.ndarray:
        return self.pose.positions

    @property
    def normals(self) -> np.ndarray:
        return self.head.normals(self.pose.positions)


@dataclass
class _Participant:
    name: str
    meta: proto.SessionMeta
    head: object
    rig: object
    personalised: bool
    generation: int
    decoder: LiveDecoder = field(default_factory=LiveDecoder)
    fapdec: HighLevelDecoder = field(default_factory=HighLevelDecoder)
    frames: collections.deque = field(default_factory=lambda: collections.deque(maxlen=MAX_KEPT_FRAMES))
    last_frame: int | None = None       # the last frame decoded
    last_seen: int | None = None        # the last frame that arrived
    failed: int = 0                     # frames that arrived since last_frame and could not be decoded
    last_data: float = 0.0
    state: str = "joining"
    health: StreamHealth | None = None
    wire: collections.deque = field(default_factory=collections.deque)        # (time, wire bytes, payload bytes)
    latency: collections.deque = field(default_factory=lambda: collections.deque(maxlen=2048))
    presented: collections.deque = field(default_factory=lambda: collections.deque(maxlen=2048))
    last_talk: float = -1e9
    pose_cache: tuple = (None, None)
    fdp_digest: str = ""
    decoded: int = 0                    # frames decoded since it joined (arrivals' cursor)
    percentiles: tuple = (-1e18, None, None, None, None)   # (when, latency p50, p95, presented p50, p95), ms


class MessageSplitter:
    """Messages from a byte stream (a transport without message framing): each message
    is preceded by its length, u32 big-endian.  A length above the limit is refused
    before anything is buffered for it."""

    def __init__(self, limit: int = MAX_MESSAGE_BYTES):
        self.limit = limit
        self._buf = bytearray()

    @staticmethod
    def frame(message: bytes) -> bytes:
        return struct.pack(">I", len(message)) + message

    def feed(self, data: bytes) -> list[bytes]:
        self._buf += data
        out = []
        while len(self._buf) >= 4:
            (n,) = struct.unpack_from(">I", self._buf)
            if n > self.limit or n == 0:
                self._buf.clear()
                raise proto.ProtocolError(f"a message of {n:,} bytes declared (1 to {self.limit:,})")
            if len(self._buf) < 4 + n:
                break
            out.append(bytes(self._buf[4:4 + n]))
            del self._buf[:4 + n]
        return out


def _percentiles(values) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    p50, p95 = np.percentile(np.asarray(values, float), (50, 95))
    return float(p50), float(p95)


class Receiver:
    """Participants of a call, decoded from the server's messages (module notes)."""

    def __init__(self, head=None, interpolate: bool = True, delay: float = 0.0, clock=time.time,
                 personalise: bool = True, background: bool = True, record=(),
                 max_image_pixels: int | None = MAX_WIRE_IMAGE_PIXELS, pool=None):
        """``head``: the generic head (default: the package's); ``delay``: seconds of
        jitter buffer (0: the newest frame); ``clock``: Unix seconds (the senders'
        frame times are on the same scale); ``personalise``: build each participant's
        head from its FDP (else every participant uses ``head``); ``background``: in a
        worker process (else inside :meth:`feed`); ``record``: names (or True: everyone)
        whose decoded frames are kept whole for :meth:`recording`;
        ``max_image_pixels``: the pixel budget of each image in an FDP; ``pool``: the
        :class:`~.workers.WorkerPool` (default: the process's shared one)."""
        from .face.head import load_generic_head
        from .face.rig import generic_rig

        self.head = head if head is not None else load_generic_head()
        self.rig = generic_rig() if head is None else None
        self.interpolate = interpolate
        self.delay = float(delay)
        self.clock = clock
        self.do_personalise = personalise
        self._lock = threading.RLock()
        self._slots: dict[int, _Participant] = {}
        self._by_name: dict[str, _Participant] = {}
        self._gone: dict[str, StreamHealth] = {}
        self._gone_samples: dict[str, tuple] = {}
        self._gone_heads: dict[str, tuple] = {}          # name -> (head, rig, key) of the departed
        self._generation = 0
        self._fps: dict[str, float] = {}
        self.welcome: dict | None = None
        self.errors: list[str] = []
        self.events: collections.deque = collections.deque(maxlen=256)    # (time, name, event, detail)
        self.rejected = 0                                                 # malformed messages
        self.max_image_pixels = max_image_pixels
        self._custom_head = head is not None
        self._pool = (pool if pool is not None else shared_pool()).start() if background and personalise else None
        # FDP digest -> (head, rig): the process's cache for the package's generic head
        self._heads = _HeadCache() if head is not None else _SHARED_HEADS
        self._pending: set[str] = set()                                    # FDP digests being personalised
        self._splitter = MessageSplitter()
        self._record = record
        self._records: dict[str, list] = {}                               # name -> [LiveFrame]
        self._fresh: dict[str, collections.deque] = {}                    # name -> (frame, sent, values)

    # ---------------------------------------------------------------- input
    def feed_bytes(self, data: bytes) -> None:
        """Bytes of a length-prefixed message stream (:class:`MessageSplitter`)."""
        for m in self._splitter.feed(data):
            self.feed(m)

    def feed(self, data: bytes, now: float | None = None) -> None:
        """One message from the server.  A malformed one is counted in
        :attr:`rejected` and otherwise ignored (one bad message never ends the call)."""
        now = self.clock() if now is None else now
        try:
            msg = proto.parse_server(data)
        except proto.ProtocolError as exc:
            with self._lock:
                self.rejected += 1
                self.errors.append(str(exc))
                del self.errors[:-20]
            return
        with self._lock:
            self._handle(msg, len(data), now)

    def _handle(self, msg: proto.Message, size: int, now: float) -> None:
        if msg.kind == proto.WELCOME:
            self.welcome = msg.doc
        elif msg.kind == proto.JOINED:
            self._join(msg, now)
        elif msg.kind in (proto.RELAYED_AU, proto.RELAYED_AU_RAP):
            p = self._slots.get(msg.slot)
            if p is not None:
                self._access_unit(p, msg, size, now)
        elif msg.kind == proto.EVENT:
            name, what = msg.doc["name"], msg.doc["event"]
            detail = str(msg.doc.get("detail", ""))[:300]
            self.events.append((now, name, what, detail))
            p = self._slots.get(msg.slot)
            if p is not None and p.name == name and what in ("left", "timeout"):
                p.state = what
                self._drop(p, detail)
            elif what == "refused":
                h = self._gone.setdefault(name, StreamHealth(name))
                h.state, h.detail = "refused", detail
            elif p is not None and what == "reconnected":
                p.last_data = now
        elif msg.kind == proto.ERROR:
            self.errors.append(str(msg.doc.get("error", ""))[:500])
            del self.errors[:-20]

    def _join(self, msg: proto.Message, now: float) -> None:
        meta = msg.meta
        old = self._by_name.get(meta.name)
        if old is not None and self._slots.get(msg.slot) is not old:
            self._slots.pop(next((s for s, q in self._slots.items() if q is old), -1), None)
        other = self._slots.get(msg.slot)
        if other is not None and other.name != meta.name:
            self._drop(other, "slot reused")
        digest = hashlib.sha256(bytes(msg.payload)).hexdigest() if msg.payload else ""
        same = old is not None and old.fdp_digest == digest
        self._generation += 1
        head, rig, ready = (old.head, old.rig, old.personalised) if same else self._head_for(digest)
        p = _Participant(meta.name, meta, head, rig, ready, self._generation, fdp_digest=digest)
        p.fapdec.retarget(tuple(getattr(rig, "high_channels", ())), getattr(rig, "interpolation", None))
        p.health = StreamHealth(meta.name, personalised=ready)
        if old is not None:                         # a reconnection keeps the counts
            h = old.health
            p.health.frames, p.health.lost, p.health.resyncs, p.health.damaged = h.frames, h.lost, h.resyncs, h.damaged
            p.latency, p.presented, p.wire = old.latency, old.presented, old.wire
            if old.meta.start == meta.start and old.meta.fps == meta.fps:
                # the same session, resumed (its sender or this receiver reconnected): the
                # frame numbers go on, so frames never shown across the break are counted
                p.last_frame, p.last_seen, p.failed = old.last_frame, old.last_seen, old.failed
        p.last_data = now
        self._slots[msg.slot] = p
        self._by_name[meta.name] = p
        self._gone.pop(meta.name, None)
        self.events.append((now, meta.name, "joined", ""))
        self._fps[meta.name] = meta.fps
        self._forget_oldest()
        if digest and not ready and self.do_personalise and digest not in self._pending:
            self._pending.add(digest)           # one job per face, however often it is announced
            args = (bytes(msg.payload), f"the FDP of {p.name}", self.max_image_pixels, MAX_RECEIVER_TEXTURE_SIDE,
                    MAX_RECEIVER_PARTICIPANT_BYTES, self.head if self._custom_head else None)
            if self._pool is not None:
                job = self._pool.submit(personalise_job, *args, timeout=MAX_PERSONALISE_SECONDS)
                job.add_done_callback(lambda f, p=p, digest=digest: self._personalised(p, digest, f))
            else:
                try:
                    self._personalised(p, digest, personalise_job(*args))
                except Exception as exc:        # noqa: BLE001 - a hostile FDP must never stop the call
                    self._personalised(p, digest, exc)

    def _head_for(self, digest: str):
        got = self._heads.get((digest, self.max_image_pixels)) if digest else None
        if got is not None:
            return got[0], got[1], True
        return self.head, self._generic_rig(), not digest or not self.do_personalise

    def _generic_rig(self):
        if self.rig is None:
            from .face.rig import FaceRig

            self.rig = FaceRig(self.head)
        return self.rig

    def _personalised(self, p: _Participant, digest: str, outcome) -> None:
        """A personalisation's outcome (a future, ``(head, rig)``, or an exception):
        the participant's own head, or why it keeps the generic one."""
        if hasattr(outcome, "result"):
            try:
                outcome = outcome.result()
            except BaseException as exc:        # noqa: BLE001 - cancelled, killed, refused: reported below
                outcome = exc
        with self._lock:
            self._pending.discard(digest)
            if isinstance(outcome, BaseException):
                if isinstance(outcome, WorkerError):
                    detail = f"FDP refused: its personalisation did not finish ({outcome})"
                elif isinstance(outcome, InputError):
                    detail = f"FDP refused: {outcome}"
                else:
                    detail = f"FDP could not be used: {type(outcome).__name__}"
                p.health.detail = detail
                self.events.append((self.clock(), p.name, "fdp-refused", detail[:300]))
                return
            head, rig = outcome
            self._heads.put((digest, self.max_image_pixels), (head, rig))     # a stricter budget checks again
            p = self._by_name.get(p.name, p)
            if p.fdp_digest == digest and not p.personalised:
                p.head, p.rig, p.personalised = head, rig, True
                p.fapdec.retarget(tuple(getattr(rig, "high_channels", ())), rig.interpolation)
                p.health.personalised = True
                p.pose_cache = (None, None)
                self._generation += 1
                p.generation = self._generation

    def _forget_oldest(self) -> None:
        """What is kept about departed names stays bounded (a hostile server could invent
        names without end)."""
        for table in (self._gone, self._gone_samples, self._gone_heads, self._fps, self._fresh, self._records):
            while len(table) > MAX_REMEMBERED:
                table.pop(next(iter(table)))

    def _drop(self, p: _Participant, detail: str) -> None:
        state = p.state
        self._health(p, self.clock())           # the last figures, kept with the name
        p.health.detail = detail
        p.health.state = state
        self._gone[p.name] = p.health
        self._gone_samples[p.name] = (p.latency, p.presented)
        self._gone_heads[p.name] = (p.head, p.rig, (p.name, p.generation))
        self._forget_oldest()
        for s, q in list(self._slots.items()):
            if q is p:
                del self._slots[s]
        if self._by_name.get(p.name) is p:
            del self._by_name[p.name]

    def _access_unit(self, p: _Participant, msg: proto.Message, size: int, now: float) -> None:
        h = p.health
        expected = p.last_seen + 1 if p.last_seen is not None else \
            max(0, int(round((now - p.meta.start) * p.meta.fps)))
        number = proto.unwrap_frame(msg.frame, expected)
        p.last_data = now
        p.wire.append((now, size, len(msg.payload)))
        while p.wire and p.wire[0][0] < now - WINDOW:
            p.wire.popleft()
        if p.last_seen is not None and number <= p.last_seen:
            return                          # had it already (a catch-up after a cut sends it again)
        p.last_seen = number
        was_synced = p.decoder.synchronised
        f = p.decoder.decode(msg.payload, number)
        if f is None:                       # arrived, but cannot be shown: lost
            h.lost += 1
            p.failed += 1
            h.damaged = p.decoder.damaged
            if was_synced:
                h.resyncs += 1
            return
        if p.last_frame is not None:        # frames that never arrived (cut from a slow queue)
            h.lost += max(0, number - p.last_frame - 1 - f.skipped - p.failed)
        p.failed = 0
        p.last_frame = number
        values = p.fapdec.for_rig(p.fapdec.frame(f.values, f.mask, f.visemes, f.expressions).astype(np.float32),
                                  p.rig)
        sent = p.meta.start + number / p.meta.fps
        p.frames.append((sent, number, values))
        p.decoded += 1
        self._fresh.setdefault(p.name, collections.deque(maxlen=MAX_KEPT_FRAMES)).append((number, sent, values))
        if self._record is True or p.name in self._record:
            rec = self._records.setdefault(p.name, [])
            if len(rec) < MAX_STREAM_FRAMES:
                rec.append(f)
        h.frames += 1
        p.latency.append((now, (now - sent) * 1000.0))
        if abs(values[2]) > TALKING_JAW or (f.mask[0] and f.visemes[0] != 0):
            p.last_talk = now
        if p.state != "live":
            p.state = "live"

    # ---------------------------------------------------------------- output
    def names(self) -> list[str]:
        with self._lock:
            return sorted(self._by_name)

    def meta(self, name: str) -> proto.SessionMeta | None:
        """The session header of a present participant."""
        with self._lock:
            p = self._by_name.get(name)
            return None if p is None else p.meta

    def presented(self, name: str, frame: int | None, at: float | None = None) -> None:
        """The renderer shows participant ``name``'s ``frame`` now (or at ``at``, Unix
        seconds): it counts in the presentation latency."""
        if frame is None:
            return
        at = self.clock() if at is None else at
        with self._lock:
            p = self._by_name.get(name)
            if p is not None:
                p.presented.append((at, (at - (p.meta.start + frame / p.meta.fps)) * 1000.0))

    def health(self, name: str | None = None, now: float | None = None):
        """One participant's :class:`StreamHealth` (the gone ones included), or, without
        ``name``, everyone's (name -> health)."""
        now = self.clock() if now is None else now
        with self._lock:
            if name is not None:
                p = self._by_name.get(name)
                return self._health(p, now) if p is not None else self._gone.get(name)
            out = {n: h for n, h in self._gone.items()}
            out.update({n: self._health(p, now) for n, p in self._by_name.items()})
            return out

    def _health(self, p: _Participant, now: float) -> StreamHealth:
        h = p.health
        while p.wire and p.wire[0][0] < now - WINDOW:
            p.wire.popleft()
        span = min(WINDOW, max(1e-3, now - p.wire[0][0])) if p.wire else WINDOW
        if p.wire and len(p.wire) > 1:
            span = max(span, (len(p.wire) - 1) / p.meta.fps)
        h.bit_rate = 8.0 * sum(w[1] for w in p.wire) / span if p.wire else 0.0
        h.payload_bit_rate = 8.0 * sum(w[2] for w in p.wire) / span if p.wire else 0.0
        at = p.percentiles[0]
        if not 0.0 <= now - at < PERCENTILES_EVERY:
            # a render loop asks for the health every frame: the percentiles are taken
            # again at most every PERCENTILES_EVERY seconds
            p.percentiles = (now, *_percentiles([v for t, v in p.latency if t >= now - WINDOW]),
                             *_percentiles([v for t, v in p.presented if t >= now - WINDOW]))
        _, h.latency_p50_ms, h.latency_p95_ms, h.presented_p50_ms, h.presented_p95_ms = p.percentiles
        h.idle_s = max(0.0, now - p.last_data)
        if p.state == "live" and h.idle_s > LOST_AFTER:
            p.state = "lost"
        elif p.state == "lost" and h.idle_s <= LOST_AFTER:
            p.state = "live"
        h.state = p.state
        h.talking = now - p.last_talk < 0.3
        h.personalised = p.personalised
        return h

    def arrivals(self, name: str, since: int = 0) -> tuple[int, list[float]]:
        """``(cursor, sender times (s))`` of the frames of ``name`` decoded since
        ``cursor`` was ``since`` (the last MAX_KEPT_FRAMES; all of them after a
        reconnection).  Unlike :meth:`take` it takes nothing: a render loop can wake on
        it while the host takes the frames."""
        with self._lock:
            p = self._by_name.get(name)
            if p is None:
                return 0, []
            n = p.decoded
            k = len(p.frames) if n < since else min(n - since, len(p.frames))
            return n, [p.frames[i][0] for i in range(len(p.frames) - k, len(p.frames))]

    def take(self, name: str) -> list[tuple[int, float, np.ndarray]]:
        """The frames of ``name`` decoded since the last call, in order: ``(frame number,
        the sender's time of it, (68,) low-level values, with the weights of a substitute
        face's own visemes / expressions after them)`` (the last MAX_KEPT_FRAMES)."""
        with self._lock:
            q = self._fresh.get(name)
            if not q:
                return []
            out = list(q)
            q.clear()
            return out

    def recording(self, name: str):
        """Every decoded frame of a recorded participant as a FAP sequence (the stream as
        sent, before holding and interpolation: what ``--record`` writes)."""
        from .stream.live import sequence_of

        with self._lock:
            frames = list(self._records.get(name, ()))
            fps = self._fps.get(name, 25.0)
        return sequence_of(frames, fps, f"live:{name}")

    def head_of(self, name: str):
        """``(head, rig, key)`` of ``name`` (the last it had, if it has left), or None;
        ``key`` changes whenever the head does (the generic head standing in, then the
        personalised one)."""
        with self._lock:
            p = self._by_name.get(name)
            return (p.head, p.rig, (p.name, p.generation)) if p is not None else self._gone_heads.get(name)

    def fdp_digest(self, name: str) -> str:
        """The SHA-256 (hex) of ``name``'s FDP blob as received ('' without an FDP, or
        when ``name`` is not present): equal digests mean the same face."""
        with self._lock:
            p = self._by_name.get(name)
            return p.fdp_digest if p is not None else ""

    def pose_of(self, name: str, values: np.ndarray):
        """``(head, pose, key)``: ``values`` on ``name``'s head (the last one it had, if it
        has left): for rendering every frame of :meth:`take`."""
        got = self.head_of(name)
        if got is None:
            return None
        return got[0], got[1].pose(values), got[2]

    def latency_samples(self, name: str) -> tuple[list[float], list[float]]:
        """Every kept latency sample (ms) of ``name``: to decoding, to presentation."""
        with self._lock:
            p = self._by_name.get(name)
            latency, presented = (p.latency, p.presented) if p is not None else self._gone_samples.get(name, ((), ()))
            return [v for _, v in latency], [v for _, v in presented]

    def view(self, name: str, now: float | None = None) -> ParticipantView | None:
        now = self.clock() if now is None else now
        with self._lock:
            p = self._by_name.get(name)
            snap = None if p is None else self._snapshot(p, now)
        return None if snap is None else self._finish_view(snap)

    def views(self, now: float | None = None, pose: bool = True) -> list[ParticipantView]:
        """Every participant present, by name.  ``pose=False``: a view's pose is None
        unless it is the one last computed for its moment (:meth:`pose_view` computes
        it): a render loop that draws only some of them poses only those."""
        now = self.clock() if now is None else now
        with self._lock:
            self._expire(now)
            snaps = [self._snapshot(self._by_name[n], now) for n in sorted(self._by_name)]
        return [self._finish_view(s, pose) for s in snaps]

    def pose_view(self, view: ParticipantView) -> ParticipantView:
        """``view`` with its pose (itself if it has one); without one still if its
        participant has left or has a new head since."""
        if view.pose is not None:
            return view
        with self._lock:
            p = self._by_name.get(view.name)
            if p is None or not view.moment or p.generation != view.moment[2]:
                return view
            rig, cache = p.rig, p.pose_cache
        if cache[0] == view.moment:
            return dataclasses.replace(view, pose=cache[1])
        got = rig.pose(view.values)
        with self._lock:
            if p.generation == view.moment[2]:
                p.pose_cache = (view.moment, got)
        return dataclasses.replace(view, pose=got)

    def _expire(self, now: float) -> None:
        for p in list(self._by_name.values()):
            if now - p.last_data > GONE_AFTER:
                p.state = "timeout"
                self._drop(p, f"no data for {GONE_AFTER:g} s")

    def _snapshot(self, p: _Participant, now: float) -> tuple:
        """What a view needs, taken under the lock (the pose is computed outside it, so
        the network thread is never held up by a render loop's deformation)."""
        h = dataclasses.replace(self._health(p, now))
        frame = sent = None
        values = np.zeros(FAP_COUNT, np.float32)
        if p.frames:
            pick = p.frames[-1]
            if self.delay > 0:
                due = now - self.delay
                for item in reversed(p.frames):
                    if item[0] <= due:
                        pick = item
                        break
                else:
                    pick = p.frames[0]
            sent, frame, values = pick
        fade = 1.0
        if h.idle_s > LOST_AFTER:
            x = min(1.0, (h.idle_s - LOST_AFTER) / NEUTRAL_RETURN)
            fade = 1.0 - x * x * (3.0 - 2.0 * x)
        key = (frame, fade, p.generation)
        return p, p.head, p.rig, values * fade, frame, sent, h, key, p.pose_cache

    def _finish_view(self, snap: tuple, pose: bool = True) -> ParticipantView:
        p, head, rig, values, frame, sent, h, key, cache = snap
        if cache[0] == key:
            got = cache[1]
        elif pose:
            got = rig.pose(values)
            with self._lock:
                if p.generation == key[2]:
                    p.pose_cache = (key, got)
        else:
            got = None
        return ParticipantView(p.name, head, got, values, frame, sent, h, (p.name, key[2]), key)

    def wait_personalised(self, timeout: float = 30.0) -> bool:
        """Wait until every present participant's head is ready (tests, screenshots)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self._lock:
                if all(p.personalised or p.health.detail for p in self._by_name.values()):
                    return True
            time.sleep(0.02)
        return False

    def close(self) -> None:
        """Nothing to stop: the worker pool is the process's (its jobs for faces that
        are no longer wanted finish and are dropped)."""
