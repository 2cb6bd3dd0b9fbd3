"""Benchmark rows of hostile peers (``mpeg4face bench --only-call``; the tests in
``tests/test_hostile_peers.py`` run the same functions, shorter):

* **gaps**: a ``serve`` process relays a ``send`` process's speech (25 fps, real time)
  to a receiver in this process; the largest gap between the sender's access units as
  they arrive, while nothing else happens, while a hostile peer sends the costliest
  session headers the limits allow (its FDP checked at the server), and while a new
  face is personalised at the receiver;
* **memory**: a ``serve`` process's resident memory per participant after several
  senders each sent the largest FDP the limits allow, and a receiving process's
  growth per participant once each of those faces is personalised.

The hostile FDPs (:func:`hostile_fdps`):

* ``spaces``: part 1 (the FDP's JSON) inflating to its limit, 32 MiB, of spaces (32 KB
  on the wire: it took 2.4 s to refuse, and froze every room for 1.1 s);
* ``pixels``: a 1.8 KB PNG that declares 8192 x 8192 pixels (200 MB once decoded);
* ``budget``: the astronaut sample with its photo at the pixel budget, 2048 x 2048:
  accepted, the costliest FDP to check and to personalise that a receiver takes.
"""
from __future__ import annotations

import asyncio
import functools
import io
import json
import os
import struct
import subprocess
import sys
import time
import zlib

import numpy as np

from .benchrows import row as _row
from .benchrows import serve_process
from .benchrows import stop_process as stop

SAMPLES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "samples")


# ---------------------------------------------------------------------- inputs
def _part(kind: int, data: bytes) -> bytes:
    return struct.pack(">BI", kind, len(data)) + data


def _png(pixels: np.ndarray) -> bytes:
    from PIL import Image

    out = io.BytesIO()
    Image.fromarray(pixels).save(out, format="PNG", compress_level=9)
    return out.getvalue()


@functools.lru_cache(maxsize=2)
def _parts_of(which: str) -> tuple:
    """The astronaut's FDP parts with its photo replaced: ``budget``, the photo scaled
    to the pixel budget (2048 x 2048); ``largest``, noise (incompressible) of the size
    that makes the session header just fit in a message."""
    from PIL import Image

    from .decoder.fdp.definition import read_fdp
    from .decoder.fdp.wire import pack_fdp
    from .decoder.limits import MAX_MESSAGE_BYTES, MAX_WIRE_IMAGE_PIXELS

    fdp = read_fdp(os.path.join(SAMPLES, "astronaut.json"))
    if which == "budget":
        side = int(MAX_WIRE_IMAGE_PIXELS ** 0.5)
        fdp.texture = np.asarray(Image.fromarray(fdp.texture).resize((side, side), Image.BICUBIC), np.uint8)
    else:
        side = int(((MAX_MESSAGE_BYTES - 64 * 1024) / 3.0) ** 0.5)
        fdp.texture = np.random.default_rng(0).integers(0, 256, (side, side, 3), dtype=np.uint8)
    raw, parts, pos = zlib.decompress(pack_fdp(fdp)), [], 0
    while pos < len(raw):
        kind, n = struct.unpack_from(">BI", raw, pos)
        parts.append((kind, raw[pos + 5:pos + 5 + n]))
        pos += 5 + n
    return tuple(parts)


def budget_fdp(seed: int = 0, which: str = "budget") -> bytes:
    """The astronaut's FDP with its photo scaled to the network's pixel budget (or, with
    ``which="largest"``, the largest FDP a session header carries); a different
    ``seed`` moves one feature point by a micrometre: a different face of the same cost."""
    out = []
    for kind, data in _parts_of(which):
        if kind == 1 and seed:
            doc = json.loads(data)
            point = next(iter(doc["feature_points"]))
            doc["feature_points"][point][0] += 1e-6 * seed
            data = json.dumps(doc).encode()
        out.append(_part(kind, data))
    return zlib.compress(b"".join(out), 1)


@functools.lru_cache(maxsize=1)
def hostile_fdps() -> dict[str, bytes]:
    """The hostile FDP blobs of the module notes, by name."""
    from .decoder.limits import MAX_FDP_FILE_BYTES

    spaces = zlib.compress(_part(1, b"{" + b" " * (MAX_FDP_FILE_BYTES - 2) + b"}"), 9)
    return {"spaces": spaces, "pixels": _pixel_bomb(), "budget": budget_fdp()}


def _pixel_bomb() -> bytes:
    """The astronaut's FDP with its texture swapped for a black PNG that declares
    8192 x 8192 pixels (200 MB decoded, a few KB on the wire)."""
    from .decoder.fdp.definition import read_fdp
    from .decoder.fdp.wire import pack_fdp

    w = h = 8192
    comp = zlib.compressobj(1)
    block = b"\x00" * ((w * 3 + 1) * 256)
    idat = b"".join(comp.compress(block) for _ in range(h // 256)) + comp.flush()

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    png = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
           + chunk(b"IDAT", idat) + chunk(b"IEND", b""))
    fdp = read_fdp(os.path.join(SAMPLES, "astronaut.json"))
    fdp.texture = np.zeros((8, 8, 3), np.uint8)
    small = zlib.decompress(pack_fdp(fdp))
    parts, pos = [], 0                  # the same FDP with its texture part (kind 2) swapped
    while pos < len(small):
        kind, n = struct.unpack_from(">BI", small, pos)
        parts.append(_part(kind, png if kind == 2 else small[pos + 5:pos + 5 + n]))
        pos += 5 + n
    return zlib.compress(b"".join(parts), 9)



# ---------------------------------------------------------------------- processes
def serve(*extra) -> tuple[subprocess.Popen, str]:
    return serve_process("--no-viewer", *extra)


def rss_mb(pid: int) -> float:
    """Resident memory of a process (MB)."""
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def sender(url: str, room: str, name: str, *extra) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "mpeg4face", "send", f"{url}/{room}/{name}", "--fap",
                             os.path.join(SAMPLES, "speech.fap"), "--loop", "--quiet", *extra],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


async def send_header(url: str, room: str, name: str, blob: bytes, hold: float = 0.0) -> list[bytes]:
    """Connect as ``name``, send a session header with ``blob`` as its FDP, and return
    what the server said within ``hold`` seconds (until it refused the header, if it
    did sooner)."""
    from websockets.asyncio.client import connect

    from .decoder.limits import MAX_MESSAGE_BYTES
    from .decoder.stream import protocol as proto

    meta = proto.SessionMeta(name, 25.0, 1, 25, time.time(), "s-" + name)
    said = []
    async with connect(f"{url}/{room}/{name}", max_size=MAX_MESSAGE_BYTES, compression=None) as ws:
        await ws.send(proto.hello(None, receive=False, send=True, key=name))
        said.append(await asyncio.wait_for(ws.recv(), 10))
        await ws.send(proto.header(meta, blob))
        end = time.monotonic() + hold
        while True:
            try:
                said.append(await asyncio.wait_for(ws.recv(), max(0.05, end - time.monotonic())))
            except (asyncio.TimeoutError, Exception):       # noqa: BLE001 - quiet, or closed
                break
            if time.monotonic() > end or (isinstance(said[-1], bytes) and b"refused" in said[-1]):
                break
    return said


def _speech_units(n: int) -> list[bytes]:
    """The first ``n`` frames of speech.fap as AU messages."""
    from .decoder.stream import protocol as proto
    from .decoder.stream.fap_file import read_fap
    from .decoder.stream.live import LiveEncoder

    seq = read_fap(os.path.join(SAMPLES, "speech.fap"))
    enc = LiveEncoder(seq.fps)
    out = []
    for i in range(min(n, len(seq))):
        au, _ = enc.encode(seq.frame_numbers[i], seq.masks[i], seq.values[i], seq.visemes[i], seq.expressions[i])
        out.append(proto.au(au.frame, au.payload, au.random_access))
    return out


class GapMeter:
    """A receiver of a room that timestamps each access unit of one participant (in
    the network thread, before anything else is done with it)."""

    def __init__(self, url: str, room: str, name: str, personalise: bool = False):
        from .decoder.receiver import Receiver
        from .decoder.stream import protocol as proto
        from .net.client import CallClient, Endpoint

        self.name = name
        self.rx = Receiver(personalise=personalise, background=True)
        self.arrivals: list[float] = []
        self.slot: int | None = None
        self.proto = proto
        self.client = CallClient(Endpoint.parse(f"{url}/{room}"), on_message=self.feed)
        self.task = None

    def feed(self, data: bytes) -> None:
        kind = data[0] if data else 0
        if kind == self.proto.JOINED:
            try:
                msg = self.proto.parse_server(data)
                if msg.meta.name == self.name:
                    self.slot = msg.slot
            except self.proto.ProtocolError:
                pass
        elif kind in (self.proto.RELAYED_AU, self.proto.RELAYED_AU_RAP) and len(data) > 1 and data[1] == self.slot:
            self.arrivals.append(time.perf_counter())
        self.rx.feed(data)

    def largest_gap(self, since: float, until: float) -> float:
        """The largest gap (s) between arrivals in [since, until] (and from since to the
        first, and the last to until)."""
        a = [since] + [t for t in self.arrivals if since <= t <= until] + [until]
        return float(np.max(np.diff(a))) if len(a) > 1 else float("inf")

    async def start(self) -> "GapMeter":
        self.task = asyncio.ensure_future(self.client.run())
        await asyncio.wait_for(self.client.connected.wait(), 10)
        end = time.monotonic() + 15
        while time.monotonic() < end and len(self.arrivals) < 10:
            await asyncio.sleep(0.05)
        return self

    async def close(self) -> None:
        await self.client.aclose(self.task)
        self.rx.close()


async def measure_gaps(seconds: float = 4.0, attacks: int = 3) -> dict:
    """The largest gap (ms) between the legitimate sender's access units at a
    receiver: quiet; while a hostile peer sends each hostile FDP ``attacks`` times;
    while the receiver personalises a new face (the pixel budget's)."""
    blobs = hostile_fdps()                  # made before anything is measured (this loop stamps arrivals)
    budget_file = _budget_file()
    proc, url = serve()
    send = sender(url, "call", "ann")
    meter = None
    try:
        meter = await GapMeter(url, "call", "ann", personalise=True).start()
        out: dict = {}
        t0 = time.perf_counter()
        await asyncio.sleep(seconds)
        out["quiet"] = meter.largest_gap(t0, time.perf_counter())
        for what in ("spaces", "pixels"):
            t0 = time.perf_counter()
            said = await asyncio.gather(*(send_header(url, "call", f"{what}{i}", blobs[what], hold=30.0)
                                          for i in range(attacks)))
            await asyncio.sleep(max(0.5, seconds / 2))
            out[what] = meter.largest_gap(t0, time.perf_counter())
            out[what + "_refused"] = all(any(b"refused" in a for a in answers if isinstance(a, bytes))
                                         for answers in said)
        # a new face at the receiver (the server checks it too)
        t0 = time.perf_counter()
        bob = sender(url, "call", "bob", "--fdp", budget_file)
        try:
            ok = False
            end = time.monotonic() + 60
            while time.monotonic() < end:
                h = meter.rx.health("bob")
                if h is not None and (h.personalised or h.detail):
                    ok = h.personalised
                    break
                await asyncio.sleep(0.05)
            out["personalise_s"] = time.perf_counter() - t0
            await asyncio.sleep(0.3)
            out["personalise"] = meter.largest_gap(t0, time.perf_counter())
            out["personalised"] = ok
        finally:
            stop(bob)
        return {k: (v * 1000.0 if isinstance(v, float) and not k.endswith("_s") else v) for k, v in out.items()}
    finally:
        if meter is not None:
            await meter.close()
        stop(send)
        stop(proc)


_BUDGET_FILE: list = []


def _budget_file() -> str:
    """The pixel budget's FDP as a JSON file with its PNG beside it (for ``send``)."""
    if not _BUDGET_FILE:
        import tempfile

        from PIL import Image

        folder = tempfile.mkdtemp(prefix="mpeg4face-budget-")
        doc = json.load(open(os.path.join(SAMPLES, "astronaut.json")))
        from .decoder.fdp.definition import read_fdp
        from .decoder.limits import MAX_WIRE_IMAGE_PIXELS

        fdp = read_fdp(os.path.join(SAMPLES, "astronaut.json"))
        side = int(MAX_WIRE_IMAGE_PIXELS ** 0.5)
        Image.fromarray(fdp.texture).resize((side, side), Image.BICUBIC).save(os.path.join(folder, "photo.png"))
        doc["texture"]["image"] = "photo.png"
        path = os.path.join(folder, "face.json")
        with open(path, "w") as f:
            json.dump(doc, f)
        _BUDGET_FILE.append(path)
    return _BUDGET_FILE[0]


async def server_memory(participants: int = 4) -> dict:
    """A ``serve`` process's resident memory (MB) before and after ``participants``
    senders each sent the pixel budget's FDP (a receiver in the room has had every
    header); per participant."""
    from websockets.asyncio.client import connect

    from .decoder.limits import MAX_MESSAGE_BYTES
    from .decoder.stream import protocol as proto

    proc, url = serve()
    try:
        blobs = [budget_fdp(i + 1, "largest") for i in range(participants)]
        async with connect(f"{url}/mem", max_size=MAX_MESSAGE_BYTES, compression=None) as rx:
            await rx.send(proto.hello(None, receive=True))
            await rx.recv()
            await asyncio.sleep(0.5)
            before = rss_mb(proc.pid)
            peak = before
            conns = []
            meta = [proto.SessionMeta(f"p{i}", 25.0, 1, 25, time.time(), f"s{i}") for i in range(participants)]
            for i in range(participants):
                ws = await connect(f"{url}/mem/p{i}", max_size=MAX_MESSAGE_BYTES, compression=None)
                await ws.send(proto.hello(None, receive=False, send=True, key=f"k{i}"))
                await ws.recv()
                await ws.send(proto.header(meta[i], blobs[i]))
                conns.append(ws)
            for ws in conns:                   # a second of planes, as every real sender sends after its header
                for a in _speech_units(25):
                    await ws.send(a)
            joined, end = 0, time.monotonic() + 60
            while joined < participants and time.monotonic() < end:
                try:
                    m = await asyncio.wait_for(rx.recv(), 1.0)
                except asyncio.TimeoutError:
                    peak = max(peak, rss_mb(proc.pid))
                    continue
                joined += isinstance(m, bytes) and m[:1] == bytes([proto.JOINED])
                peak = max(peak, rss_mb(proc.pid))
            await asyncio.sleep(1.0)
            after = rss_mb(proc.pid)
            for ws in conns:
                await ws.close()
        return {"before": before, "after": after, "peak": max(peak, after), "joined": joined,
                "per_participant": (after - before) / participants,
                "peak_per_participant": (max(peak, after) - before) / participants,
                "blob_mb": float(np.mean([len(b) for b in blobs])) / 2**20}
    finally:
        stop(proc)


def receiver_memory(participants: int = 4) -> dict:
    """This process's resident memory (MB) growth per participant once a Receiver has
    personalised ``participants`` faces at the pixel budget (run in a fresh process:
    ``python -m mpeg4face.bench_peers receiver-memory N``)."""
    from .decoder.receiver import Receiver
    from .decoder.stream import protocol as proto

    blobs = [budget_fdp(seed=i + 1) for i in range(participants)]
    rx = Receiver(background=True)
    rx.feed(proto.welcome("mem", None, "x", {}))
    time.sleep(1.0)
    import gc

    gc.collect()
    before = rss_mb(os.getpid())
    for i, blob in enumerate(blobs):
        meta = proto.SessionMeta(f"p{i}", 25.0, 1, 25, time.time(), f"s{i}")
        rx.feed(proto.joined(i, meta, blob))
    ok = rx.wait_personalised(120.0)
    blobs.clear()
    gc.collect()
    after = rss_mb(os.getpid())
    personalised = sum(1 for h in rx.health().values() if h.personalised)
    return {"before": before, "after": after, "per_participant": (after - before) / participants,
            "personalised": personalised, "ok": ok}


def receiver_memory_in_process(participants: int = 4) -> dict:
    out = subprocess.run([sys.executable, "-m", "mpeg4face.bench_peers", "receiver-memory", str(participants)],
                         capture_output=True, text=True, timeout=600)
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-2000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


# ---------------------------------------------------------------------- rows
def peer_rows(quick: bool = False) -> list[dict]:
    from .decoder.limits import MAX_RECEIVER_PARTICIPANT_BYTES, MAX_SERVER_PARTICIPANT_BYTES

    g = asyncio.run(measure_gaps(2.0 if quick else 6.0, 1 if quick else 3))
    rows = [
        _row("hostile peers: largest gap between a sender's planes at a receiver, quiet", g["quiet"], "ms"),
        _row("hostile peers: ... while a peer sends a 32 MiB-of-spaces FDP (refused at the server)", g["spaces"],
             "ms", "<= 100 ms"),
        _row("hostile peers: ... while a peer sends an 8192x8192 PNG in its FDP (refused from its header)",
             g["pixels"], "ms", "<= 100 ms"),
        _row("hostile peers: ... while the receiver personalises a face at the pixel budget (2048x2048)",
             g["personalise"], "ms", "<= 100 ms"),
        _row("hostile peers: that personalisation, header sent to face shown", g["personalise_s"], "s"),
    ]
    n = 2 if quick else 4
    s = asyncio.run(server_memory(n))
    r = receiver_memory_in_process(n)
    rows += [
        _row(f"memory: serve, growth per participant (the largest FDP a header carries, {s['blob_mb']:.1f} MB)",
             s["per_participant"], "MB", f"<= {MAX_SERVER_PARTICIPANT_BYTES >> 20} MB"),
        _row("memory: serve, peak growth per participant while the headers were checked", s["peak_per_participant"],
             "MB"),
        _row("memory: a receiving process, growth per personalised participant (pixel budget)",
             r["per_participant"], "MB", f"<= {MAX_RECEIVER_PARTICIPANT_BYTES >> 20} MB"),
    ]
    return rows


if __name__ == "__main__":
    if len(sys.argv) >= 2 and sys.argv[1] == "receiver-memory":
        print(json.dumps(receiver_memory(int(sys.argv[2]) if len(sys.argv) > 2 else 4)))
