"""The live-call protocol's messages and the FDP's network form: round trips, and every
bound refused before anything is allocated."""
import json
import os
import struct
import zlib

import numpy as np
import pytest
from mpeg4face.decoder import limits
from mpeg4face.decoder.errors import InputError
from mpeg4face.decoder.fdp.definition import read_fdp
from mpeg4face.decoder.fdp.surface import Surface, check_surface
from mpeg4face.decoder.fdp.wire import pack_fdp, unpack_fdp
from mpeg4face.decoder.receiver import MessageSplitter
from mpeg4face.decoder.stream import protocol as proto

SAMPLES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "samples")
META = proto.SessionMeta("alice", 25.0, 2, 25, 1.8e9, "abc", {"client": "test"})


def test_every_message_round_trips():
    m = proto.parse_client(proto.hello("t0k", receive=True, send=True, key="k"))
    assert m.kind == proto.HELLO and m.doc["token"] == "t0k" and m.doc["send"] is True
    m = proto.parse_client(proto.header(META, b"blob"))
    assert m.kind == proto.HEADER and m.payload == b"blob" and m.meta == META
    m = proto.parse_client(proto.au(70000, b"\x80\x7f", True))
    assert m.kind == proto.AU_RAP and m.random_access and m.frame == 70000 & 0xFFFF and m.payload == b"\x80\x7f"
    assert proto.parse_client(proto.keepalive(12)).frame == 12 and proto.parse_client(proto.keepalive()).frame is None
    assert proto.parse_client(proto.bye("done")).doc["reason"] == "done"
    s = proto.parse_server(proto.welcome("r", "alice", "srv", {"a": 1}))
    assert s.kind == proto.WELCOME and s.doc["room"] == "r"
    s = proto.parse_server(proto.joined(3, META, b"xyz"))
    assert s.kind == proto.JOINED and s.slot == 3 and s.meta.fps == 25.0 and s.payload == b"xyz"
    s = proto.parse_server(proto.relayed_au(7, proto.au(5, b"\x01\x7f", False)))
    assert (s.kind, s.slot, s.frame, s.payload, s.random_access) == (proto.RELAYED_AU, 7, 5, b"\x01\x7f", False)
    s = proto.parse_server(proto.event(2, "bob", "timeout", "no data"))
    assert s.doc["event"] == "timeout" and s.slot == 2
    assert proto.parse_server(proto.error("nope", fatal=False)).doc == {"error": "nope", "fatal": False,
                                                                       "retry": False}
    assert proto.parse_server(proto.intra_request()).kind == proto.INTRA_REQUEST


def test_frame_numbers_unwrap_forward():
    assert proto.unwrap_frame(5, 65534) == 65541
    assert proto.unwrap_frame(65535, 65536) == 65535
    assert proto.unwrap_frame(100, 0) == 100


@pytest.mark.parametrize("data, words", [
    (b"", "empty"),
    (b"\x99abc", "unknown message kind"),
    (bytes([proto.HELLO]) + b'{"version": 2}', "protocol version"),
    (bytes([proto.HELLO]) + b'{"version": 1, "token": 5}', "token"),
    (bytes([proto.HELLO]) + b"[" * 200 + b"]" * 200, "nested"),
    (bytes([proto.HELLO]) + b"{" + b" " * (limits.MAX_CONTROL_BYTES + 1) + b"}", "bytes of JSON"),
    (bytes([proto.HELLO]) + b'{"version": NaN}', "not JSON"),
    (bytes([proto.HEADER]) + b"\x00\x00", "truncated"),
    (bytes([proto.HEADER]) + struct.pack(">I", 1 << 31) + b"{}", "declared"),
    (bytes([proto.HEADER]) + struct.pack(">I", 100) + b"{}", "past the end"),
    (proto.header(proto.SessionMeta("a b", 25.0)), "name"),
    (bytes([proto.HEADER]) + struct.pack(">I", 24) + b'{"name":"a","fps":1e400}xx', "fps"),
    (proto.header(proto.SessionMeta("al", 0.5)), "fps"),
    (bytes([proto.HEADER]) + struct.pack(">I", 419) + b'{"name":"a","fps":' + b"9" * 400 + b"}", "fps"),
    (proto.header(proto.SessionMeta("al", 25.0, quant=40)), "quant"),
    (proto.au(1, b"\x00" * (limits.MAX_AU_BYTES + 1), False), "access unit of"),
    (bytes([proto.AU, 0]), "truncated"),
    (bytes([proto.KEEPALIVE, 1, 2]), "keep-alive"),
    (bytes([proto.BYE]) + b"x" * 500, "bye"),
])
def test_malformed_client_messages_are_refused_clearly(data, words):
    with pytest.raises(proto.ProtocolError, match=words):
        proto.parse_client(data, "peer")


def test_malformed_server_messages_are_refused_clearly():
    for data in (bytes([proto.JOINED]), bytes([proto.EVENT, 1]) + b'{"name":"a","event":"exploded"}',
                 bytes([proto.WELCOME]) + b'{"version":99}', bytes([proto.INTRA_REQUEST, 0]),
                 bytes([proto.RELAYED_AU, 1, 0])):
        with pytest.raises(proto.ProtocolError):
            proto.parse_server(data)
    big = bytes([proto.KEEPALIVE]) + b"\x00" * limits.MAX_MESSAGE_BYTES
    with pytest.raises(proto.ProtocolError, match="at most"):
        proto.parse_server(big)


def test_a_byte_stream_splits_into_messages_and_a_huge_length_is_refused_before_buffering():
    msgs = [proto.keepalive(1), proto.au(3, b"\x80\x7f", True), proto.bye("x")]
    stream = b"".join(MessageSplitter.frame(m) for m in msgs)
    sp = MessageSplitter()
    got = []
    for i in range(0, len(stream), 3):
        got += sp.feed(stream[i:i + 3])
    assert got == msgs
    with pytest.raises(proto.ProtocolError, match="declared"):
        MessageSplitter().feed(struct.pack(">I", limits.MAX_MESSAGE_BYTES + 1) + b"x")


# ---------------------------------------------------------------------- the FDP's network form
@pytest.mark.parametrize("name", ["astronaut.json", "astronaut.wrl", "person.wrl", "person_partial.json"])
def test_an_fdp_travels_whole(name):
    fdp = read_fdp(os.path.join(SAMPLES, name))
    back = unpack_fdp(pack_fdp(fdp), "net")
    assert back.labels() == fdp.labels()
    for k in fdp.labels():
        assert np.allclose(back.points[k], fdp.points[k], atol=1e-9)
    assert set(back.texture_coords) == set(fdp.texture_coords)
    if fdp.texture is not None:
        assert np.array_equal(back.texture, fdp.texture)       # lossless
    assert (back.calibration_surface() is None) == (fdp.calibration_surface() is None)


def test_a_calibration_mesh_and_its_texture_travel(identities):
    idn = identities.make_identity(3)
    scan = identities.make_scan(idn, 3)
    fdp = identities.make_fdp(idn, 3)
    tri = np.asarray(scan.triangles)
    uv = np.random.default_rng(0).random((len(tri), 3, 2))
    fdp.calibration = check_surface(Surface(np.asarray(scan.positions, float), tri, uv, "scan.png", "scan.obj"))
    fdp.calibration_texture = (np.random.default_rng(1).random((32, 48, 3)) * 255).astype(np.uint8)
    back = unpack_fdp(pack_fdp(fdp), "net")
    s = back.calibration_surface()
    assert back.has_calibration_mesh() and s.textured
    assert np.allclose(s.positions, fdp.calibration.positions, atol=1e-4)
    assert np.array_equal(s.triangles, fdp.calibration.triangles)
    assert np.allclose(s.corner_uv, fdp.calibration.corner_uv, atol=1e-6)
    assert np.array_equal(back.calibration_texture, fdp.calibration_texture)


def _blob(*parts):
    return zlib.compress(b"".join(struct.pack(">BI", k, len(d)) + d for k, d in parts))


POINTS = json.dumps({"feature_points": {"2.1": [0, -1, 0], "3.5": [0.3, 0.5, 0], "3.6": [-0.3, 0.5, 0],
                                        "9.3": [0, 0, 0.3], "11.1": [0, 1.2, 0.1]}}).encode()


@pytest.mark.parametrize("blob, words", [
    (b"not zlib", "not zlib"),
    (zlib.compress(b"\x00" * (limits.MAX_FDP_WIRE_BYTES + 10)), "inflates beyond"),
    (zlib.compress(b"\x01\x00\x00")[:-3], "truncated"),
    (_blob((9, b"x")), "unknown part"),
    (_blob((1, POINTS), (1, POINTS)), "twice"),
    (zlib.compress(struct.pack(">BI", 1, 1 << 30) + b"{}"), "at most"),
    (zlib.compress(struct.pack(">BI", 1, 100) + b"{}"), "past the end"),
    (_blob((2, b"png?")), "no feature points"),
    (_blob((1, b"\xff\xfe")), "UTF-8"),
    (_blob((1, b"[1, 2]")), "JSON object"),
    (_blob((1, POINTS), (2, b"\x89PNG garbage")), "without texture coordinates"),
    (_blob((1, POINTS), (3, struct.pack(">IIB", 10 ** 8, 1, 0))), "at most"),
    (_blob((1, POINTS), (3, struct.pack(">IIB", 3, 1, 0) + b"\x00" * 10)), "not the"),
    (_blob((1, POINTS), (3, struct.pack(">IIB", 3, 1, 2))), "textured flag"),
    (_blob((1, POINTS), (3, struct.pack(">IIB", 3, 1, 0) + np.array([0, 0, 0, 1, 0, 0, 0, 1, 0], ">f8").tobytes()
                          + np.array([0, 1, 7], ">u4").tobytes())), "does not exist"),
    (_blob((1, POINTS), (4, b"x")), "without a calibration mesh"),
])
def test_hostile_fdp_blobs_are_refused(blob, words):
    with pytest.raises(InputError, match=words) as err:
        unpack_fdp(blob, "the FDP of mallory")
    assert "mallory" in str(err.value)


def test_a_network_fdp_meets_the_image_limits():
    from PIL import Image
    import io

    big = io.BytesIO()
    Image.new("RGB", (limits.MAX_IMAGE_SIDE + 1, 8)).save(big, format="PNG")
    doc = json.loads(POINTS)
    doc["texture"] = {"coords": {"2.1": [0.5, 0.5]}}
    with pytest.raises(InputError, match="per side"):
        unpack_fdp(_blob((1, json.dumps(doc).encode()), (2, big.getvalue())), "net")
