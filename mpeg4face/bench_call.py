"""Benchmark rows of live calls (``mpeg4face bench --only-call``, and in the full run):

* loopback end-to-end latency through a ``serve`` process: a ``send`` process paces
  speech.fap in real time at 25 fps; this process receives, decodes and renders each
  new frame (320x320, 4x MSAA, read back): the sender's frame time to decoding and to
  pixels, p50/p95; the wire bit rate against the file bitstream's own;
* one ``serve`` process on NATS under a room of N participants, each sending 25 fps and
  receiving everyone else (N x (N-1) x 25 deliveries/s), from a load generator in this
  process: deliveries/s achieved and relay latency (send to receive) p50/p95, for
  growing N; then the same rooms split over two ``serve`` processes;
* receiver memory over an accelerated 30-minute call of three participants;
* the room window at its defaults (960x720, 4x MSAA) under Xvfb, showing three ``send``
  processes through ``serve``: the sender's frame time to pixels, p50/p95, with the
  window's latency budget on (it lowers MSAA, then the tiles' resolution) and off, in
  the same run.
"""
from __future__ import annotations

import asyncio
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

from .benchrows import row as _row
from .benchrows import serve_process as _serve
from .benchrows import stop_process as _stop

SAMPLES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "samples")


def _speech_path() -> str:
    return os.path.join(SAMPLES, "speech.fap")


# ---------------------------------------------------------------------- latency and bit rate
def latency_rows(seconds: float = 10.0, samples: int = 4, size: int = 320, source: list[str] | None = None,
                 label: str = "sender frame time", target: str = "<= 40 ms") -> list[dict]:
    """Latency of a loopback call through ``serve``: the sender's frame time to decoded
    and to pixels in this process.  ``source``: the sender's source options (default:
    a face and the speech sample, looped); the bit rate rows come with the default."""
    from .decoder.receiver import Receiver
    from .decoder.stream.bitstream import encode_fba
    from .decoder.stream.fap_file import read_fap
    from .net.client import CallClient, Endpoint
    from .render.context import create_headless_context
    from .render.embed import ParticipantRenderer
    from .render.target import RenderTarget

    server, url = _serve()
    sender = None
    loop = asyncio.new_event_loop()
    threading.Thread(target=loop.run_forever, daemon=True).start()
    receiver = Receiver()
    client = CallClient(Endpoint.parse(f"{url}/bench"), on_message=receiver.feed)
    task = asyncio.run_coroutine_threadsafe(client.run(), loop)
    try:
        ctx = create_headless_context()
        faces = ParticipantRenderer(ctx)
        rt = RenderTarget(ctx, (size, size), samples)
        what_sent = source or ["--fdp", os.path.join(SAMPLES, "person.wrl"), "--fap", _speech_path(), "--loop"]
        sender = subprocess.Popen([sys.executable, "-m", "mpeg4face", "send", f"{url}/bench/alice", *what_sent,
                                   "--exit-after", str(seconds + 3)], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE)
        end = time.monotonic() + seconds + 1.5
        shown = None
        while time.monotonic() < end:
            view = receiver.view("alice")
            if view is None or view.frame == shown:
                time.sleep(0.001)
                continue
            faces.draw(view, (0, 0, size, size), framebuffer=rt.multisampled)
            if rt.samples:
                ctx.copy_framebuffer(rt.resolved, rt.multisampled)
            rt.read()
            receiver.presented("alice", view.frame)
            shown = view.frame
        decode, presented = receiver.latency_samples("alice")
        h = receiver.health("alice")
    finally:
        loop.call_soon_threadsafe(client.stop)
        try:
            task.result(timeout=3)
        except Exception:                              # noqa: BLE001 - closing
            pass
        if sender is not None:
            _stop(sender)
        _stop(server)
    rows = []
    skip = 50                                        # the first two seconds: the head being personalised
    d, p = decode[skip:], presented[skip:]
    if d:
        rows.append(_row(f"live call, loopback through serve: {label} to decoded, p50", float(np.median(d)),
                         "ms"))
        rows.append(_row(f"live call, loopback through serve: {label} to decoded, p95",
                         float(np.percentile(d, 95)), "ms"))
    if p:
        what = f"{label} to pixels ({size}x{size}, {f'{samples}x MSAA' if samples else 'no MSAA'})"
        rows.append(_row(f"live call, loopback through serve: {what}, p50", float(np.median(p)), "ms"))
        rows.append(_row(f"live call, loopback through serve: {what}, p95", float(np.percentile(p, 95)), "ms",
                         target))
    if samples != 4 or source is not None:
        return rows
    seq = read_fap(_speech_path())
    file_kbps = encode_fba(seq).bits / seq.duration / 1000
    own_kbps = _file_bits(u for u, _ in _live_units(seq)) / seq.duration / 1000
    wire = h.payload_bit_rate / 1000
    rows.append(_row("live call: speech.fap by the file encoder (which sees each intra period ahead)", file_kbps,
                     "kbit/s"))
    rows.append(_row("live call: the live-coded stream's own bitstream (its planes as a file: start codes before "
                     "intra planes)", own_kbps, "kbit/s"))
    rows.append(_row("live call: live coding / file encoder (the cost of choosing causally)", own_kbps / file_kbps,
                     "x"))
    rows.append(_row("live call: planes on the wire (byte-aligned access units)", wire, "kbit/s"))
    rows.append(_row("live call: planes on the wire / the stream's own bitstream", wire / own_kbps, "x", "<= 1.10"))
    rows.append(_row("live call: with the 4-byte AU header (server to receiver; WebSocket framing adds 2 bytes)",
                     h.bit_rate / 1000, "kbit/s"))
    rows.append(_row("live call: frames lost", float(h.lost), "", "0"))
    return rows


# ---------------------------------------------------------------------- the room window
ROOM_PEOPLE = (("ann", "person.wrl"), ("bea", "person_partial.json"), ("cal", "astronaut.json"))


def _x_display():
    """A DISPLAY for a window: the user's, or a private Xvfb: ``(display, process)``
    (``(None, None)`` without either)."""
    if os.environ.get("DISPLAY"):
        return os.environ["DISPLAY"], None
    exe = shutil.which("Xvfb")
    if not exe:
        return None, None
    r, w = os.pipe()
    proc = subprocess.Popen([exe, "-displayfd", str(w), "-screen", "0", "1280x1024x24", "-nolisten", "tcp"],
                            pass_fds=(w,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(w)
    with os.fdopen(r) as fh:
        number = fh.readline().strip()
    if not number:
        proc.kill()
        proc.wait()
        return None, None
    return f":{number}", proc


def room_rows(seconds: float = 10.0, warm: float = 4.0, rounds: int = 2) -> list[dict]:
    """:func:`room_rows_here` in a fresh process: Mesa refuses to make a GLX (window)
    context current in a process that has made an EGL (headless) context, as the other
    rows do (BadAccess, and Xlib exits)."""
    code = ("import json, mpeg4face.cli; from mpeg4face.bench_call import room_rows_here; "
            f"print(json.dumps(room_rows_here({float(seconds)!r}, {float(warm)!r}, {int(rounds)!r})))")
    limit = rounds * 2 * (seconds + warm + 10) + 120
    try:
        run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=limit)
    except subprocess.TimeoutExpired:
        return [{"metric": "room window", "median": f"n/a (no result in {limit:.0f} s)", "unit": "", "target": "",
                 "runs": 0}]
    lines = run.stdout.strip().splitlines()
    if run.returncode or not lines:
        why = (run.stderr.strip().splitlines() or ["?"])[-1]
        return [{"metric": "room window", "median": f"n/a (exit status {run.returncode}: {why})", "unit": "",
                 "target": "", "runs": 0}]
    import json

    return json.loads(lines[-1])


def _room_window(make, budget_ms):
    """A room window at its defaults; once more a second later if the display refused
    (seen now and then under Xvfb on a loaded machine)."""
    from .render.context import RenderError

    try:
        return make(budget_ms=budget_ms)
    except RenderError as exc:
        print(f"mpeg4face bench: {exc}; trying again", file=sys.stderr)
        time.sleep(1.0)
        return make(budget_ms=budget_ms)


def room_rows_here(seconds: float = 10.0, warm: float = 4.0, rounds: int = 2) -> list[dict]:
    """The room window at its default size and multisampling (960x720, 4x) under Xvfb,
    in this process with its receiver, as ``room`` runs it, showing three ``send``
    processes through a ``serve``: the sender's frame time to pixels over ``seconds``
    (after ``warm`` seconds: the heads built, the budget settled), the window's budget
    off and on, alternating, ``rounds`` times each."""
    from .decoder.receiver import Receiver
    from .net.client import CallClient, Endpoint

    display, xvfb = _x_display()
    if display is None:
        return [{"metric": "room window", "median": "n/a (no display, no Xvfb)", "unit": "", "target": "", "runs": 0}]
    old_display = os.environ.get("DISPLAY")
    os.environ["DISPLAY"] = display
    server, url = _serve()
    senders = []
    loop = asyncio.new_event_loop()
    threading.Thread(target=loop.run_forever, daemon=True).start()
    receiver = Receiver()
    client = CallClient(Endpoint.parse(f"{url}/room"), on_message=receiver.feed)
    task = asyncio.run_coroutine_threadsafe(client.run(), loop)
    results = {False: [], True: []}                  # budget on? -> per round: latencies, status
    try:
        from .render.room import DEFAULT_BUDGET_MS, RoomWindow

        total = rounds * 2 * (seconds + warm) + 60
        for name, fdp in ROOM_PEOPLE:
            senders.append(subprocess.Popen(
                [sys.executable, "-m", "mpeg4face", "send", f"{url}/room/{name}", "--fdp", os.path.join(SAMPLES, fdp),
                 "--fap", _speech_path(), "--loop", "--exit-after", str(total)],
                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE))
        end = time.monotonic() + 30
        while len(receiver.names()) < len(ROOM_PEOPLE) and time.monotonic() < end:
            time.sleep(0.05)
        receiver.wait_personalised(30)
        for _ in range(rounds):
            for adaptive in (False, True):
                window = _room_window(RoomWindow, DEFAULT_BUDGET_MS if adaptive else None)
                try:
                    window.run(receiver, exit_after=warm)
                    before = {n: len(receiver.latency_samples(n)[1]) for n, _ in ROOM_PEOPLE}
                    status = window.run(receiver, exit_after=seconds)
                    got = []
                    for n, _ in ROOM_PEOPLE:
                        p = receiver.latency_samples(n)[1]
                        got += p[before[n]:] if before[n] <= len(p) else []
                    results[adaptive].append((got, status))
                finally:
                    window.close()
    finally:
        loop.call_soon_threadsafe(client.stop)
        try:
            task.result(timeout=3)
        except Exception:                              # noqa: BLE001 - closing
            pass
        for proc in senders:
            _stop(proc)
        _stop(server)
        receiver.close()
        if old_display is None:
            os.environ.pop("DISPLAY", None)
        else:
            os.environ["DISPLAY"] = old_display
        if xvfb is not None:
            xvfb.terminate()
            xvfb.wait()
    rows = []
    for adaptive in (False, True):
        runs = results[adaptive]
        lat = [x for got, _ in runs for x in got]
        label = (f"room window 960x720, 3 tiles (Xvfb), latency budget on ({DEFAULT_BUDGET_MS:g} ms frames)"
                 if adaptive else "room window 960x720, 3 tiles (Xvfb), latency budget off (4x MSAA throughout)")
        if not lat:
            rows.append({"metric": label, "median": "n/a (nothing shown)", "unit": "", "target": "", "runs": 0})
            continue
        per_run = [float(np.percentile(got, 95)) for got, _ in runs if got]
        rows.append(_row(f"{label}: sender frame time to pixels, p50", float(np.median(lat)), "ms"))
        rows.append(_row(f"{label}: sender frame time to pixels, p95", float(np.median(per_run)), "ms",
                         "<= 60 ms" if adaptive else "", per_run))
        shown = [sum(st["frames_shown"].values()) / max(len(st["frames_shown"]), 1) / st["seconds"] for _, st in runs]
        rows.append(_row(f"{label}: frames shown per tile per second (25 sent)", float(np.median(shown)), "/s", "",
                         shown))
        frame = [st["quality"]["frame_ms_p50"] for _, st in runs if st["quality"]["frame_ms_p50"] is not None]
        if frame:
            rows.append(_row(f"{label}: frame time (views to swap), p50", float(np.median(frame)), "ms", "", frame))
        if adaptive:
            q = runs[-1][1]["quality"]
            rows.append(_row(f"{label}: quality level at the end (0 = 4x MSAA, full resolution; now {q['text']})",
                             float(q["level"]), "", ""))
    return rows


# ---------------------------------------------------------------------- relay load on NATS
def _nats_binary() -> str | None:
    here = os.path.join(os.path.dirname(sys.executable), "nats-server")
    return here if os.path.exists(here) else shutil.which("nats-server")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _live_units(seq):
    from .decoder.stream.live import LiveEncoder

    enc = LiveEncoder(seq.fps)
    return [enc.encode(seq.frame_numbers[i], seq.masks[i], seq.values[i], seq.visemes[i], seq.expressions[i])
            for i in range(len(seq))]


def _file_bits(units) -> int:
    """The bits of access units as a file stream writes them: each plane's own bits (its
    stuffing left out), a plane start code before each intra plane, the stuffing before
    each start code, the object start and end codes."""
    bits = 32                                          # the object start code
    for u in units:
        if u.random_access:
            bits += 8 - bits % 8 + 32                  # stuffing to the byte boundary, a plane start code
        b = np.unpackbits(np.frombuffer(u.payload, np.uint8))
        zeros = np.flatnonzero(b == 0)
        bits += int(zeros[-1]) if len(zeros) else len(b)      # the stuffing is the last 0 and the 1s after it
    return bits + 8 - bits % 8 + 32                    # stuffing and the end code


def _units(frames: int = 500) -> list[bytes]:
    """AU messages (client form) of speech.fap coded live, looped."""
    from .decoder.stream import protocol as proto
    from .decoder.stream.fap_file import read_fap
    from .decoder.stream.live import LiveEncoder

    seq = read_fap(_speech_path())
    enc = LiveEncoder(seq.fps)
    out = []
    for k in range(frames):
        i = k % len(seq)
        au, _ = enc.encode(k, seq.masks[i], seq.values[i], seq.visemes[i], seq.expressions[i])
        out.append(proto.au(k, au.payload, au.random_access))
    return out


async def _room_load(urls: list[str], n: int, seconds: float, units: list[bytes]) -> dict:
    """n participants (spread over ``urls``), each sending 25 fps and receiving everyone
    else; returns deliveries/s and send-to-receive latency."""
    from websockets.asyncio.client import connect

    from .decoder.stream import protocol as proto

    sent_at: dict[tuple[str, int], float] = {}
    lat: list[float] = []
    delivered = [0]
    start = time.time() + 1.0
    conns = []
    for k in range(n):
        name = f"p{k}"
        ws = await connect(f"{urls[k % len(urls)]}/load/{name}", compression=None, max_size=None)
        await ws.send(proto.hello(None, receive=True, send=True, key=name))
        await ws.recv()
        m = proto.SessionMeta(name, 25.0, 1, 25, start, name)
        await ws.send(proto.header(m))
        conns.append((name, ws))

    async def reader(ws):
        slots = {}
        try:
            async for data in ws:
                kind = data[0]
                if kind == proto.JOINED:
                    msg = proto.parse_server(data)
                    slots[msg.slot] = msg.meta.name
                elif kind in (proto.RELAYED_AU, proto.RELAYED_AU_RAP):
                    name = slots.get(data[1])
                    frame = (data[2] << 8) | data[3]
                    t = sent_at.get((name, frame))
                    if t is not None and time.monotonic() >= measure_from:
                        lat.append(time.monotonic() - t)
                        delivered[0] += 1
        except Exception:                              # noqa: BLE001 - closed at the end
            pass

    async def writer(name, ws, phase):
        await asyncio.sleep(max(0.0, start - time.time()) + phase)
        t0 = time.monotonic()
        k = 0
        while time.monotonic() - t0 < seconds + 1.0:
            msg = units[k % len(units)]
            frame = k & 0xFFFF
            msg = msg[:1] + frame.to_bytes(2, "big") + msg[3:]
            sent_at[(name, frame)] = time.monotonic()
            await ws.send(msg)
            k += 1
            await asyncio.sleep(max(0.0, t0 + k / 25.0 - time.monotonic()))

    measure_from = time.monotonic() + max(0.0, start - time.time()) + 1.0     # a second after the first frame
    readers = [asyncio.ensure_future(reader(ws)) for _, ws in conns]
    writers = [asyncio.ensure_future(writer(name, ws, k / (25.0 * n))) for k, (name, ws) in enumerate(conns)]
    await asyncio.gather(*writers)
    await asyncio.sleep(0.3)
    for _, ws in conns:
        await ws.close()
    for r in readers:
        r.cancel()
    a = np.array(lat) * 1000 if lat else np.array([np.nan])
    return {"deliveries_per_s": delivered[0] / seconds, "wanted": n * (n - 1) * 25.0,
            "p50": float(np.nanmedian(a)), "p95": float(np.nanpercentile(a, 95))}


def relay_rows(sizes=(4, 8, 10, 12), seconds: float = 5.0, processes=(1, 2)) -> list[dict]:
    exe = _nats_binary()
    if not exe:
        return [{"metric": "relay on NATS", "median": "n/a (no nats-server)", "unit": "", "target": "", "runs": 0}]
    port = _free_port()
    folder = tempfile.mkdtemp(prefix="mpeg4face-nats-")
    nats = subprocess.Popen([exe, "-js", "-a", "127.0.0.1", "-p", str(port), "-sd", folder],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"nats://127.0.0.1:{port}"
    rows = []
    units = _units()
    try:
        time.sleep(0.5)
        for count in processes:
            servers = [_serve("--nats", url) for _ in range(count)]
            try:
                largest = 0
                for n in sizes:
                    r = asyncio.run(_room_load([s[1] for s in servers], n, seconds, units))
                    ok = r["p95"] <= 10.0 and r["deliveries_per_s"] >= 0.95 * r["wanted"]
                    largest = n if ok else largest
                    label = f"relay on NATS, {count} serve process{'es' if count > 1 else ''}, room of {n}"
                    rows.append(_row(f"{label}: deliveries/s (wanted {r['wanted']:,.0f})", r["deliveries_per_s"],
                                     "/s"))
                    rows.append(_row(f"{label}: send to receive p50", r["p50"], "ms"))
                    rows.append(_row(f"{label}: send to receive p95", r["p95"], "ms", "<= 10 ms"))
                    time.sleep(2.5)                    # the room's senders time out before the next size
                rows.append(_row(f"relay on NATS, {count} serve process{'es' if count > 1 else ''}: "
                                 "largest room with p95 <= 10 ms and every delivery", float(largest), "people",
                                 ">= 10" if count == 1 else ""))
            finally:
                for proc, _ in servers:
                    _stop(proc)
    finally:
        nats.kill()
        nats.wait()
        shutil.rmtree(folder, ignore_errors=True)
    return rows


# ---------------------------------------------------------------------- receiver memory
def _rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def soak_rows(minutes: float = 30.0) -> list[dict]:
    """An accelerated call: three participants' planes fed straight into a Receiver
    (no sockets), views and health read once a simulated second."""
    from .decoder.receiver import Receiver
    from .decoder.stream import protocol as proto

    units = _units(2000)
    frames = int(minutes * 60 * 25)
    clock = [1.8e9]
    rx = Receiver(clock=lambda: clock[0], personalise=False)
    for slot, name in enumerate(("ann", "bea", "cal")):
        rx.feed(proto.joined(slot, proto.SessionMeta(name, 25.0, 1, 25, clock[0], name), b""))
    marks = {}
    t0 = time.perf_counter()
    for k in range(frames):
        clock[0] += 0.04
        u = units[k % len(units)]
        u = u[:1] + (k & 0xFFFF).to_bytes(2, "big") + u[3:]
        for slot in range(3):
            rx.feed(proto.relayed_au(slot, u))
        if k % 25 == 0:
            rx.views()
            rx.health()
        if k == frames // 15:                          # two minutes into a 30-minute call
            marks["warm"] = _rss_mb()
    marks["end"] = _rss_mb()
    seconds = time.perf_counter() - t0
    rx.close()
    early = f"{minutes / 15:g} min"
    return [_row(f"receiver memory, {minutes:g}-minute call of 3 (accelerated, {seconds:.0f} s): after {early}",
                 marks["warm"], "MB"),
            _row("receiver memory: at the end", marks["end"], "MB"),
            _row(f"receiver memory: end / after {early}", marks["end"] / marks["warm"], "x", "<= 1.05")]


def call_rows(quick: bool = False) -> list[dict]:
    """Every live-call row; ``quick``: short runs that only show the rows work (tests;
    the hostile peers' rows run in tests/test_hostile_peers.py instead)."""
    if quick:
        return latency_rows(4.0) + room_rows(1.5, 1.5, rounds=1) + relay_rows((4,), 3.0, processes=(1,)) + \
            soak_rows(1.0)
    rows = latency_rows(10.0)
    rows += latency_rows(10.0, samples=0)
    rows += room_rows(10.0)
    rows += relay_rows((4, 10, 16, 20, 24))
    rows += soak_rows(30.0)
    from .bench_peers import peer_rows      # hostile peers: gaps and memory per participant

    rows += peer_rows()
    return rows

