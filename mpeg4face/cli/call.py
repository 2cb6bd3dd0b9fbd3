"""Live calls: ``serve`` (the room server), ``send`` (publish a face and its FAP stream),
``receive`` (show, record or measure a room) and ``room`` (the teleconference window).
``docs/protocol.md`` describes the protocol; the README shows a call on one machine
and across a LAN."""
from __future__ import annotations

import asyncio
import concurrent.futures
import json
import math
import os
import secrets
import threading
import time

from .common import EXIT_OK, add_size, tell

DEFAULT_LISTEN = "127.0.0.1:8765"
#: seconds between two status lines of `send`
SEND_STATUS_EVERY = 5.0
#: the environment variable `serve` takes the NATS URL from without --nats (keeps a
#: password out of the process list)
NATS_URL_VARIABLE = "MPEG4FACE_NATS"


def add_commands(sub) -> None:
    p = sub.add_parser("serve", help="run a room server for live calls (WebSocket; rooms in memory or on NATS)",
                       description="Relay FDP + FBA streams between the participants of rooms. By default one "
                       "process keeps the rooms in memory; with --nats, any number of serve processes share "
                       "them through a NATS server with JetStream, so a participant may join any of them and a "
                       "process may be restarted without dropping the call. Run NATS bound to 127.0.0.1 or a private "
                       "network, with authorization (nats-server -js -a 127.0.0.1 -c nats.conf; docs/protocol.md, "
                       "'Running NATS' and 'Trust model').")
    p.add_argument("--listen", default=DEFAULT_LISTEN, metavar="HOST:PORT",
                   help=f"address to listen on (default {DEFAULT_LISTEN}: this machine only; 0.0.0.0:PORT for "
                   "the LAN; port 0 picks a free one, printed on standard output)")
    p.add_argument("--nats", metavar="URL", help="share the rooms through this NATS server: nats://HOST:4222, "
                   "with credentials nats://USER:PASSWORD@HOST:4222 or nats://TOKEN@HOST:4222, tls://HOST:4222 for "
                   "TLS; several servers of one cluster comma-separated (credentials never appear in messages; default: "
                   f"${NATS_URL_VARIABLE} if set, which keeps a password out of the process list)")
    p.add_argument("--nats-nkey", metavar="SEED_FILE", help="authenticate to NATS with this NKey user seed (SU...)")
    p.add_argument("--nats-creds", metavar="FILE.creds", help="authenticate to NATS with this .creds file (a user "
                   "JWT and its seed)")
    p.add_argument("--nats-ca", metavar="CA.pem", help="TLS to NATS, trusting this certificate authority")
    p.add_argument("--nats-cert", metavar="CERT.pem", help="TLS to NATS with this client certificate")
    p.add_argument("--nats-key", metavar="KEY.pem", help="... and its private key (default: in --nats-cert)")
    p.add_argument("--token", metavar="SECRET", help="joining and sending need this token (default: "
                   "$MPEG4FACE_TOKEN if set)")
    p.add_argument("--cert", metavar="CERT.pem", help="serve wss:// with this certificate chain")
    p.add_argument("--key", metavar="KEY.pem", help="... and this private key (default: in --cert)")
    p.add_argument("--exit-after", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--stats", metavar="STATS.json", help="write the server's counters here when it stops")
    p.add_argument("--max-image-pixels", type=int, metavar="N",
                   help="the pixel budget of any image in a participant's FDP, checked from the image's header "
                   "before it is decoded (default 4194304: 2048x2048)")
    p.add_argument("--no-viewer", action="store_true",
                   help="do not serve the browser viewer (by default http://HOST:PORT/ROOM is a page that shows "
                   "the room's participants as glTF heads, animated live; the token, if any, goes after #token=)")
    p.set_defaults(func=cmd_serve)

    p = sub.add_parser("send", help="join a room and send a face (FDP) and a FAP stream, paced in real time",
                       description="Connect to ws://HOST:PORT/ROOM/NAME, send the session header (the FDP, "
                       "compressed, once) and then one access unit per frame at the stream's frame rate. "
                       "A .fap stream or a spoken text is coded live; an .fba stream is sent plane by plane "
                       "as it is. Reconnects by itself (to --fallback servers first).")
    p.add_argument("url", metavar="ws://HOST:PORT/ROOM/NAME")
    _add_source(p, required=True)
    p.add_argument("--wav-out", metavar="W.wav", help="with --say: also write the speech audio")
    p.add_argument("--loop", action="store_true", help="send the stream again and again")
    p.add_argument("--as-fast-as-possible", dest="fast", action="store_true",
                   help="do not pace the frames (tests)")
    p.add_argument("--quant", type=int, default=1, metavar="Q", help="fap_quant 1..31 for live coding (default 1)")
    p.add_argument("--max-error", type=float, metavar="E",
                   help="instead of --quant: rate-distortion control within E %% of the head's height (0.1 is a "
                   "good choice): a .fap or spoken source is coded as encode --max-error codes it, a tracked "
                   "camera live with a 2-frame look-ahead")
    p.add_argument("--intra-every", type=int, metavar="N", help="planes between intra planes (default: one "
                   "second)")
    p.add_argument("--start-delay", type=float, default=0.2, metavar="S",
                   help="seconds between connecting and frame 0 (default 0.2)")
    p.add_argument("--exit-after", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--quiet", action="store_true", help="print nothing but warnings and errors (by default: the "
                   f"room, the name and the server once connected, then a status line every {SEND_STATUS_EVERY:g} s "
                   "and a summary at the end, all on standard error)")
    _add_connection(p)
    p.set_defaults(func=cmd_send)

    p = sub.add_parser("receive", help="join a room and show, record or measure the faces it receives",
                       description="Connect to ws://HOST:PORT/ROOM and decode every participant's stream as it "
                       "arrives. --window shows the room; --video renders one participant to MP4; --record "
                       "writes one participant's decoded FAP stream; --stats writes health and latency.")
    p.add_argument("url", metavar="ws://HOST:PORT/ROOM")
    p.add_argument("--from", dest="source", metavar="NAME", help="the participant to --record or --video "
                   "(default: the first to appear)")
    out = p.add_mutually_exclusive_group()
    out.add_argument("--window", action="store_true", help="show the room in a window")
    out.add_argument("--video", metavar="OUT.mp4", help="render the participant's frames into an MP4")
    out.add_argument("--record", metavar="OUT.fap", help="write the participant's decoded FAP stream")
    p.add_argument("--exit-after", type=float, metavar="S", help="stop after S seconds (default: when the "
                   "participant of --record/--video leaves)")
    p.add_argument("--stats", metavar="STATS.json", help="write per-participant health and latency here")
    p.add_argument("--delay", type=float, default=0.0, metavar="MS",
                   help="jitter buffer: show frames this many milliseconds after they were sent (default 0)")
    p.add_argument("--screenshot", metavar="PNG", help="with --window: save the last picture")
    _add_samples(p)
    add_size(p, "640x480")
    _add_connection(p)
    p.set_defaults(func=cmd_receive)

    p = sub.add_parser("room", help="the teleconference window: join a room, see everyone, send your face",
                       description="Join ws://HOST:PORT/ROOM as NAME: every other participant's head in a tile "
                       "(up to 9) with a name label, a talking indicator, the stream's bit rate, latency and "
                       "drops, and 'connection lost' when its data stops. Sends your FDP and --say/--fap "
                       "stream; without one, a neutral face with idle blinks and glances.")
    p.add_argument("url", metavar="ws://HOST:PORT/ROOM")
    p.add_argument("--name", required=True, help="your name in the room")
    _add_source(p, required=False)
    p.add_argument("--loop", action="store_true", help="send the stream again and again")
    p.add_argument("--exit-after", type=float, metavar="S", help="close after S seconds")
    p.add_argument("--screenshot", metavar="PNG", help="save the last picture of the window")
    p.add_argument("--status", metavar="STATUS.json", help="write what the window showed")
    p.add_argument("--stats", metavar="STATS.json", help="write per-participant health and latency here")
    _add_samples(p)
    add_size(p, "960x720")
    _add_connection(p)
    p.set_defaults(func=cmd_room)


def _add_source(p, required: bool) -> None:
    p.add_argument("--fdp", metavar="FILE", help="your face: an FDP file (sent once, with its texture and "
                   "calibration mesh)")
    src = p.add_mutually_exclusive_group(required=required)
    src.add_argument("--fap", metavar="FILE.fap", help="a FAP stream to send (coded live)")
    src.add_argument("--fba", metavar="FILE.fba", help="an FBA stream to send plane by plane")
    src.add_argument("--say", metavar="TEXT", help="speak TEXT (eSpeak NG) and send the lip-synchronised stream")
    if required:                                  # send only: a camera (or a video standing in for one)
        src.add_argument("--track", metavar="VIDEO", help="track the face in VIDEO, paced as a live camera, and "
                         "send it: the FDP from its first second (neutral, looking into the camera), then FAPs "
                         "(needs the track extra)")
        src.add_argument("--camera", type=int, metavar="N", help="the same from camera N (OpenCV capture)")
        src.add_argument("--vmc-listen", metavar="HOST:PORT", help="receive ARKit blendshapes live over the VMC "
                         "protocol (OSC over UDP: /VMC/Ext/Blend/Val and /VMC/Ext/Blend/Apply, as face-capture "
                         "apps send them, e.g. 127.0.0.1:39539) and send them as FAPs (docs/arkit.md)")
        p.add_argument("--vmc-fps", type=float, default=30.0, metavar="FPS",
                       help="with --vmc-listen: frames a second sent (the latest applied face each time; "
                       "default 30)")


def _add_samples(p) -> None:
    p.add_argument("--samples", type=int, default=4, choices=(0, 2, 4, 8),
                   help="multisampling samples per pixel (default 4; 0 draws a tile in about two thirds of the time "
                   "on a software renderer, for the lowest latency)")


def _add_connection(p) -> None:
    p.add_argument("--token", metavar="T", help="the room server's token (default: $MPEG4FACE_TOKEN if set)")
    p.add_argument("--fallback", action="append", default=[], metavar="ws://HOST:PORT",
                   help="another server of the same NATS cluster to use when the first is away (repeatable)")
    p.add_argument("--cafile", metavar="CA.pem", help="for wss://: trust this certificate (self-signed servers)")
    p.add_argument("--connect-timeout", type=float, default=10.0, metavar="S",
                   help="give up if no server answers within S seconds (default 10)")


# ---------------------------------------------------------------------- helpers
def _token(args) -> str | None:
    return args.token if args.token is not None else os.environ.get("MPEG4FACE_TOKEN")


def _client_ssl(args):
    if not getattr(args, "cafile", None):
        return None
    import ssl

    from ..decoder.errors import InputError

    try:
        return ssl.create_default_context(cafile=args.cafile)
    except (OSError, ssl.SSLError) as exc:
        raise InputError(f"cannot use {args.cafile} as a certificate authority ({exc})", "--cafile") from None


def _parse_listen(text: str) -> tuple[str, int]:
    from ..decoder.errors import InputError

    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise InputError(f"{text!r} is not HOST:PORT", "--listen")
    try:
        number = int(port)
    except ValueError:
        raise InputError(f"port {port!r} is not a number", "--listen") from None
    if not 0 <= number <= 65535:
        raise InputError(f"port {number} is out of range 0..65535", "--listen")
    return host.strip("[]"), number


def _check_positive(value, option: str, hi: float = 1e7) -> None:
    from ..decoder.errors import InputError

    if value is not None and not (0 < value <= hi):
        raise InputError(f"{value:g} must be above 0 and at most {hi:g}", option)


def _load_source(args, need: bool):
    """(sequence or None, fba bytes or None, source name) of --fap/--fba/--say."""
    from ..decoder.errors import InputError
    from ..decoder.limits import MAX_FAP_FILE_BYTES, MAX_FBA_FILE_BYTES
    from ..decoder.reading import read_input_file
    from ..decoder.stream.bitstream import is_fba
    from ..decoder.stream.fap_file import parse_fap_bytes

    if getattr(args, "fba", None):
        data = read_input_file(args.fba, ".fba file", MAX_FBA_FILE_BYTES)
        if not is_fba(data):
            raise InputError("not an FBA stream (no fba_object_start_code)", args.fba)
        return None, data, args.fba
    if getattr(args, "fap", None):
        data = read_input_file(args.fap, "FAP stream", max(MAX_FAP_FILE_BYTES, MAX_FBA_FILE_BYTES))
        if is_fba(data):                         # an FBA stream goes out plane by plane, as it is
            return None, data, args.fap
        seq = parse_fap_bytes(data, args.fap)    # read once: the same bytes
        for w in seq.warnings:
            tell(f"mpeg4face: warning: {args.fap}: {w}")
        if not len(seq):
            raise InputError("the FAP stream has no frames", args.fap)
        return seq, None, args.fap
    if getattr(args, "say", None):
        from ..encoder.espeak import synthesize
        from ..encoder.lipsync import lipsync_sequence

        speech = synthesize(args.say)
        seq, _ = lipsync_sequence(speech.phonemes, speech.duration, 25.0)
        if getattr(args, "wav_out", None):
            from ..audio import write_wav

            write_wav(args.wav_out, speech.samples, speech.rate)
        return seq, None, "say"
    if need:
        raise InputError("give --fap, --fba or --say", "send")
    return None, None, ""


def _idle_sequence(seconds: float = 20.0, fps: float = 25.0):
    """A neutral face with idle life (blinks, glances): what a participant without a
    stream sends."""
    import numpy as np

    from ..decoder.face.idle import apply_idle
    from ..decoder.stream.fap_file import FapSequence

    n = int(seconds * fps)
    seq = FapSequence.empty(fps, "idle", n)
    values, _ = apply_idle(np.zeros((n, 68), np.float32), fps)
    seq.values[:] = np.round(values).astype(np.int32)
    moving = np.any(seq.values != 0, axis=0)
    seq.masks[:, 2:] = moving[2:]
    return seq


def _fdp_blob(args) -> bytes:
    if not getattr(args, "fdp", None):
        return b""
    from ..decoder.fdp.definition import read_fdp
    from ..decoder.fdp.wire import pack_fdp

    fdp = read_fdp(args.fdp)
    for w in fdp.warnings:
        tell(f"mpeg4face: warning: {args.fdp}: {w}")
    return pack_fdp(fdp)


class NetThread:
    """An asyncio loop in a daemon thread (the main thread keeps the window)."""

    def __init__(self):
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, name="mpeg4face-net", daemon=True)
        self.thread.start()

    def submit(self, coro):
        return asyncio.run_coroutine_threadsafe(coro, self.loop)

    def close(self, client=None, task=None) -> None:
        """Close ``client`` (waiting for its ``task``), then stop the loop."""
        if client is not None:
            try:
                self.submit(client.aclose(task)).result(timeout=5)
            except Exception:                        # noqa: BLE001 - closing anyway
                pass
        pending = asyncio.run_coroutine_threadsafe(_cancel_all(), self.loop)
        try:
            pending.result(timeout=3)
        except Exception:                            # noqa: BLE001
            pass
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(timeout=3)
        if not self.thread.is_alive():
            self.loop.close()


async def _cancel_all() -> None:
    me = asyncio.current_task()
    tasks = [t for t in asyncio.all_tasks() if t is not me]
    for t in tasks:
        t.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)


async def _connected(client, task, timeout: float) -> None:
    """Wait until ``client`` is connected (or its run task failed)."""
    from ..decoder.errors import InputError

    waiter = asyncio.ensure_future(client.connected.wait())
    done, _ = await asyncio.wait({waiter, task}, timeout=timeout, return_when=asyncio.FIRST_COMPLETED)
    if task in done:
        waiter.cancel()
        task.result()                      # raises the CallError
        raise InputError("the connection ended before it was established", client.endpoint.url())
    if waiter not in done:
        waiter.cancel()
        raise InputError(f"no room server answered within {timeout:g} s", client.endpoint.url())


class _SendStatus:
    """What `send` tells on stderr (nothing with --quiet): the room, the name and the
    server's welcome once connected, then every SEND_STATUS_EVERY seconds the frames
    sent, the bit rate since the last line and the reconnections."""

    def __init__(self, client, quiet: bool):
        self.client, self.quiet = client, quiet
        self.task: asyncio.Task | None = None

    def connected(self) -> None:
        if self.quiet:
            return
        c = self.client
        w = c.welcome or {}
        limits = w.get("limits") if isinstance(w.get("limits"), dict) else {}
        rate = limits.get("messages_per_second")
        tell(f"mpeg4face send: connected to {c.endpoint.base}: room {w.get('room', c.endpoint.room)}, name "
             f"{w.get('name', c.endpoint.name)}, server {w.get('server', '?')} (protocol {w.get('version', '?')}"
             + (f"; at most {rate} messages/s" if rate is not None else "") + ")")
        self.task = asyncio.ensure_future(self._every())

    async def _every(self) -> None:
        st = self.client.stats
        frames, size, t = st.sent_frames, st.sent_frame_bytes, time.monotonic()
        while True:
            await asyncio.sleep(SEND_STATUS_EVERY)
            now = time.monotonic()
            kbit = (st.sent_frame_bytes - size) * 8 / max(now - t, 1e-9) / 1000
            state = "" if self.client.connected.is_set() else "; not connected, reconnecting"
            tell(f"mpeg4face send: {st.sent_frames} frames sent ({st.sent_frames - frames} in the last "
                 f"{now - t:.0f} s), {kbit:.2f} kbit/s, {max(0, st.connects - 1)} reconnection(s), "
                 f"{st.dropped_while_away} frame(s) dropped while away{state}")
            frames, size, t = st.sent_frames, st.sent_frame_bytes, now

    def summary(self, text: str) -> None:
        if not self.quiet:
            tell(text)

    def close(self) -> None:
        if self.task is not None:
            self.task.cancel()


def _write_stats(path: str | None, receiver, extra: dict | None = None) -> None:
    if not path:
        return
    from ..decoder.atomic import atomic_output

    doc = {"participants": {}, **(extra or {})}
    for name, h in receiver.health().items():
        entry = h.to_json()
        decode, presented = receiver.latency_samples(name)
        if decode:
            import numpy as np

            entry["latency_all_p50_ms"] = float(np.percentile(decode, 50))
            entry["latency_all_p95_ms"] = float(np.percentile(decode, 95))
        if presented:
            import numpy as np

            entry["presented_all_p50_ms"] = float(np.percentile(presented, 50))
            entry["presented_all_p95_ms"] = float(np.percentile(presented, 95))
        doc["participants"][name] = entry
    doc["rejected_messages"] = receiver.rejected
    doc["errors"] = list(receiver.errors)
    with atomic_output(path, "w") as fh:
        json.dump(doc, fh, indent=1)


# ---------------------------------------------------------------------- serve
#: seconds stopping may take (closing the connections, draining NATS) before exiting anyway
SERVE_STOP_BUDGET = 1.5


def _nats_options(args):
    """The NATS connection options of ``serve``, every file read once (exit 2 naming a
    bad one)."""
    from ..decoder.errors import InputError
    from ..net.bus import NatsOptions

    files = {"nkey_seed": args.nats_nkey, "creds": args.nats_creds, "ca": args.nats_ca, "cert": args.nats_cert,
             "key": args.nats_key}
    url = args.nats if args.nats is not None else os.environ.get(NATS_URL_VARIABLE) or None
    if not url:
        given = [f"--nats-{k}" for k, v in (("nkey", args.nats_nkey), ("creds", args.nats_creds),
                                            ("ca", args.nats_ca), ("cert", args.nats_cert),
                                            ("key", args.nats_key)) if v]
        if given:
            raise InputError(f"{', '.join(given)} go(es) with --nats URL (or ${NATS_URL_VARIABLE})", "serve")
        return None
    options = NatsOptions.parse(url, **files)
    for w in options.check():
        tell(f"mpeg4face serve: warning: {w}")
    return options


def _log_to_stderr(prefix: str) -> None:
    """The library's warnings (``mpeg4face.*`` loggers) as one line each on stderr."""
    import logging
    import sys

    from ..decoder.errors import printable

    class OneLine(logging.Formatter):
        def format(self, record):
            return prefix + printable(record.getMessage(), 2000)

    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(OneLine())
    root = logging.getLogger("mpeg4face")
    root.handlers[:] = [handler]
    root.setLevel(logging.WARNING)
    root.propagate = False


def cmd_serve(args) -> int:
    from ..decoder.errors import InputError
    from ..net.bus import BusError, LocalBus, NatsBus
    from ..net.server import RoomServer

    from ..decoder.limits import MAX_IMAGE_SIDE, MAX_WIRE_IMAGE_PIXELS

    host, port = _parse_listen(args.listen)
    _check_positive(args.exit_after, "--exit-after")
    pixels = MAX_WIRE_IMAGE_PIXELS if args.max_image_pixels is None else args.max_image_pixels
    if not 64 <= pixels <= MAX_IMAGE_SIDE ** 2:
        raise InputError(f"must be 64 to {MAX_IMAGE_SIDE ** 2:,} pixels, not {pixels:,}", "--max-image-pixels")
    ssl_ctx = None
    if args.cert:
        import ssl

        ssl_ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
        try:
            ssl_ctx.load_cert_chain(args.cert, args.key)
        except (OSError, ssl.SSLError) as exc:
            raise InputError(f"cannot use the certificate ({exc})", "--cert") from None
    elif args.key:
        raise InputError("--key needs --cert", "serve")
    nats = _nats_options(args)
    token = _token(args)
    if host not in ("127.0.0.1", "localhost", "::1") and not token:
        tell(f"mpeg4face serve: warning: listening on {host} without --token: anyone who can reach it may join")
    bus = NatsBus(nats) if nats is not None else LocalBus()
    _log_to_stderr("mpeg4face serve: ")

    async def main() -> int:
        import signal

        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        loop.set_exception_handler(_one_line_loop_errors)
        for sig in (signal.SIGINT, signal.SIGTERM):  # from the start: a stop while NATS is still tried
            try:
                loop.add_signal_handler(sig, stop.set)
            except (NotImplementedError, RuntimeError):
                pass
        export = None
        if not args.no_viewer:
            from ..gltf_export import head_glb as export
        server = RoomServer(bus, token, export=export, max_image_pixels=pixels)
        deadline = loop.time() + args.exit_after if args.exit_after else None
        starting = asyncio.ensure_future(server.start(host, port, ssl_ctx))
        stopping = asyncio.ensure_future(stop.wait())
        await asyncio.wait({starting, stopping}, timeout=args.exit_after, return_when=asyncio.FIRST_COMPLETED)
        if not starting.done():                      # stopped (or out of time) while NATS was being tried
            starting.cancel()
            stopping.cancel()
            await asyncio.gather(starting, stopping, return_exceptions=True)
            await _bounded(server.close(), SERVE_STOP_BUDGET)
            tell("mpeg4face serve: stopped before NATS answered")
            _write_serve_stats(args.stats, server.summary())
            return EXIT_OK
        try:
            actual = starting.result()
        except OSError as exc:
            stopping.cancel()
            await _bounded(server.close(), SERVE_STOP_BUDGET)
            raise InputError(f"cannot listen on {host}:{port} ({exc.strerror or exc})", "--listen") from None
        except BusError:
            stopping.cancel()
            await _bounded(server.close(), SERVE_STOP_BUDGET)
            raise
        except Exception as exc:                     # noqa: BLE001 - NATS unusable
            stopping.cancel()
            await _bounded(server.close(), SERVE_STOP_BUDGET)
            if nats is None:
                raise
            why = nats.redact(f"{type(exc).__name__}: {exc}")
            raise InputError(f"cannot use NATS at {bus.url} ({why}); is nats-server running with JetStream "
                             "(nats-server -js -a 127.0.0.1 -c nats.conf)?", "--nats") from None
        scheme = "wss" if ssl_ctx else "ws"
        print(f"{scheme}://{host}:{actual}", flush=True)
        tell(f"mpeg4face serve: listening on {scheme}://{host}:{actual} (server {server.id}; rooms "
             + (f"shared on NATS {bus.url})" if nats is not None else "in memory)"))
        if server.viewer is not None:
            web = "https" if ssl_ctx else "http"
            tell(f"mpeg4face serve: the browser viewer of room ROOM is {web}://{host}:{actual}/ROOM"
                 + ("#token=..." if token else ""))
        try:
            await asyncio.wait_for(stopping, None if deadline is None else max(0.0, deadline - loop.time()))
        except asyncio.TimeoutError:
            pass
        summary = server.summary()
        await _bounded(server.close(), SERVE_STOP_BUDGET)
        _write_serve_stats(args.stats, summary)
        return EXIT_OK

    return asyncio.run(main())


def _write_serve_stats(path: str | None, summary: dict) -> None:
    if path:
        from ..decoder.atomic import atomic_output

        with atomic_output(path, "w") as fh:
            json.dump(summary, fh, indent=1)


def _one_line_loop_errors(loop, context) -> None:
    """The event loop's unhandled errors (a library's orphaned future, say) as one line,
    never a traceback; a cancellation is no error."""
    exc = context.get("exception")
    if isinstance(exc, asyncio.CancelledError):
        return
    why = f" ({type(exc).__name__}: {exc})" if exc is not None else ""
    tell(f"mpeg4face serve: warning: {context.get('message', 'error in the event loop')}{why}")


async def _bounded(coro, seconds: float) -> None:
    """Run ``coro`` for at most ``seconds`` (then it is cancelled): stopping never hangs."""
    try:
        await asyncio.wait_for(coro, seconds)
    except (asyncio.TimeoutError, asyncio.CancelledError):
        pass
    except Exception:                                # noqa: BLE001 - closing anyway
        pass


# ---------------------------------------------------------------------- send
def cmd_send(args) -> int:
    from ..decoder.stream import protocol as proto
    from ..net.client import CallClient, Endpoint, plan_units, send_stream

    endpoint = Endpoint.parse(args.url, need_name=True)
    _check_positive(args.exit_after, "--exit-after")
    _check_ranges(args)
    if getattr(args, "track", None) is not None or getattr(args, "camera", None) is not None:
        return _send_tracked(args, endpoint)
    if getattr(args, "vmc_listen", None) is not None:
        return _send_vmc(args, endpoint)
    seq, fba, source = _load_source(args, need=True)
    blob = _fdp_blob(args)
    fps, units, encoder = plan_units(seq, fba, source, args.quant, args.intra_every, args.max_error)

    async def main() -> int:
        meta = proto.SessionMeta(endpoint.name, fps, args.quant, encoder.intra_every if encoder else 25,
                                 0.0, secrets.token_hex(8), {"client": "mpeg4face send"})
        client = CallClient(endpoint, fallbacks=tuple(args.fallback), token=_token(args), send=True,
                            receive=False, ssl=_client_ssl(args))
        task = asyncio.ensure_future(client.run())
        meta.start = time.time() + args.start_delay
        client.header = proto.header(meta, blob)
        await _connected(client, task, args.connect_timeout)
        status = _SendStatus(client, args.quiet)
        status.connected()
        stop = asyncio.Event()
        if args.exit_after:
            asyncio.get_running_loop().call_later(args.exit_after, stop.set)
        _stop_on_signals(stop)                     # SIGTERM / SIGINT: say bye and stop as at --exit-after
        sending = asyncio.ensure_future(send_stream(client, meta, seq, units, encoder, loop=args.loop,
                                                    fast=args.fast, stop=stop))
        try:
            done, _ = await asyncio.wait({sending, task}, return_when=asyncio.FIRST_COMPLETED)
            if task in done and not sending.done():
                sending.cancel()
                task.result()
            report = sending.result()
        finally:
            status.close()
        await client.bye("done", task)
        seconds = max(report.frames / fps, 1e-9)
        status.summary(f"mpeg4face send: {report.sent}/{report.frames} frames to {endpoint.url()}: planes "
                       f"{report.payload_bytes * 8 / seconds / 1000:.2f} kbit/s, with framing "
                       f"{report.wire_bytes * 8 / seconds / 1000:.2f} kbit/s, {report.intra} intra; "
                       f"{client.stats.connects} connection(s)")
        return EXIT_OK

    return asyncio.run(main())


def _stop_on_signals(stop: asyncio.Event) -> None:
    """SIGTERM and SIGINT set ``stop`` (in the running loop)."""
    import signal

    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, stop.set)
        except (NotImplementedError, RuntimeError, ValueError):
            pass


def _live_encoder(args, fps: float):
    """The live coder of a camera or VMC source: --max-error's rate control, or --quant."""
    from ..decoder.stream.live import LiveEncoder, LiveRateEncoder

    if args.max_error is not None:
        return LiveRateEncoder(fps, args.max_error, intra_every=args.intra_every)
    return LiveEncoder(fps, args.quant, args.intra_every)


async def _send_units(client, units) -> tuple[int, int]:
    """Send coded access units: (how many, how many the connection took)."""
    from ..decoder.stream import protocol as proto

    sent = 0
    for au in units:
        if await client.send(proto.au(au.frame, au.payload, au.random_access)):
            sent += 1
    return len(units), sent


async def _code_and_send(client, encoder, number: int, mask, values) -> tuple[int, int]:
    """Code one frame (FAP units, low-level FAPs only) and send what comes out."""
    import numpy as np

    from ..decoder.stream.live import LiveRateEncoder

    no_vis, no_expr = np.zeros(4, np.int16), np.zeros(6, np.int16)
    if isinstance(encoder, LiveRateEncoder):
        units = [au for au, _ in encoder.push(number, mask, values, no_vis, no_expr)]
    else:
        units = [encoder.encode(number, mask, values, no_vis, no_expr)[0]]
    return await _send_units(client, units)


async def _flush(client, encoder) -> tuple[int, int]:
    from ..decoder.stream.live import LiveRateEncoder

    if not isinstance(encoder, LiveRateEncoder):
        return 0, 0
    return await _send_units(client, [au for au, _ in encoder.flush()])


def _vmc_address(text: str) -> tuple[str, int]:
    from ..decoder.errors import InputError

    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise InputError(f"{text!r}: give HOST:PORT, e.g. 127.0.0.1:39539", "--vmc-listen")
    return host.strip("[]"), int(port)


def _send_vmc(args, endpoint) -> int:
    """``send --vmc-listen HOST:PORT``: the latest face a VMC sender applied, as FAPs,
    ``--vmc-fps`` times a second."""
    import numpy as np

    from ..decoder.errors import InputError
    from ..decoder.face import tables
    from ..decoder.stream import protocol as proto
    from ..decoder.stream.live import LiveRateEncoder
    from ..encoder.arkit import arkit_to_faps
    from ..encoder.vmc import MAX_DATAGRAM, VmcFaces
    from ..net.client import CallClient

    host, port = _vmc_address(args.vmc_listen)
    fps = args.vmc_fps
    if not (math.isfinite(fps) and 1 <= fps <= 120):
        raise InputError(f"--vmc-fps {fps:g}: give 1 .. 120", "--vmc-fps")
    blob = _fdp_blob(args)
    faces = VmcFaces()
    encoder = _live_encoder(args, fps)
    mask = np.any(tables.arkit_faps() != 0, axis=0)

    class Listener(asyncio.DatagramProtocol):
        def datagram_received(self, data, addr):
            faces.feed(bytes(data[:MAX_DATAGRAM + 1]))

    async def main() -> int:
        loop = asyncio.get_running_loop()
        try:
            transport, _ = await loop.create_datagram_endpoint(Listener, local_addr=(host, port))
        except OSError as exc:
            raise InputError(f"cannot listen on {host}:{port} ({exc.strerror or exc})", "--vmc-listen") from None
        live = encoder.encoder if isinstance(encoder, LiveRateEncoder) else encoder
        meta = proto.SessionMeta(endpoint.name, fps, live.quant, live.intra_every, 0.0, secrets.token_hex(8),
                                 {"client": "mpeg4face send --vmc-listen"})
        client = CallClient(endpoint, fallbacks=tuple(args.fallback), token=_token(args), send=True,
                            receive=False, ssl=_client_ssl(args))
        task = asyncio.ensure_future(client.run())
        meta.start = time.time() + args.start_delay
        client.header = proto.header(meta, blob)
        status = _SendStatus(client, args.quiet)
        status.summary(f"mpeg4face send: listening for VMC on {host}:{port}")
        sent = total = 0
        try:
            await _connected(client, task, args.connect_timeout)
            status.connected()
            client.on_intra_request = lambda: encoder.request_intra()
            base = time.monotonic() + args.start_delay
            deadline = base + args.exit_after if args.exit_after else None
            stop = asyncio.Event()
            _stop_on_signals(stop)
            number = 0
            while (deadline is None or time.monotonic() < deadline) and not stop.is_set():
                await asyncio.sleep(max(0.0, base + number / fps - time.monotonic()))
                v = arkit_to_faps(faces.latest()[None])[0]
                n, k = await _code_and_send(client, encoder, number, mask, v)
                total, sent = total + n, sent + k
                number += 1
                if task.done():
                    task.result()
            n, k = await _flush(client, encoder)         # the frames still in a look-ahead
            total, sent = total + n, sent + k
        finally:
            transport.close()
            status.close()
        await client.bye("done", task)
        status.summary(f"mpeg4face send: {sent}/{total} frames to {endpoint.url()} from VMC: {faces.faces} faces, "
                       f"{faces.values} values, {faces.ignored} ignored, {faces.malformed} malformed")
        return EXIT_OK

    return asyncio.run(main())


def _send_tracked(args, endpoint) -> int:
    """``send --track VIDEO`` / ``--camera N``: frames are tracked as they are captured (a
    video is paced at its frame rate, standing in for a camera); the first second with
    a face calibrates the neutral face and makes the FDP (unless --fdp is given); then
    every frame's FAPs are coded live and sent at once."""
    import queue

    import numpy as np

    from ..decoder.errors import InputError
    from ..decoder.fdp.wire import pack_fdp
    from ..decoder.stream import protocol as proto
    from ..decoder.stream.live import LiveRateEncoder
    from ..encoder.camera_fdp import camera_fdp
    from ..encoder.track import LiveTracker
    from ..encoder.tracker import VideoSource, require_tracking
    from ..encoder.tracking import TRACKED_FAPS, fap_units
    from ..net.client import CallClient

    require_tracking("send --track")
    video = VideoSource(args.track) if args.track is not None else VideoSource(camera=args.camera)
    fps, size = video.info.fps, video.info.size
    tracker = LiveTracker(fps, size)
    frames = video.frames()
    paced = args.track is not None and not args.fast
    # a video is paced as a camera: frame `count` is captured at `base + count / fps`
    pace = {"base": time.monotonic(), "count": 0}

    def capture():
        """The next frame, its number since the last re-base and the time it was captured.
        A video stands in for a camera: when tracking falls behind, a frame whose
        successor is already due is dropped, as a camera drops it."""
        while True:
            try:
                rgb = next(frames)
            except StopIteration:
                return None, None, None
            index = pace["count"]
            pace["count"] += 1
            if not paced:
                return rgb, index, time.monotonic()
            due = pace["base"] + index / fps
            now = time.monotonic()
            if now > due + 1.0 / fps:
                continue
            time.sleep(max(0.0, due - now))
            return rgb, index, time.monotonic()

    # calibration: the first second with a face (at most 20 s of looking for one)
    while not tracker.calibrated:
        rgb, _, _ = capture()
        if rgb is None or pace["count"] > 20 * fps:
            video.close()
            raise InputError("no neutral face found to calibrate on (the first second with a face must show it "
                             "at rest, looking into the camera)", args.track or f"camera {args.camera}")
        tracker.feed(rgb)
    if args.fdp:
        blob = _fdp_blob(args)
    else:
        blob = pack_fdp(camera_fdp(tracker.neutral, tracker.pick.image, tracker.pick.landmarks, size,
                                   args.track or f"camera {args.camera}"))
    encoder = _live_encoder(args, fps)
    mask = np.zeros(68, bool)
    mask[[k - 1 for k in TRACKED_FAPS]] = True
    out: queue.Queue = queue.Queue(maxsize=8)
    stop_flag = threading.Event()
    latencies: list[float] = []

    def track_loop():
        last = -1
        while not stop_flag.is_set():
            rgb, number, captured = capture()
            if rgb is None:
                break
            v = fap_units(tracker.feed(rgb, (number - last) / fps if last >= 0 else None))
            last = number
            while True:
                try:
                    out.put_nowait((number, v, captured))
                    break
                except queue.Full:                    # the network is behind: the oldest frame goes
                    try:
                        out.get_nowait()
                    except queue.Empty:
                        pass
        out.put(None)

    async def main() -> int:
        live = encoder.encoder if isinstance(encoder, LiveRateEncoder) else encoder
        meta = proto.SessionMeta(endpoint.name, fps, live.quant, live.intra_every, 0.0, secrets.token_hex(8),
                                 {"client": "mpeg4face send --track"})
        client = CallClient(endpoint, fallbacks=tuple(args.fallback), token=_token(args), send=True,
                            receive=False, ssl=_client_ssl(args))
        task = asyncio.ensure_future(client.run())
        # frame 0 after the calibration is captured at meta.start (receivers measure
        # their latency from it: camera to pixels)
        meta.start = time.time() + args.start_delay
        pace["base"], pace["count"] = time.monotonic() + args.start_delay, 0
        client.header = proto.header(meta, blob)
        await _connected(client, task, args.connect_timeout)
        status = _SendStatus(client, args.quiet)
        status.connected()
        client.on_intra_request = lambda: encoder.request_intra()
        worker = threading.Thread(target=track_loop, name="mpeg4face-track", daemon=True)
        worker.start()
        deadline = time.monotonic() + args.exit_after if args.exit_after else None
        sent = total = 0
        try:
            while True:
                item = await asyncio.to_thread(out.get)
                if item is None or (deadline is not None and time.monotonic() >= deadline):
                    break
                number, v, captured = item
                n, k = await _code_and_send(client, encoder, number, mask, v)
                total, sent = total + n, sent + k
                latencies.append(time.monotonic() - captured)
                if task.done():
                    task.result()
            n, k = await _flush(client, encoder)         # the frames still in a look-ahead
            total, sent = total + n, sent + k
        finally:
            stop_flag.set()
            status.close()
        await client.bye("done", task)
        worker.join(timeout=2.0)
        lat = np.percentile(latencies, 95) * 1000 if latencies else float("nan")
        status.summary(f"mpeg4face send: {sent}/{total} tracked frames to {endpoint.url()}; camera to network p95 "
                       f"{lat:.0f} ms; tracking "
                       f"{tracker.frames / max(tracker.seconds['landmarks'] + tracker.seconds['faps'], 1e-9):.0f} "
                       "frames/s")
        return EXIT_OK

    try:
        return asyncio.run(main())
    finally:
        video.close()
        tracker.close()


def _check_ranges(args) -> None:
    from ..decoder.errors import InputError

    if not 1 <= args.quant <= 31:
        raise InputError(f"fap_quant {args.quant} is out of range 1..31", "--quant")
    e = getattr(args, "max_error", None)
    if e is not None and not (math.isfinite(e) and 0.001 <= e <= 100):
        raise InputError(f"--max-error {e:g} is out of range 0.001..100 (% of the head's height)", "--max-error")
    if args.intra_every is not None and not 1 <= args.intra_every <= 100_000:
        raise InputError(f"{args.intra_every} is out of range 1..100000", "--intra-every")
    if not 0 <= args.start_delay <= 60:
        raise InputError(f"{args.start_delay:g} is out of range 0..60", "--start-delay")


# ---------------------------------------------------------------------- receive
def cmd_receive(args) -> int:
    stopped = _StopSignals()                       # SIGTERM / SIGINT from here on: stop and write the files
    try:
        return _receive(args, stopped)
    finally:
        stopped.restore()


def _receive(args, stopped) -> int:
    from ..decoder.atomic import check_writable
    from ..decoder.errors import InputError
    from ..decoder.receiver import Receiver
    from ..net.client import CallClient, Endpoint
    from ..render.offscreen import parse_size

    endpoint = Endpoint.parse(args.url, need_name=False)
    _check_positive(args.exit_after, "--exit-after")
    if not 0 <= args.delay <= 5_000:
        raise InputError(f"{args.delay:g} ms is out of range 0..5000", "--delay")
    size = parse_size(args.size)
    for path, option in ((args.record, "--record"), (args.video, "--video"), (args.stats, "--stats"),
                         (args.screenshot, "--screenshot")):
        if path:
            check_writable(path)
    if args.record and not args.record.lower().endswith(".fap"):
        raise InputError(f"{args.record!r}: the decoded stream is written as .fap", "--record")
    if args.screenshot and not args.window:
        raise InputError("--screenshot goes with --window", "receive")
    receiver = Receiver(delay=args.delay / 1000.0, record=True if args.record else ())
    net = NetThread()
    client = CallClient(endpoint, fallbacks=tuple(args.fallback), token=_token(args), send=False, receive=True,
                        on_message=receiver.feed, ssl=_client_ssl(args))

    async def start():
        task = asyncio.ensure_future(client.run())
        try:
            await _connected(client, task, args.connect_timeout)
        except BaseException:
            task.cancel()
            raise
        return task

    task = None
    try:
        starting = net.submit(start())
        while not starting.done() and not stopped.is_set():
            try:
                task = starting.result(timeout=0.1)
            except concurrent.futures.TimeoutError:
                pass
        if stopped.is_set() and not starting.done():
            starting.cancel()
            _write_stats(args.stats, receiver, {"room": endpoint.room, "connects": client.stats.connects,
                                                "stopped_by": stopped.name})
            return EXIT_OK
        task = starting.result()
        w = client.welcome or {}
        tell(f"mpeg4face receive: connected to {endpoint.base}: room {w.get('room', endpoint.room)}, server "
             f"{w.get('server', '?')}")
        started = time.monotonic()
        deadline = started + args.exit_after if args.exit_after else None
        chosen = [args.source]

        def target() -> str | None:
            if chosen[0] is None:
                names = receiver.names()
                if names:
                    chosen[0] = names[0]
            return chosen[0]

        def finished() -> bool:
            if stopped.is_set():
                return True
            if deadline is not None and time.monotonic() >= deadline:
                return True
            if deadline is None and chosen[0] is not None and not (args.window):
                h = receiver.health(chosen[0])
                return h is not None and h.state in ("left", "timeout")
            return False

        if args.window:
            from ..render.room import RoomWindow

            window = RoomWindow(size, args.samples, title=f"mpeg4face receive {endpoint.room}")
            try:
                if stopped.arm():                  # a signal now leaves the window's loop
                    window.run(receiver, exit_after=args.exit_after, screenshot=args.screenshot)
                stopped.calm()
            except _Stopped:
                pass
            finally:
                stopped.calm()
                window.close()
        elif args.video:
            _receive_video(args, receiver, size, target, finished)
        else:
            while not finished():
                target()
                time.sleep(0.05)
        stopped.calm()                             # from here on a signal waits for the files
        extra = {"room": endpoint.room, "connects": client.stats.connects}
        if stopped.is_set():
            extra["stopped_by"] = stopped.name
        if args.record:
            name = target()
            if name is None:
                _write_stats(args.stats, receiver, extra)
                raise InputError("nobody sent anything to record", endpoint.url())
            from ..decoder.stream.fap_file import write_fap

            seq = receiver.recording(name)
            write_fap(args.record, seq)
            tell(f"mpeg4face receive: wrote {args.record}: {len(seq)} frames of {name}")
        _write_stats(args.stats, receiver, extra)
        for name, h in receiver.health().items():
            lat = f"{h.latency_p50_ms:.1f}/{h.latency_p95_ms:.1f} ms" if h.latency_p50_ms is not None else "-"
            tell(f"mpeg4face receive: {name}: {h.frames} frames, {h.lost} lost, {h.resyncs} resyncs, "
                 f"{h.bit_rate / 1000:.2f} kbit/s, latency p50/p95 {lat} ({h.state})")
        return EXIT_OK
    finally:
        net.close(client, task)
        receiver.close()


class _Stopped(BaseException):
    """SIGTERM or SIGINT, raised in the main thread to leave a window's loop."""


class _StopSignals:
    """SIGTERM and SIGINT set a flag (``receive`` then stops as at --exit-after and writes
    its files); between :meth:`arm` and :meth:`calm` the first one also raises
    :class:`_Stopped` in the main thread (to leave a loop that does not look at the
    flag)."""

    def __init__(self):
        import signal

        self.name = ""
        self._flag = threading.Event()
        self._raise = False
        self._old = {}
        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                self._old[sig] = signal.signal(sig, self._handle)
            except (ValueError, OSError):         # not the main thread
                pass

    def _handle(self, signum, frame) -> None:
        import signal

        first = not self._flag.is_set()
        self.name = self.name or signal.Signals(signum).name
        self._flag.set()
        if first and self._raise:
            self._raise = False
            raise _Stopped()

    def is_set(self) -> bool:
        return self._flag.is_set()

    def arm(self) -> bool:
        """Raise :class:`_Stopped` at the next signal; False if one came already."""
        self._raise = not self._flag.is_set()
        return self._raise

    def calm(self) -> None:
        self._raise = False

    def restore(self) -> None:
        import signal

        for sig, old in self._old.items():
            try:
                signal.signal(sig, old)
            except (ValueError, OSError, TypeError):
                pass


def _receive_video(args, receiver, size, target, finished) -> None:
    """Render every decoded frame of the chosen participant (gaps repeat the frame before)."""
    from ..render.context import create_headless_context
    from ..render.embed import ParticipantRenderer
    from ..render.target import RenderTarget
    from ..render.video import VideoWriter

    ctx = create_headless_context()
    faces = ParticipantRenderer(ctx)
    rt = RenderTarget(ctx, size, args.samples)
    video = None
    last = None
    try:
        done = False
        while not done:
            done = finished()                      # then what has arrived is still rendered
            name = target()
            if name is None:
                time.sleep(0.02)
                continue
            frames = receiver.take(name)
            if not frames:
                time.sleep(0.005)
                continue
            if video is None:
                meta = receiver.meta(name)
                video = VideoWriter(args.video, size, meta.fps if meta is not None else 25.0)
            for number, sent, values in frames:
                got = receiver.pose_of(name, values)
                if got is None:
                    continue
                head, pose, key = got
                view = _FrameView(name, head, pose, number, key)
                faces.draw(view, (0, 0, *size), framebuffer=rt.multisampled)
                if rt.samples:
                    ctx.copy_framebuffer(rt.resolved, rt.multisampled)
                rgb = rt.read()
                repeat = 1 if last is None else max(1, min(number - last, 250))
                for _ in range(repeat):
                    video.write(rgb)
                last = number
                receiver.presented(name, number)
        if video is not None:
            video.close()
    except BaseException:
        if video is not None:
            video.abort()
        raise
    finally:
        faces.release()
        rt.release()


class _FrameView:
    """The fields of a ParticipantView that drawing needs, for one decoded frame."""

    def __init__(self, name, head, pose, frame, key):
        self.name, self.head, self.pose, self.frame, self.key = name, head, pose, frame, key


# ---------------------------------------------------------------------- room
def cmd_room(args) -> int:
    from ..decoder.atomic import check_writable
    from ..decoder.errors import InputError
    from ..decoder.receiver import Receiver
    from ..decoder.stream import protocol as proto
    from ..net.client import CallClient, Endpoint, plan_units, send_stream
    from ..render.offscreen import parse_size
    from ..render.room import RoomWindow

    endpoint = Endpoint.parse(args.url, need_name=False)
    try:
        endpoint.name = proto.check_name(args.name, "--name")
    except proto.ProtocolError as exc:
        raise InputError(str(exc), "--name") from None
    _check_positive(args.exit_after, "--exit-after")
    size = parse_size(args.size)
    for path in (args.screenshot, args.status, args.stats):
        if path:
            check_writable(path)
    seq, fba, source = _load_source(args, need=False)
    looping = args.loop
    if seq is None and fba is None:
        seq, looping = _idle_sequence(), True
    blob = _fdp_blob(args)
    fps, units, encoder = plan_units(seq, fba, source)
    receiver = Receiver()
    window = RoomWindow(size, args.samples, title=f"mpeg4face room {endpoint.room}: {endpoint.name}")
    net = NetThread()
    meta = proto.SessionMeta(endpoint.name, fps, 1, encoder.intra_every if encoder else 25, 0.0,
                             secrets.token_hex(8), {"client": "mpeg4face room"})
    client = CallClient(endpoint, fallbacks=tuple(args.fallback), token=_token(args), send=True, receive=True,
                        on_message=receiver.feed, ssl=_client_ssl(args))
    stop = asyncio.Event()

    async def start():
        task = asyncio.ensure_future(client.run())
        meta.start = time.time() + 0.2
        client.header = proto.header(meta, blob)
        await _connected(client, task, args.connect_timeout)
        return task, asyncio.ensure_future(send_stream(client, meta, seq, units, encoder, loop=looping, stop=stop))

    task = None
    try:
        task, sending = net.submit(start()).result()
        status = window.run(receiver, exclude=endpoint.name, exit_after=args.exit_after,
                            screenshot=args.screenshot, status_file=args.status)
        net.loop.call_soon_threadsafe(stop.set)
        net.loop.call_soon_threadsafe(sending.cancel)
        _write_stats(args.stats, receiver, {"room": endpoint.room, "window": status})
        net.submit(client.bye("left the room", task)).result(timeout=5)
        return EXIT_OK
    finally:
        net.close(client, task)
        window.close()
        receiver.close()

