"""Benchmark rows of the glTF export, the ARKit conversion and the browser viewer (issue 18)."""
from __future__ import annotations

import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def gltf_rows(repeat: int = 3) -> list[dict]:
    from .benchrows import median_time, row
    from .decoder.face.rig import generic_rig
    from .decoder.stream.fap_file import read_fap
    from .decoder.stream.high_level import resolve_sequence
    from .encoder.arkit import read_arkit_csv
    from .gltf_export import build_gltf, gltf_bytes

    rig = generic_rig()
    speech = os.path.join(ROOT, "samples", "speech.fap")
    values = resolve_sequence(read_fap(speech)) if os.path.exists(speech) else None
    out = {}

    def export():
        out["bytes"] = gltf_bytes(build_gltf(rig.head, rig, values, 25.0))

    med, s = median_time(export, max(1, min(repeat, 3)))
    n = 0 if values is None else len(values)
    rows = [row(f"glTF export of the generic head with a {n}-frame animation (speech.fap)", med, "s", "", s),
            row("glTF export: .glb size", len(out["bytes"]) / 1e6, "MB", "", None)]
    sample = os.path.join(ROOT, "samples", "arkit_sample.csv")
    if os.path.exists(sample):
        med, s = median_time(lambda: read_arkit_csv(sample), repeat)
        rows.append(row("convert --from arkit: the 180-frame Live Link Face sample", med * 1e3, "ms", "",
                        [x * 1e3 for x in s]))
    return rows


def viewer_rows(seconds: float = 6.0) -> list[dict]:
    """The browser viewer in headless Chromium (SwiftShader WebGL), one participant
    sending speech.fap live at 25 frames/s through a room server in this process: the
    page's frame rate (at the display's 60 Hz) and a frame's cost, without and with
    multisampling, the time from opening the page to the head shown, and the bytes a
    decoded frame takes on the wire."""
    import asyncio
    import statistics
    import threading
    import time

    from .benchrows import row
    from .browser import HeadlessBrowser, find_chromium

    if find_chromium() is None:
        return [row("browser viewer: not measured (no Chromium; apt install chromium)", float("nan"), "", "", None)]
    from .decoder.stream import protocol as proto
    from .decoder.stream.fap_file import read_fap
    from .decoder.stream.live import LiveEncoder
    from .gltf_export import head_glb
    from .net.client import CallClient, Endpoint, send_stream
    from .net.server import RoomServer

    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, daemon=True)
    thread.start()

    def run(coro, timeout=60):
        return asyncio.run_coroutine_threadsafe(coro, loop).result(timeout)

    async def start():
        srv = RoomServer(export=head_glb)
        port = await srv.start("127.0.0.1", 0)
        seq = read_fap(os.path.join(ROOT, "samples", "speech.fap"))
        enc = LiveEncoder(seq.fps)
        meta = proto.SessionMeta("bench", enc.fps, 1, enc.intra_every, time.time() + 0.2, "bench")
        client = CallClient(Endpoint.parse(f"ws://127.0.0.1:{port}/bench/bench"), send=True, receive=False,
                            header=proto.header(meta, b""))
        task = asyncio.ensure_future(client.run())
        await asyncio.wait_for(client.connected.wait(), 10)
        sending = asyncio.ensure_future(send_stream(client, meta, seq, encoder=enc, loop=True))
        return srv, port, client, task, sending

    srv, port, client, task, sending = run(start())
    rows = [_tap_row()]
    try:
        for aa in ("", "1"):
            with HeadlessBrowser((512, 512)) as b:
                t0 = time.perf_counter()
                b.open(f"http://127.0.0.1:{port}/bench?hud=0" + (f"&aa={aa}" if aa else ""))
                b.wait_for("window.mpeg4face && window.mpeg4face.faces().some(f => f.loaded && f.frame !== null)",
                           60, every=0.02)
                shown = time.perf_counter() - t0
                time.sleep(2.0)                           # past the first second's compilation
                rates = []
                for _ in range(int(seconds)):
                    time.sleep(1.0)
                    rates.append(float(b.evaluate("window.mpeg4face.stats.fps")))
                st = b.evaluate("window.mpeg4face.stats")
                drawn = [float(b.evaluate("window.mpeg4face.timeFrames(10)")) for _ in range(3)]
            what = "no multisampling (the default with software WebGL)" if not aa else "4x multisampling (aa=1)"
            rows.append(row(f"browser viewer: frames/s in headless Chromium (SwiftShader WebGL), one head, 512x512, "
                            f"{what}, a live 25 fps stream", statistics.median(rates), "frames/s",
                            ">= 30" if not aa else "", rates))
            rows.append(row(f"browser viewer: one frame drawn and read back, {what}", statistics.median(drawn), "ms",
                            "", drawn))
            if not aa:
                rows.append(row("browser viewer: page opened to the head shown (glTF built, sent, loaded)", shown,
                                "s", "", None))
                rows.append(row("browser viewer: bytes per decoded frame on the page's WebSocket",
                                st["bytes"] / max(1, st["frames"]), "B", "", None))
    finally:
        async def stop():
            sending.cancel()
            await client.aclose(task)
            await srv.close()
        run(stop())
        loop.call_soon_threadsafe(loop.stop)
        thread.join(10)
    return rows


def _tap_row() -> dict:
    """What the server spends per access unit of a watched room: decoding it (the
    Receiver: FBA plane, high-level decoder), clamping and packing the page's frame."""
    import time

    import numpy as np

    from .benchrows import row
    from .decoder.receiver import Receiver
    from .decoder.stream import protocol as proto
    from .decoder.stream.fap_file import read_fap
    from .decoder.stream.live import LiveEncoder
    from .net.watch import pack_frame

    seq = read_fap(os.path.join(ROOT, "samples", "speech.fap"))
    enc = LiveEncoder(seq.fps)
    meta = proto.SessionMeta("a", enc.fps, 1, enc.intra_every, time.time(), "s")
    messages = []
    for i in range(len(seq)):
        au = enc.encode(seq.frame_numbers[i], seq.masks[i], seq.values[i], seq.visemes[i], seq.expressions[i])[0]
        messages.append(proto.relayed_au(0, proto.au(au.frame, au.payload, au.random_access)))
    times = []
    for _ in range(3):
        rx = Receiver(personalise=False)
        rx.feed(proto.joined(0, meta, b""))
        _, rig, _ = rx.head_of("a")
        t0 = time.perf_counter()
        for m in messages:
            rx.feed(m)
            frames = rx.take("a")
            if frames:
                pack_frame(0, frames[-1][0], rig.clamp(np.asarray(frames[-1][2][:68], float)))
        times.append((time.perf_counter() - t0) / len(messages) * 1e3)
        rx.close()
    return row("browser viewer: the server's work per access unit of a watched room (decode, clamp, pack)",
               sorted(times)[1], "ms", "", times)
