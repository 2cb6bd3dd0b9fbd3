"""Live calls through the room server on loopback: every frame arrives and decodes to the
quantised source, late joiners see every face at once, participants come and go, and
bad peers never harm the others."""
import asyncio
import os
import time

import numpy as np
from mpeg4face.decoder.face.proxies import Look
import pytest
from callkit import Listener, Sender, fdp_blob, reconstruction, speech, until
from mpeg4face.decoder import limits
from mpeg4face.decoder.stream import protocol as proto
from mpeg4face.net import client as client_module
from mpeg4face.net import server as server_module
from mpeg4face.net.client import CallClient, CallError, Endpoint
from mpeg4face.net.server import RoomServer


def run(coro):
    return asyncio.run(asyncio.wait_for(coro, 120))


async def _server(**kw):
    srv = RoomServer(**kw)
    port = await srv.start("127.0.0.1", 0)
    return srv, f"ws://127.0.0.1:{port}"


def test_a_loopback_call_delivers_every_frame_as_coded():
    async def main():
        srv, base = await _server()
        ear = await Listener(base, "r").connected()
        seq = speech()
        senders = [await Sender(base, "r", n, seq).start(fast=True) for n in ("alice", "bob", "carol")]
        for s in senders:
            rep = await s.finish()
            assert rep.sent == len(seq)
        assert await until(lambda: all((ear.rx.health(n) or 0) and ear.rx.health(n).state == "left"
                                       for n in ("alice", "bob", "carol")))
        want = reconstruction(seq)
        for n in ("alice", "bob", "carol"):
            got = ear.rx.recording(n)
            assert len(got) == len(seq) and np.array_equal(got.frame_numbers, seq.frame_numbers)
            assert np.array_equal(got.values, want)
            h = ear.rx.health(n)
            assert h.frames == len(seq) and h.lost == 0 and h.resyncs == 0
        events = [(e[1], e[2]) for e in ear.rx.events]
        assert ("alice", "joined") in events and ("alice", "left") in events
        assert srv.summary()["deliveries"] == 3 * len(seq)
        await ear.close()
        await srv.close()
    run(main())


def test_frames_render_like_a_direct_render_of_the_same_frame(ctx):
    from mpeg4face.decoder.face.head import load_generic_head
    from mpeg4face.decoder.face.rig import FaceRig, generic_rig
    from mpeg4face.decoder.fdp.definition import read_fdp
    from mpeg4face.decoder.personalise.pipeline import personalise
    from mpeg4face.decoder.stream.high_level import resolve_sequence
    from mpeg4face.render.embed import ParticipantRenderer
    from mpeg4face.render.offscreen import OffscreenRenderer
    from mpeg4face.render.scene import EyeState
    from mpeg4face.render.target import RenderTarget
    from callkit import SAMPLES

    seq = speech()
    cut = 40                                          # stop mid-sentence: an open mouth

    async def main():
        srv, base = await _server()
        ear = Listener(base, "r", personalise=True)
        await ear.connected()
        s = await Sender(base, "r", "astro", seq, fdp=fdp_blob("astronaut.json")).start(loop=True)
        assert await until(lambda: ear.rx.health("astro") is not None and ear.rx.health("astro").frames > len(seq),
                           timeout=30)
        assert await asyncio.get_running_loop().run_in_executor(None, ear.rx.wait_personalised, 60)
        await ear.client.aclose(ear.task)             # the receiver keeps what it had
        s.sending.cancel()
        await s.client.aclose(s.task)
        await srv.close()
        return srv, ear

    srv, ear = asyncio.run(main())
    head = personalise(load_generic_head(), read_fdp(os.path.join(SAMPLES, "astronaut.json"))).head
    rig = FaceRig(head, template=generic_rig())
    rec = ear.rx.recording("astro")
    assert np.array_equal(rec.values[:len(seq)], reconstruction(seq))
    values = resolve_sequence(rec)[cut]
    # the receiver's own pipeline, drawn through the embedding API
    got = ear.rx.pose_of("astro", values)
    faces = ParticipantRenderer(ctx)
    rt = RenderTarget(ctx, (256, 256), 4)

    class V:
        name, head, pose, frame, key = "astro", got[0], got[1], cut, got[2]
    faces.draw(V, (0, 0, 256, 256), framebuffer=rt.multisampled)
    ctx.copy_framebuffer(rt.resolved, rt.multisampled)
    a = rt.read().astype(int)
    direct = OffscreenRenderer((256, 256), 4, head=head, ctx=ctx, look=Look())      # the room's default look
    pose = rig.pose(values)
    b = direct.render(pose.positions, eyes=EyeState(*pose.pupil_scale)).astype(int)
    assert np.abs(a - b).mean() < 0.5 and np.percentile(np.abs(a - b), 99.5) < 40
    # the mouth is open in that frame, and the rendering is the personalised, textured head
    assert np.abs(got[1].positions - head.positions).max() > 1e-3 and head.texture is not None
    faces.release()
    rt.release()
    direct.release()
    ear.rx.close()


def test_a_late_joiner_sees_every_face_at_once():
    async def main():
        srv, base = await _server()
        seq = speech()
        senders = [await Sender(base, "r", n, seq).start() for n in ("alice", "bob")]   # real time, 25 fps
        await asyncio.sleep(1.7)                      # between intra planes (one a second)
        ear = Listener(base, "r")
        t0 = time.monotonic()
        await ear.connected()
        assert await until(lambda: len(ear.rx.names()) == 2 and all(v.frame is not None for v in ear.rx.views()),
                           timeout=1.0, step=0.002)
        waited = time.monotonic() - t0
        latest = {s.meta.name: s.frames_sent[-1] for s in senders}
        for v in ear.rx.views():
            assert v.frame >= latest[v.name] - 1      # the face as it is now, not at the next intra plane
        assert waited < 0.5
        for s in senders:
            await s.finish()
        await ear.close()
        await srv.close()
    run(main())


def test_a_sender_reconnects_times_out_or_leaves_and_the_room_is_told(monkeypatch):
    async def main():
        srv, base = await _server()
        ear = await Listener(base, "r").connected()
        seq = speech()
        s = await Sender(base, "r", "alice", seq).start(loop=True)
        assert await until(lambda: (ear.rx.health("alice") or 0) and ear.rx.health("alice").frames > 10)
        # the connection breaks under the sender: it comes back by itself, with its key
        s.client._ws.transport.abort()
        assert await until(lambda: s.client.stats.connects == 2, timeout=5)
        before = ear.rx.health("alice").frames
        assert await until(lambda: ear.rx.health("alice").frames > before + 10, timeout=5)
        assert ("alice", "reconnected") in [(e[1], e[2]) for e in ear.rx.events]
        assert ear.rx.health("alice").state == "live"
        # a sender that vanishes without a word times out after 2 s
        s.sending.cancel()
        s.client.stop()
        s.client._stop.set()
        s.client._ws.transport.abort()
        t0 = time.monotonic()
        assert await until(lambda: ear.rx.health("alice").state == "timeout", timeout=5)
        assert 1.8 < time.monotonic() - t0 < 3.5
        # one that says bye leaves at once
        b = await Sender(base, "r", "bob", seq).start(fast=True)
        await b.finish()
        assert await until(lambda: (ear.rx.health("bob") or 0) and ear.rx.health("bob").state == "left", timeout=2)
        await ear.close()
        await srv.close()
    run(main())


def test_a_receiver_leaving_does_not_disturb_the_others():
    async def main():
        srv, base = await _server()
        a = await Listener(base, "r").connected()
        b = await Listener(base, "r").connected()
        seq = speech()
        s = await Sender(base, "r", "alice", seq).start()
        await asyncio.sleep(1.0)
        b.client._ws.transport.abort()               # b's machine disappears
        b.client._stop.set()
        rep = await s.finish()
        assert await until(lambda: (a.rx.health("alice") or 0) and a.rx.health("alice").state == "left")
        h = a.rx.health("alice")
        assert h.frames == rep.sent == len(seq) and h.lost == 0
        assert await until(lambda: srv.summary()["connections"] == 1)
        await a.close()
        await srv.close()
    run(main())


async def _raw(base, path, first=None, **kw):
    """A bare WebSocket peer; returns what the server said and whether it closed us."""
    from websockets.asyncio.client import connect

    said = []
    try:
        async with connect(base + path, compression=None, max_size=None, **kw) as ws:
            try:
                for m in (first or []):
                    await ws.send(m)
            except Exception:                         # noqa: BLE001 - closed while we were sending
                pass
            try:
                while True:
                    said.append(await asyncio.wait_for(ws.recv(), 3))
            except asyncio.TimeoutError:
                return said, False
            except Exception:                         # noqa: BLE001 - closed on us, after what it said
                return said, True
    except Exception:                                 # noqa: BLE001 - refused outright
        return said, True
    return said, True


def _errors(said):
    out = []
    for m in said:
        if isinstance(m, bytes) and m[:1] == bytes([proto.ERROR]):
            out.append(proto.parse_server(m).doc["error"])
    return out


def test_bad_peers_are_refused_and_the_room_goes_on():
    async def main():
        srv, base = await _server(token="s3cret")
        ear = await Listener(base, "r", token="s3cret").connected()
        seq = speech()
        good = await Sender(base, "r", "alice", seq, token="s3cret").start()
        hello = proto.hello("s3cret", receive=True, send=True, key="x")
        rng = np.random.default_rng(0)
        cases = {
            "random bytes": ("/r/m1", [bytes(rng.integers(0, 256, 300, dtype=np.uint8))], "kind"),
            "truncated header": ("/r/m2", [hello, bytes([proto.HEADER, 0, 0])], "truncated"),
            "wrong version": ("/r/m3", [bytes([proto.HELLO]) + b'{"version": 7}'], "version"),
            "wrong token": ("/r/m4", [proto.hello("guess", send=True)], "token"),
            "no token": ("/r", [proto.hello(None)], "token"),
            "text frame": ("/r", ["hello?"], "text"),
            "bad path": ("/r/a/b/c", [hello], "path"),
            "name in use": ("/r/alice", [hello], "in use"),
            "inter before header": ("/r/m5", [hello, proto.au(1, b"\x00\x7f", False)] + [proto.bye("x")], None),
            "sends without saying so": ("/r/m6", [proto.hello("s3cret", send=False), proto.au(1, b"\x80", True)],
                                        "did not say"),
            "flood": ("/r/m7", [hello] + [proto.keepalive()] * (3 * limits.MAX_MESSAGES_PER_SECOND), "messages/s"),
            "bytes flood": ("/r/m8", [hello] + [proto.au(k, b"\x00" * 4000, False) for k in range(60)], "bytes/s"),
        }
        results = await asyncio.gather(*(_raw(base, path, msgs) for path, msgs, _ in cases.values()))
        for (what, (_, _, words)), (said, closed) in zip(cases.items(), results):
            errs = _errors(said)
            if words is None:
                continue
            assert any(words in e for e in errs), (what, errs)
        # a message larger than the limit is refused by its declared length
        big_said, big_closed = await _raw(base, "/r/m9", [hello, b"\x02" + b"\x00" * (limits.MAX_MESSAGE_BYTES + 10)])
        assert big_closed
        # a name is bound at the hello, before any header: a second key cannot take it
        from websockets.asyncio.client import connect

        first = await connect(base + "/r/zoe", compression=None)
        await first.send(proto.hello("s3cret", send=True, key="one"))
        await first.recv()
        said, _ = await _raw(base, "/r/zoe", [proto.hello("s3cret", send=True, key="two")])
        assert any("in use" in e for e in _errors(said))
        await first.close()
        # a second, honest connection claiming alice's name is refused too
        other = CallClient(Endpoint.parse(f"{base}/r/alice"), token="s3cret", send=True, receive=False)
        with pytest.raises(CallError, match="in use"):
            await other.run()
        rep = await good.finish()
        assert await until(lambda: (ear.rx.health("alice") or 0) and ear.rx.health("alice").state == "left")
        h = ear.rx.health("alice")
        assert h.frames == rep.sent == len(seq) and h.lost == 0       # alice was never disturbed
        assert ear.rx.names() == [] and ear.rx.rejected == 0
        st = srv.summary()
        assert st["bad_token"] >= 2 and st["rate_limited"] >= 2 and st["name_in_use"] >= 2
        await ear.close()
        await srv.close()
    run(main())


def test_a_hostile_fdp_is_refused_for_that_sender_only():
    import zlib

    async def main():
        srv, base = await _server()
        ear = await Listener(base, "r").connected()
        seq = speech()
        bomb = zlib.compress(b"\x00" * (limits.MAX_FDP_WIRE_BYTES + 1000))
        bad = Sender(base, "r", "mallory", seq, fdp=bomb)
        got = []
        bad.client.on_message = got.append
        await bad.start(fast=True)
        good = await Sender(base, "r", "alice", seq, fdp=fdp_blob("person_partial.json")).start(fast=True)
        assert await until(lambda: any("refused" in e for e in _errors(got)))
        await bad.finish()
        await good.finish()
        assert await until(lambda: (ear.rx.health("alice") or 0) and ear.rx.health("alice").state == "left")
        assert ear.rx.health("alice").frames == len(seq)
        assert ear.rx.health("mallory") is not None and ear.rx.health("mallory").state == "refused"
        assert any("refused" in e for e in _errors(got))
        assert srv.summary()["fdp_refused"] == 1
        await ear.close()
        await srv.close()
    run(main())


def test_refused_and_idle_senders_never_use_up_a_room():
    async def main():
        from websockets.asyncio.client import connect

        srv, base = await _server()
        hello = proto.hello(None, send=True, key="k")
        for batch in range(2):                           # more than a room's senders, each refused
            got = await asyncio.gather(*(_raw(base, f"/r/m{batch}x{k}", [hello, proto.header(
                proto.SessionMeta(f"m{batch}x{k}", 25.0), b"junk")]) for k in range(20)))
            assert all(any("refused" in e for e in _errors(said)) for said, _ in got)
        # senders that only say hello hold a place each, up to the room's limit; then "try again"
        held = []
        for k in range(limits.MAX_ROOM_SENDERS):
            ws = await connect(f"{base}/r/h{k}", compression=None)
            await ws.send(hello)
            await ws.recv()
            held.append(ws)
        said, _ = await _raw(base, "/r/late", [hello])
        doc = [proto.parse_server(m).doc for m in said if m[:1] == bytes([proto.ERROR])]
        assert doc and doc[0]["retry"] is True and "as many senders" in doc[0]["error"]
        for ws in held:
            await ws.close()
        assert await until(lambda: not srv.owners)
        ear = await Listener(base, "r").connected()
        s = await Sender(base, "r", "alice", speech()).start(fast=True)
        await s.finish()
        assert await until(lambda: (ear.rx.health("alice") or 0) and ear.rx.health("alice").frames == 95)
        await ear.close()
        await srv.close()
        assert not srv.senders and not srv.slots and not srv.conns        # empty rooms are forgotten
    run(main())


def test_a_slow_reader_never_stalls_the_room(monkeypatch):
    monkeypatch.setattr(server_module, "MAX_QUEUED_MESSAGES", 300)
    monkeypatch.setattr(server_module, "MAX_CUTS", 2)
    monkeypatch.setattr(server_module, "SOCKET_SEND_BUFFER", 65536)
    monkeypatch.setattr(client_module, "FAST_GAP", 0.001)
    monkeypatch.setattr(server_module, "MAX_MESSAGES_PER_SECOND", 5000)

    async def main():
        from websockets.asyncio.client import connect

        srv, base = await _server()
        stop = asyncio.Event()
        ear = await Listener(base, "r").connected()
        # a receiver that stops reading: its (small) socket fills, then its queue
        import socket

        sock = socket.socket()
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)
        sock.connect(("127.0.0.1", int(base.rsplit(":", 1)[1])))
        slow = await connect(base + "/r", compression=None, max_queue=1, max_size=None, sock=sock)
        await slow.send(proto.hello(None))
        fdp = fdp_blob("astronaut.json")                  # 400 kB headers fill socket buffers fast
        seq = speech()
        senders = [await Sender(base, "r", n, seq, fdp=fdp).start(loop=True, fast=True, stop=stop)
                   for n in ("a1", "a2", "a3")]
        assert await until(lambda: srv.stats["cuts"] > 0, timeout=20)
        assert await until(lambda: srv.stats["dropped"] > 0, timeout=30)       # cut too often: dropped
        await asyncio.sleep(1.0)                          # the room goes on
        stop.set()
        for s in senders:
            await s.finish()
        assert await until(lambda: all((ear.rx.health(n) or 0) and ear.rx.health(n).state == "left"
                                       for n in ("a1", "a2", "a3")))
        for s in senders:
            h = ear.rx.health(s.meta.name)
            assert h.lost == 0 and h.frames == len(s.frames_sent) > 100
        await slow.close()
        await ear.close()
        await srv.close()

    run(main())
