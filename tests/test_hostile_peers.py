"""Calls that no peer can stall, bloat or impersonate (real servers and real sockets;
the NATS cases with a real nats-server are in test_hostile_peers_nats.py):

* a hostile FDP is checked in a worker process with a hard time limit: the other
  participants' streams never stall, at the server or at a receiver personalising;
* the network's pixel budget is checked from an image's header; a participant costs
  the server one copy of its header and a receiver a bounded, measured amount;
* what comes from the bus is checked as a socket's message is (FDP, planes, names);
* every plane is decoded once at the server, and a damaged one is never relayed;
* failed tokens are throttled per address; HTTP methods other than GET/HEAD get 405;
* frames never shown are counted across reconnections.
"""
import asyncio
import socket
import time

import numpy as np
import pytest
from callkit import Listener, Sender, fdp_blob, speech, until
from mpeg4face import bench_peers
from mpeg4face.decoder import limits
from mpeg4face.decoder.errors import InputError
from mpeg4face.decoder.receiver import Receiver
from mpeg4face.decoder.stream import protocol as proto
from mpeg4face.decoder.stream.live import LiveEncoder
from mpeg4face.decoder.workers import WorkerError, WorkerPool, WorkerTimeout, check_fdp_job
from mpeg4face.net.server import RoomServer

#: the bench's targets are 100 ms (docs/protocol.md); on a loaded 2-core CI machine the
#: tests allow more, still an order of magnitude below the 1.1 s stalls this guards
GAP_LIMIT_MS = 300.0


def run(coro, timeout=300):
    return asyncio.run(asyncio.wait_for(coro, timeout))


async def _server(**kw):
    srv = RoomServer(**kw)
    port = await srv.start("127.0.0.1", 0)
    return srv, f"ws://127.0.0.1:{port}"


def _errors(said):
    out = []
    for m in said:
        if isinstance(m, bytes) and m[:1] == bytes([proto.ERROR]):
            out.append(proto.parse_server(m).doc.get("error", ""))
    return out


# ---------------------------------------------------------------------- 1. stalls
@pytest.fixture(scope="module")
def gaps():
    return run(bench_peers.measure_gaps(2.0, 2), timeout=600)


def test_a_hostile_fdp_never_stalls_the_room(gaps):
    """A 32 MiB run of spaces in an FDP's JSON stalled every room for 1.1 s (checked in
    a thread); an 8192 x 8192 PNG made the server decode 200 MB."""
    assert gaps["spaces_refused"] and gaps["pixels_refused"], gaps
    assert gaps["spaces"] <= GAP_LIMIT_MS, gaps
    assert gaps["pixels"] <= GAP_LIMIT_MS, gaps


def test_personalising_a_face_never_stalls_a_receiver(gaps):
    assert gaps["personalised"], gaps
    assert gaps["personalise"] <= GAP_LIMIT_MS, gaps


def test_a_worker_over_its_time_is_killed_and_replaced():
    pool = WorkerPool(1)
    try:
        spaces = bench_peers.hostile_fdps()["spaces"]
        t0 = time.monotonic()
        with pytest.raises(WorkerTimeout):
            pool.submit(check_fdp_job, spaces, "spaces", None, timeout=0.3).result(30)
        assert time.monotonic() - t0 < 10
        # the next job runs on a fresh worker
        assert pool.submit(check_fdp_job, fdp_blob("person.wrl"), "person", None, timeout=30).result(60) == ""
        assert pool.restarts == 1
    finally:
        pool.close()


def test_a_worker_out_of_memory_fails_there_and_the_pool_goes_on():
    pool = WorkerPool(1, memory=700 << 20)
    try:
        bomb = bench_peers.hostile_fdps()["pixels"]
        # 8192 x 8192 decoded without the pixel budget: 200 MB and more, beyond the worker's
        # address space once its imports are counted; it fails there, this process is untouched
        try:
            problem = pool.submit(check_fdp_job, bomb, "bomb", None, timeout=60).result(90)
        except WorkerError as exc:
            problem = str(exc)
        assert "MemoryError" in problem or "memory" in problem, problem
        assert pool.submit(check_fdp_job, fdp_blob("person.wrl"), "person", None, timeout=30).result(60) == ""
    finally:
        pool.close()


def test_input_errors_come_back_from_a_worker_as_input_errors():
    pool = WorkerPool(1)
    try:
        assert "not zlib data" in pool.submit(check_fdp_job, b"garbage", "g", None, timeout=30).result(60)
        with pytest.raises(ValueError):
            pool.submit(print, "x")                 # only the package's own functions run in a worker
    finally:
        pool.close()


# ---------------------------------------------------------------------- 2. pixels and memory
def test_the_pixel_budget_is_checked_from_the_header_at_the_server_and_a_receiver():
    bomb = bench_peers.hostile_fdps()["pixels"]

    async def main():
        srv, base = await _server()
        said = await bench_peers.send_header(base, "r", "evil", bomb, hold=5.0)
        errs = _errors(said)
        assert any("8192x8192" in e and "2048x2048" in e for e in errs), errs
        assert srv.stats["fdp_refused"] == 1
        # configurable: a server with a smaller budget refuses the astronaut's 1.0 Mpx photo
        small, base2 = await _server(max_image_pixels=256 * 256)
        errs = _errors(await bench_peers.send_header(base2, "r", "ann", fdp_blob("astronaut.json"), hold=5.0))
        assert any("256x256" in e for e in errs), errs
        await small.close()
        await srv.close()
    run(main())
    # a receiver (fed the same FDP by a server that let it through) refuses it too
    rx = Receiver(background=False)
    rx.feed(proto.joined(0, proto.SessionMeta("evil", 25.0, 1, 25, time.time(), "s"), bomb))
    h = rx.health("evil")
    assert not h.personalised and "8192x8192" in h.detail, h.detail
    rx = Receiver(background=False, max_image_pixels=256 * 256)
    rx.feed(proto.joined(0, proto.SessionMeta("ann", 25.0, 1, 25, time.time(), "s"), fdp_blob("astronaut.json")))
    assert "256x256" in rx.health("ann").detail


def test_a_receiver_reduces_textures_to_what_it_draws():
    rx = Receiver(background=False)
    rx.feed(proto.joined(0, proto.SessionMeta("ann", 25.0, 1, 25, time.time(), "s"), bench_peers.budget_fdp()))
    head, _, _ = rx.head_of("ann")
    assert rx.health("ann").personalised
    assert max(head.texture.atlas.shape[:2]) <= limits.MAX_RECEIVER_TEXTURE_SIDE


def test_memory_per_participant_stays_within_budget():
    """The largest FDP a header carries costs the server about one copy of it; a face
    at the pixel budget costs a receiving process its head and rig."""
    s = run(bench_peers.server_memory(2), timeout=600)
    assert s["joined"] == 2
    assert s["per_participant"] <= limits.MAX_SERVER_PARTICIPANT_BYTES / 2**20, s
    r = bench_peers.receiver_memory_in_process(2)
    assert r["personalised"] == 2, r
    assert r["per_participant"] <= limits.MAX_RECEIVER_PARTICIPANT_BYTES / 2**20, r


def test_a_face_over_the_receivers_memory_budget_is_refused():
    from mpeg4face.decoder.workers import personalise_job

    with pytest.raises(InputError, match="budget"):
        personalise_job(fdp_blob("astronaut.json"), "ann", None, 1024, 1 << 20)


# ---------------------------------------------------------------------- 3. the bus
class FakeBus:
    """A bus whose messages the test writes, and whose owner records it sets: what a
    process holding bus credentials could publish."""

    kind = "fake"
    max_message = None

    def __init__(self):
        self.on_message = None
        self.holders = {}
        self.published = []

    async def start(self, server_id, on_message):
        self.on_message = on_message
        return {}

    async def publish(self, room, name, message):
        self.published.append((room, name, message))

    async def claim(self, room, name, key_hash, alive):
        return True

    async def release(self, room, name, key_hash):
        pass

    async def release_owner(self, room, name, key_hash):
        pass

    def keep(self, room, name, header, gop):
        pass

    async def holder(self, room, name):
        return self.holders.get((room, name))

    async def close(self):
        pass


def _units(n=60):
    seq = speech()
    enc = LiveEncoder(seq.fps)
    out = []
    for i in range(n):
        au, _ = enc.encode(seq.frame_numbers[i], seq.masks[i], seq.values[i], seq.visemes[i], seq.expressions[i])
        out.append(proto.au(au.frame, au.payload, au.random_access))
    return out


def test_what_comes_from_the_bus_is_checked_as_a_socket_message():
    bus = FakeBus()
    good = "a1b2c3d4"                                # the other process that holds "bob"
    evil = "deadbeef"

    async def main():
        srv, base = await _server(bus=bus)
        ear = await Listener(base, "r", personalise=False).connected()
        stop = asyncio.Event()
        ann = await Sender(base, "r", "ann", fdp=fdp_blob("person_partial.json")).start(loop=True, stop=stop)
        assert await until(lambda: ear.rx.health("ann") is not None and ear.rx.health("ann").frames > 5)
        digest = ear.rx.fdp_digest("ann")
        # a legitimate remote sender: its header from the process that holds the name
        bus.holders[("r", "bob")] = good
        meta = proto.SessionMeta("bob", 25.0, 1, 25, time.time(), "s-bob")
        bus.on_message("r", "bob", good, proto.header(meta, fdp_blob("person.wrl")))
        assert await until(lambda: "bob" in ear.rx.names())
        for m in _units(10):
            bus.on_message("r", "bob", good, m)
        assert await until(lambda: ear.rx.health("bob").frames >= 10)
        refused = srv.stats["bus_refused"]
        # 1. "evil", whose FDP the socket path refuses (and who holds its name on the bus)
        bus.holders[("r", "evil")] = evil
        bus.on_message("r", "evil", evil, proto.header(proto.SessionMeta("evil", 25.0, 1, 25, time.time(), "e"),
                                                       b"\x78\x9c" + b"garbage"))
        # 2. 50 garbage access units, for bob from its own process and from another
        rng = np.random.default_rng(1)
        for i in range(50):
            junk = proto.au(100 + i, bytes(rng.integers(0, 256, 12, dtype=np.uint8)), bool(i % 2))
            bus.on_message("r", "bob", good if i % 2 else evil, junk)
        # 3. a session header under the name of a participant in the call, from a process
        #    that does not hold it (ann is this process's; bob is the other's)
        for victim in ("ann", "bob"):
            bus.on_message("r", victim, evil, proto.header(proto.SessionMeta(victim, 25.0, 1, 25, time.time(), "x"),
                                                           fdp_blob("astronaut.json")))
        # 4. a message that is no message, and names that are no names
        bus.on_message("r", "bob", good, b"\xff\x00")
        bus.on_message("../r", "bob", good, proto.keepalive())
        await asyncio.sleep(1.0)
        bus.on_message("r", "bob", good, proto.keepalive())      # bob's process keeps it alive
        await asyncio.sleep(0.5)
        assert "evil" not in ear.rx.names() and ear.rx.health("evil") is None
        assert ear.rx.fdp_digest("ann") == digest
        assert ear.rx.health("bob").damaged == 0 and ear.rx.health("ann").damaged == 0
        assert ear.rx.health("ann").lost == 0
        # evil's header, its 25 planes, the two impostors' headers, the two non-messages,
        # and of bob's 25 noise planes those that are no plane (some noise parses as one)
        assert srv.stats["bus_refused"] - refused >= 1 + 25 + 2 + 2 + 10
        assert srv.stats["au_refused"] >= 1
        ann_frames = ear.rx.health("ann").frames
        assert await until(lambda: ear.rx.health("ann").frames > ann_frames + 10)     # ann goes on
        # bob's own process may still say bye for it; nobody else can
        bus.on_message("r", "bob", good, proto.keepalive())
        bus.on_message("r", "bob", evil, proto.bye("gone"))
        await asyncio.sleep(0.2)
        assert "bob" in ear.rx.names()
        bus.on_message("r", "bob", good, proto.bye("gone"))
        assert await until(lambda: "bob" not in ear.rx.names())
        stop.set()
        await ann.finish()
        await ear.close()
        await srv.close()
    run(main())


def test_a_damaged_plane_is_never_relayed():
    """A sender's planes are decoded at the server: garbage that frames like an access
    unit is dropped there, so no receiver counts damage."""
    async def main():
        from websockets.asyncio.client import connect

        srv, base = await _server()
        ear = await Listener(base, "r").connected()
        ws = await connect(base + "/r/mal", compression=None)
        await ws.send(proto.hello(None, receive=False, send=True, key="k"))
        await ws.recv()
        await ws.send(proto.header(proto.SessionMeta("mal", 25.0, 1, 25, time.time(), "s"), b""))
        units = _units(40)
        rng = np.random.default_rng(3)
        for i, u in enumerate(units):
            await ws.send(u)
            if i % 4 == 3:                        # a plane-shaped frame of noise, random access or not
                await ws.send(proto.au(i, bytes(rng.integers(0, 256, 9, dtype=np.uint8)), bool(i % 8 == 3)))
        # every real plane arrives (the noise is dropped without losing the prediction state)
        assert await until(lambda: ear.rx.health("mal") is not None and ear.rx.health("mal").frames >= 40)
        await asyncio.sleep(0.3)
        h = ear.rx.health("mal")
        assert h.damaged == 0 and h.lost == 0, h
        assert srv.stats["au_refused"] >= 5
        await ws.close()
        await ear.close()
        await srv.close()
    run(main())


# ---------------------------------------------------------------------- 5. tokens and HTTP
def test_failed_tokens_are_throttled_per_address():
    from websockets.asyncio.client import connect

    async def guess(base, token, local="127.0.0.1"):
        try:
            async with connect(base + "/r", compression=None, open_timeout=5, local_addr=(local, 0)) as ws:
                await ws.send(proto.hello(token))
                m = await asyncio.wait_for(ws.recv(), 5)
                return proto.parse_server(m)
        except Exception:                            # noqa: BLE001 - closed after the error
            return None

    async def main():
        srv, base = await _server(token="right")
        said = []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2.0:
            said.append(await guess(base, "wrong"))
        checked = srv.stats["bad_token"]
        assert len(said) > 20 and checked <= 8, (len(said), checked)   # it was 510 guesses a second
        waits = [m.doc.get("error", "") for m in said if m is not None and m.kind == proto.ERROR]
        assert any("try again in" in w for w in waits)
        # the right token too waits out the address's backoff ...
        m = await guess(base, "right")
        assert m.kind == proto.ERROR and "try again in" in m.doc["error"]
        # ... while another address is not held up
        m = await guess(base, "right", local="127.0.0.2")
        assert m.kind == proto.WELCOME
        await srv.close()
    run(main())


def _http(port, request: bytes) -> bytes:
    with socket.create_connection(("127.0.0.1", port), 5) as s:
        s.sendall(request)
        out = b""
        s.settimeout(5)
        while True:
            try:
                chunk = s.recv(65536)
            except socket.timeout:
                break
            if not chunk:
                break
            out += chunk
    return out


def test_http_methods_other_than_get_and_head_get_405():
    async def main():
        srv = RoomServer(export=lambda head, rig: b"glb")
        port = await srv.start("127.0.0.1", 0)
        loop = asyncio.get_running_loop()
        get = await loop.run_in_executor(None, _http, port, b"GET /demo HTTP/1.1\r\nHost: x\r\n\r\n")
        assert get.startswith(b"HTTP/1.1 200"), get[:100]
        head_of, _, body = get.partition(b"\r\n\r\n")
        head = await loop.run_in_executor(None, _http, port, b"HEAD /demo HTTP/1.1\r\nHost: x\r\n\r\n")
        h_head, _, h_body = head.partition(b"\r\n\r\n")
        assert head.startswith(b"HTTP/1.1 200") and h_body == b"", head[:200]
        assert f"Content-Length: {len(body)}".encode() in h_head
        for req in (b"PUT /demo HTTP/1.1\r\nHost: x\r\n\r\n", b"DELETE /demo HTTP/1.1\r\nHost: x\r\n\r\n",
                    b"TRACE /demo HTTP/1.1\r\nHost: x\r\n\r\n", b"OPTIONS * HTTP/1.1\r\nHost: x\r\n\r\n",
                    b"POST /demo HTTP/1.1\r\nHost: x\r\nContent-Length: 5\r\n\r\nhello"):
            got = await loop.run_in_executor(None, _http, port, req)
            assert got.startswith(b"HTTP/1.1 405"), (req, got[:100])
            assert b"Allow: GET, HEAD" in got
        await srv.close()
    run(main())


# ---------------------------------------------------------------------- lost frames
def test_frames_never_shown_are_counted_across_a_reconnection():
    units = _units(30)
    meta = proto.SessionMeta("ann", 25.0, 1, 25, time.time(), "s")
    rx = Receiver(personalise=False)
    rx.feed(proto.joined(0, meta, b""))
    for u in units[:10]:
        rx.feed(proto.relayed_au(0, u))
    # the server went away; the new one (or a reconnection) announces ann again and goes
    # on from the next intra plane: frames 10.. before it were never shown
    rx.feed(proto.joined(0, meta, b""))
    rap = next(i for i in range(10, 30) if units[i][0] == proto.AU_RAP)
    for u in units[rap:]:
        rx.feed(proto.relayed_au(0, u))
    h = rx.health("ann")
    assert h.frames == 10 + 30 - rap
    assert h.lost == rap - 10, (h.lost, rap)


def test_a_face_personalised_once_is_shared_by_every_receiver_of_the_process():
    """A room dropped by the viewer and watched again, or a second window, does not
    personalise a face it has seen (a stricter pixel budget checks it again)."""
    blob = fdp_blob("person_partial.json")
    meta = proto.SessionMeta("ann", 25.0, 1, 25, time.time(), "s")
    first = Receiver(background=False)
    first.feed(proto.joined(0, meta, blob))
    assert first.health("ann").personalised
    second = Receiver(background=True)
    second.feed(proto.joined(0, meta, blob))
    assert second.health("ann").personalised                   # at once, without a job
    assert second.head_of("ann")[0] is first.head_of("ann")[0]
    strict = Receiver(background=False, max_image_pixels=1)
    strict.feed(proto.joined(0, meta, blob))
    assert strict.head_of("ann")[0] is not first.head_of("ann")[0]


def test_a_page_hello_nested_beyond_the_json_decoders_stack_is_refused():
    from mpeg4face.net.watch import page_hello

    assert page_hello("[" * 2000 + "]" * 2000) is None           # within the size limit
    assert page_hello('{"token": "t"}') == {"token": "t"}
