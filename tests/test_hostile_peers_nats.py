"""A hostile peer on the bus: NATS with authorization keeps out whoever has no
credentials, and a process that has them (a serve process for every purpose) still
cannot harm a call, because every serve process checks what comes from the bus exactly
as it checks a socket: an FDP that does not unpack, garbage access units and a session
header under a name another process holds are dropped, and the call goes on."""
import asyncio
import json
import secrets
import time

import numpy as np
import pytest
from callkit import Listener, Sender, fdp_blob, speech, until
from mpeg4face.decoder.stream import protocol as proto
from test_call_nats import Arrivals, NatsServer, Serve

USER, TOKEN = "mpeg4face", "room-token"


def _auth_config(password: str) -> str:
    return f'authorization {{ users = [ {{ user: "{USER}", password: "{password}" }} ] }}\n'


@pytest.fixture()
def secured_nats(tmp_path):
    password = secrets.token_urlsafe(16)
    server = NatsServer(tmp_path, _auth_config(password))
    yield server, f"nats://{USER}:{password}@127.0.0.1:{server.port}"
    server.kill()


def run(coro, seconds=90):
    return asyncio.run(asyncio.wait_for(coro, seconds))


def test_a_publisher_without_credentials_is_refused_by_nats(secured_nats):
    import nats

    server, url = secured_nats

    async def main():
        for bad in (server.url, f"nats://{USER}:wrong@127.0.0.1:{server.port}"):
            with pytest.raises(Exception) as got:
                nc = await nats.connect(bad, allow_reconnect=False, max_reconnect_attempts=1, connect_timeout=2,
                                        error_cb=_ignore)
                await nc.close()
            assert "authorization" in str(got.value).lower(), repr(got.value)
        nc = await nats.connect(url, allow_reconnect=False, connect_timeout=2, error_cb=_ignore)  # the right ones
        assert nc.is_connected
        await nc.close()
    run(main())


def test_serve_with_the_wrong_bus_credentials_exits_2_without_showing_them(secured_nats, tmp_path):
    import subprocess
    import sys

    server, url = secured_nats
    bad = f"nats://{USER}:hunter2-not-it@127.0.0.1:{server.port}"
    r = subprocess.run([sys.executable, "-m", "mpeg4face", "serve", "--listen", "127.0.0.1:0", "--nats", bad,
                        "--exit-after", "20"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 2, r.stderr
    assert "refused" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert "hunter2-not-it" not in r.stderr + r.stdout and "***@127.0.0.1" in r.stderr, r.stderr


async def _ignore(exc):
    pass


def _bus_message(origin: str, client_message: bytes) -> bytes:
    """What a serve process publishes: 8, its 8-character id, the client's message."""
    return b"\x08" + origin.encode("ascii") + client_message


@pytest.mark.parametrize("pose_as_sender", [False, True], ids=["own-origin", "posing-as-the-senders-process"])
def test_a_bus_peer_with_credentials_cannot_harm_a_call(secured_nats, tmp_path, pose_as_sender):
    """``pose_as_sender``: half of the garbage planes carry the origin id of the process
    alice is connected to (read off the bus): dropping them must not cost any of her
    own planes either."""
    import nats

    server, url = secured_nats
    stats_b = tmp_path / "b.json"
    a = Serve(url, args=("--token", TOKEN))                       # the legitimate sender's process
    b = Serve(url, args=("--token", TOKEN, "--stats", str(stats_b)))   # the receiver's
    try:
        async def main():
            ear = await Listener(b.url, "r", token=TOKEN).connected()
            arrivals = Arrivals(ear)
            alice = await Sender(a.url, "r", "alice", speech(), fdp=fdp_blob("person.wrl"),
                                 token=TOKEN).start(loop=True)
            assert await until(lambda: ear.rx.fdp_digest("alice") != "", timeout=15)
            digest = ear.rx.fdp_digest("alice")
            heard = []

            # the attacker: a plain NATS client with the bus credentials
            spy = await nats.connect(url, error_cb=_ignore)
            seen = []                                                  # (origin, frame) of alice's planes

            async def watch(msg):
                data = msg.data
                if len(data) > 12 and data[9] in (proto.AU, proto.AU_RAP):
                    seen.append((data[1:9].decode(), int.from_bytes(data[10:12], "big")))
            await spy.subscribe("mpeg4face.r.alice", cb=watch)
            assert await until(lambda: len(seen) > 3, timeout=5)
            a_id = seen[-1][0]                                         # the attacker can pose as A
            fake = "e71e71e7"

            def check_room():
                names = ear.rx.names()
                heard.extend(n for n in names if n != "alice")
                heard.extend(e[1] for e in ear.rx.events if e[1] != "alice")

            stolen = fdp_blob("astronaut.json")                       # made now: packing it takes this loop a while
            await asyncio.sleep(0.5)                                  # the call in its steady state
            attack = time.monotonic()
            # 1. a participant whose FDP the WebSocket path refuses: a blob that does not unpack
            meta = proto.SessionMeta("evil", 25.0, 1, 25, time.time(), "evil-session")
            await spy.publish("mpeg4face.r.evil", _bus_message(fake, proto.header(meta, b"\x78\x9c not zlib at all")))
            # 2. fifty garbage access units for alice, numbered as her next frames (half of them
            #    posing as her own process with pose_as_sender)
            rng = np.random.default_rng(7)
            for i in range(50):
                frame = seen[-1][1] + 1 + i % 3
                junk = bytes(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8))
                if i % 5 == 0:
                    junk = b"\x00\x00\x00" * 20                        # start-code emulation, surely not a plane
                origin = a_id if pose_as_sender and i % 2 else fake
                await spy.publish("mpeg4face.r.alice", _bus_message(origin, proto.au(frame, junk, i % 7 == 0)))
                await asyncio.sleep(0.01)
                check_room()
            # 3. a session header under the name of the participant in the call (another face)
            meta = proto.SessionMeta("alice", 25.0, 1, 25, time.time(), "stolen")
            await spy.publish("mpeg4face.r.alice", _bus_message(fake, proto.header(meta, stolen)))
            await spy.flush()
            for _ in range(150):                                      # 1.5 s of the call afterwards
                await asyncio.sleep(0.01)
                check_room()
                assert ear.rx.fdp_digest("alice") in (digest, ""), "alice's face was replaced"
            h = ear.rx.health("alice")
            assert not heard, f"the receiver heard of {set(heard)}"
            assert ear.rx.fdp_digest("alice") == digest
            assert h.damaged == 0 and h.lost == 0 and h.resyncs == 0, h
            assert h.state == "live", h
            times = np.array(arrivals.times["alice"])
            times = times[times > attack - 0.5]                       # from just before the attack on
            gap = float(np.max(np.diff(times))) if len(times) > 1 else float("inf")
            assert len(times) > 40 and gap < 0.5, (len(times), gap)
            await spy.close()
            alice.sending.cancel()
            await alice.client.bye("done", alice.task)
            await ear.close()
        run(main())
    finally:
        a.stop()
        b.stop()
    doc = json.loads(stats_b.read_text())
    assert doc.get("bus_refused", 0) >= 50, doc          # every hostile message dropped and counted
