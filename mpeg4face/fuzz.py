"""Fuzzing every parser: ``mpeg4face bench --fuzz N`` (seeded and reproducible).

For each parser, ``N`` inputs are made from a corpus of valid ones (the bundled samples
and inputs generated here) by mutations that a hostile sender would try: flipped bits,
random, repeated, deleted and spliced bytes, truncation, deep nesting, huge and strange
numbers, megabyte lines, long digit runs, NUL bytes, DEF/USE chains, random grammar
tokens.  Every input must end in a result or a clean :class:`InputError`; anything else
(another exception, an input slower than :data:`SLOW_S`, a result with NaN, frames out
of order, a streaming decoder that disagrees with the file decoder) is a failure, and
the input is saved with its seed so that ``--fuzz-replay FILE`` reproduces it.

Each parser runs in its own process (two at a time), so its peak memory is its own.

Parsers: ``fap`` (ASCII .fap), ``fba-file`` (the FBA bitstream, strict and with
resync), ``fba-stream`` (:class:`FbaStreamDecoder` at random chunkings, checked against
the file decoder), ``fdp-text``, ``fdp-json``, ``fdp-vrml`` (:func:`parse_fdp`; the
mutations cross the forms), ``fdp-files`` (:func:`read_fdp` on files that name a
calibration mesh, a photo and a material library), ``obj`` and ``vrml-surface``
(calibration meshes); and the network: ``net-client`` (what the room server parses
from a peer), ``net-receiver`` (a :class:`~.decoder.receiver.Receiver` fed a
length-prefixed stream of server messages: headers, access units, events; every view
it then gives must be finite) and ``fdp-wire`` (an FDP blob from a session header);
both ``net-`` targets also take runs of bus messages (what a process with the bus's
credentials could publish: :mod:`.fuzz_bus`, through the server's bus handler to a
receiver), and ``fdp-wire`` also runs the server's FDP check with the pixel budget;
with the track extra, ``video`` (a video file tracked by :func:`~.encoder.track.track_video`:
damaged MP4 boxes, frames and headers must give a clean error or finite FAPs).
"""
from __future__ import annotations

import json
import os
import random
import resource
import signal
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

PARSERS = ("fap", "fba-file", "fba-stream", "fdp-text", "fdp-json", "fdp-vrml", "fdp-files", "obj", "vrml-surface",
           "net-client", "net-receiver", "fdp-wire", "arkit-csv", "vmc-datagram", "viewer-page")
# the tracker's video input, with the track extra (MediaPipe, OpenCV)
if __import__("importlib").util.find_spec("mediapipe") is not None:
    PARSERS += ("video",)
#: an input slower than this is a failure
SLOW_S = 1.0
#: text inputs are kept below this size (a megabyte line fits)
MAX_INPUT = 3 << 19
#: binary FBA inputs below this (30 s of a 2 kbit/s stream, up to 2,000 frames; the
#: decoder's cost is linear, about 12,000 frames a second, and each input is decoded by
#: the file decoder and the streaming one)
MAX_FBA_INPUT = 8 << 10
#: network inputs below this (a session of a few hundred messages; a header's FDP)
MAX_NET_INPUT = 64 << 10
#: video inputs below this (a few frames of a small MP4)
MAX_VIDEO_INPUT = 128 << 10
#: a live stream is fed in at most this many chunks (a million one-byte chunks would
#: measure the Python call, not the decoder: a network reader hands over what arrived)
MAX_CHUNKS = 20_000
#: an input still running after this long is stopped and reported as a hang
HANG_S = 20

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# ----------------------------------------------------------------------------- the corpus
def _corpus(parser: str) -> list[bytes]:
    """Valid inputs for one parser (generated, plus the bundled samples where present)."""
    from .decoder.face import tables
    from .decoder.fdp.definition import FaceDefinition, format_fdp_json, format_fdp_text, format_fdp_vrml
    from .decoder.stream.bitstream import encode_fba
    from .decoder.stream.fap_file import FapSequence, format_fap

    rng = np.random.default_rng(1)
    samples = os.path.join(_ROOT, "samples")
    out: list[bytes] = []
    if parser == "viewer-page":
        # an HTTP path (the first line) and a page's hello (the rest)
        return [b"/r\n{}", b"/r/alice?x=1\n{\"token\": \"s3cret\", \"version\": 1}",
                b"/.static/three/three.module.js\n{\"token\": null}", b"/.glb/0123456789abcdef.glb?token=t\n{}",
                b"/\n[]"]
    if parser == "vmc-datagram":
        from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
        from pythonosc.osc_message_builder import OscMessageBuilder

        def msg(address, *args):
            b = OscMessageBuilder(address=address)
            for a in args:
                b.add_arg(a)
            return b.build()

        bundle = OscBundleBuilder(IMMEDIATELY)
        for name, v in (("jawOpen", 0.6), ("EyeBlinkLeft", 1.0), ("mouthSmileRight", 0.3)):
            bundle.add_content(msg("/VMC/Ext/Blend/Val", name, v))
        bundle.add_content(msg("/VMC/Ext/Blend/Apply"))
        import struct

        nested = bundle.build()
        for _ in range(3):
            outer = OscBundleBuilder(IMMEDIATELY)
            outer.add_content(nested)
            nested = outer.build()
        apply = msg("/VMC/Ext/Blend/Apply").dgram
        return [msg("/VMC/Ext/Blend/Val", "jawOpen", 0.5).dgram, apply, bundle.build().dgram, nested.dgram,
                # the reproducers' family: a bundle element of -4 bytes (it hung python-osc's
                # parser), of 0, of an odd size, of more than is left
                b"#bundle\x00" + b"\x00" * 8 + struct.pack(">i", -4),
                b"#bundle\x00" + b"\x00" * 8 + struct.pack(">i", len(apply)) + apply + struct.pack(">i", 0),
                b"#bundle\x00" + b"\x00" * 8 + struct.pack(">i", len(apply) - 2) + apply,
                b"#bundle\x00" + b"\x00" * 8 + struct.pack(">i", 1 << 20) + apply,
                b"#bundle\x00" + b"\x00" * 8 + (struct.pack(">i", 4) + b"/\x00\x00\x00") * 300]
    if parser == "arkit-csv":
        path = os.path.join(samples, "arkit_sample.csv")
        with open(path, "rb") as fh:
            lines = fh.read().splitlines()
        return [b"\n".join(lines[:40]) + b"\n", b"\n".join(lines[:1] + lines[60:70]) + b"\n"]
    if parser in ("fap", "fba-file", "fba-stream"):
        seqs = []
        for name in ("smile", "blink", "speech", "look_around", "head_turn"):
            path = os.path.join(samples, f"{name}.fap")
            if os.path.exists(path):
                from .decoder.stream.fap_file import read_fap

                seqs.append(_head(read_fap(path), 30))
        seq = FapSequence.empty(25.0, "fuzz", 12)
        seq.masks[:, [0, 1, 2, 3, 18, 19, 47]] = True
        seq.visemes[:] = [3, 7, 40, 0]
        seq.expressions[:] = [1, 30, 2, 20, 0, 0]
        seq.values[:, 2] = rng.integers(-300, 300, 12)
        seq.values[:, 47] = rng.integers(-20000, 20000, 12)
        seq.values[:, 0], seq.values[:, 1] = 40, 30
        seqs.append(seq)
        if parser == "fap":
            out = [format_fap(s).encode("latin-1") for s in seqs]
            out.append(b"2.1 greta 25 1\n" + b" ".join([b"1"] + [b"0"] * 67 + [b"0"]) + b"\n0 3\n")
        else:
            for s in seqs:
                short = _head(s, 40)
                for quant, every in ((1, 10), (4, 5), (2, 25)):
                    out.append(encode_fba(short, quant=quant, intra_every=every).data)
        return out
    if parser.startswith("net-") or parser == "fdp-wire":
        return _net_corpus(parser)
    if parser == "video":
        return _video_corpus()
    labels = tables.feature_point_labels()
    fps = {k: rng.normal(0, 50, 3) for k in labels[: 40]}
    fdp = FaceDefinition(fps)
    if parser == "fdp-text":
        out = [format_fdp_text(fdp).encode(), b"1.0 visage 0 0 0 0 0 0\n2.1 1 2 3\n2.2 4 5 6\nNUL 2\n1 1 1\n2 2 2\n"
               b"9.3 0 0 1\n12.1 0 0 0\n3.5 1 1 1\n"]
    elif parser == "fdp-json":
        doc = json.loads(format_fdp_json(fdp))
        doc["texture"] = {"image": "face.png", "coords": {"2.1": [0.5, 0.5], "9.3": [0.4, 0.6]}, "orthographic": False}
        doc["calibration_mesh"] = "scan.obj"
        looked = json.loads(format_fdp_json(fdp))
        looked["look"] = {"hair": "short04", "hair_color": "#a05a2c", "eyebrows": "eyebrow006", "eyelashes": "none"}
        out = [format_fdp_json(fdp).encode(), json.dumps(doc).encode(), json.dumps(looked).encode()]
    elif parser == "fdp-files":
        doc = json.loads(format_fdp_json(fdp))
        doc["texture"] = {"image": "face.png", "coords": {labels[0]: [0.5, 0.5], labels[1]: [0.4, 0.6],
                                                          labels[2]: [0.6, 0.4], labels[3]: [0.3, 0.3]}}
        out = [json.dumps(doc).encode()]
        doc = json.loads(format_fdp_json(fdp))
        doc["calibration_mesh"] = "scan.obj"
        out.append(json.dumps(doc).encode())
        out.append(format_fdp_vrml(fdp).replace("  useOrthoTexture FALSE\n", "  faceSceneGraph [ " + _small_scene()
                                                + " ]\n  useOrthoTexture FALSE\n").replace("s.png", "face.png").encode())
        # a JSON substitute model and its scene graph file (after SCENE_SPLIT), with a stray
        # "]" between two nodes (read from files it was accepted; over the wire, refused)
        doc = json.loads(format_fdp_json(fdp))
        doc["face_scene_graph"] = "scene.wrl"
        doc["face_def_tables"] = [{"fap": 3, "meshes": [{"node": "QM", "interval_borders": [-100, 0, 100],
                                                         "coord_index": [0, 1], "displacements": [[0, 1, 0]] * 4}]},
                                  {"fap": 49, "transforms": [{"node": "B", "field": "rotation",
                                                              "rotation": [0, 1, 0, 1]}]}]
        scene = _SUBSTITUTE[_SUBSTITUTE.index("[") + 1:_SUBSTITUTE.index("faceDefTables")].rsplit("]", 1)[0]
        out.append(json.dumps(doc).encode() + SCENE_SPLIT + b"#VRML V2.0 utf8\n" + scene.encode())
        out.append(json.dumps(doc).encode() + SCENE_SPLIT + b"#VRML V2.0 utf8\n"
                   + scene.replace("DEF B Transform", "] DEF B Transform").encode())
        out.append(json.dumps(doc).encode() + SCENE_SPLIT + b"#VRML V2.0 utf8\n[ " + scene.encode() + b" ]")
        # Xface's XML FDP in UTF-16, and after a long comment (refused with its own reason)
        xface = ('<?xml version="1.0" encoding="UTF-16"?>\n<xfdp>\n <head><fapu ENS0="51" ES0="69" IRISD0="16" '
                 'MNS0="30" MW0="50"/></head>\n <fdp affects="alice.wrl_3" index="2395" name="2.1"></fdp>\n</xfdp>\n')
        out.append(b"\xff\xfe" + xface.encode("utf-16-le"))
        out.append(xface.replace("\n<xfdp>", "\n<!--" + "x" * 70_000 + "-->\n<xfdp>").encode())
    elif parser == "fdp-vrml":
        out = [format_fdp_vrml(fdp).encode()]
        for name in ("person.wrl", "astronaut.wrl"):
            path = os.path.join(samples, name)
            if os.path.exists(path):
                with open(path, "rb") as fh:
                    out.append(fh.read())
        out.append(format_fdp_vrml(fdp).replace("  useOrthoTexture FALSE\n", "  faceSceneGraph [ " + _small_scene()
                                                + " ]\n  useOrthoTexture FALSE\n").encode())
        out.append(format_fdp_vrml(fdp).replace("  useOrthoTexture FALSE\n", _SUBSTITUTE).encode() + _FIT)
        # the reproducers' families: a substitute vertex far out (1e100 was accepted and
        # overflowed the float32 pose; 1e11 is within the bound), Transforms that scale and
        # move it far, a stray "]" in the scene graph, a run of quotes
        for old_text, new_text in (("-1 1 0 ]", "-1 1 1e100 ]"), ("-1 1 0 ]", "-1 1 1e11 ]"),
                                   ("translation 0 0 -2", "translation 0 0 -2e12 scale 1e6 1e6 1e6"),
                                   ("DEF B Transform", "] DEF B Transform"),
                                   ("DEF B Transform", '"' * 50_000 + " DEF B Transform")):
            out.append(format_fdp_vrml(fdp).replace("  useOrthoTexture FALSE\n",
                                                    _SUBSTITUTE.replace(old_text, new_text, 1)).encode())
    elif parser == "obj":
        out = [_tetra_obj(), _tetra_obj(uv=True), b"o x\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf -4 -3 -2\nf 1//1 2//1 4//1\n"
               b"g y\nf 2 3 4\nf 1 4 3\n"]
    elif parser == "vrml-surface":
        out = [("#VRML V2.0 utf8\n" + _small_scene()).encode(), ("#VRML V2.0 utf8\n[ " + _small_scene() + " ]").encode(),
               ("#VRML V2.0 utf8\n" + _small_scene().replace("Group {", "] Group {")).encode(),
               ("#VRML V2.0 utf8\n" + _small_scene().replace("0 0 1 ]", "0 0 1e100 ]")).encode()]
    return out


def _net_corpus(parser: str) -> list[bytes]:
    import struct
    import zlib

    from .decoder.receiver import MessageSplitter
    from .decoder.stream import protocol as proto
    from .decoder.stream.fap_file import read_fap
    from .decoder.stream.live import LiveEncoder

    seq = _head(read_fap(os.path.join(_ROOT, "samples", "speech.fap")), 30)
    enc = LiveEncoder(seq.fps, intra_every=10)
    units = [enc.encode(seq.frame_numbers[i], seq.masks[i], seq.values[i], seq.visemes[i], seq.expressions[i])[0]
             for i in range(len(seq))]
    meta = proto.SessionMeta("alice", seq.fps, 1, 10, 1.8e9, "s1")
    points = json.dumps({"feature_points": {"2.1": [0, -1, 0], "3.5": [0.3, 0.5, 0], "3.6": [-0.3, 0.5, 0],
                                            "9.3": [0, 0, 0.3], "11.1": [0, 1.2, 0.1]}}).encode()
    raw = struct.pack(">BI", 1, len(points)) + points
    if parser == "fdp-wire":
        mesh = struct.pack(">IIB", 4, 2, 0) + np.array([0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1], ">f8").tobytes() \
            + np.array([0, 1, 2, 0, 2, 3], ">u4").tobytes()
        looked = json.dumps({"feature_points": {"2.1": [0, -1, 0], "3.5": [0.3, 0.5, 0], "3.6": [-0.3, 0.5, 0]},
                             "look": {"hair": "short02", "hair_color": "#3a2718"}}).encode()
        return [raw, raw + struct.pack(">BI", 3, len(mesh)) + mesh, _substitute_blob(points),
                struct.pack(">BI", 1, len(looked)) + looked]
    if parser.startswith("net-"):
        from . import fuzz_bus

        bus = [BUS_MARK + c for c in fuzz_bus.corpus()]
    if parser == "net-client":
        return bus + [proto.hello("t", True, True, "k"), proto.header(meta, zlib.compress(raw)),
                *(proto.au(u.frame, u.payload, u.random_access) for u in units[:12]), proto.keepalive(3),
                proto.bye("x")]
    session = [proto.welcome("r", None, "srv", {}), proto.joined(0, meta, b""),
               proto.joined(1, proto.SessionMeta("bob", 25.0, 1, 10, 1.8e9, "s2"), b"")]
    for u in units:
        for slot in (0, 1):
            session.append(proto.relayed_au(slot, proto.au(u.frame, u.payload, u.random_access)))
    session += [proto.event(1, "bob", "left"), proto.keepalive(), proto.error("x", False)]
    return bus + [b"".join(MessageSplitter.frame(m) for m in session)]


def _video_corpus() -> list[bytes]:
    """Two short MP4s: the astronaut photo (a face: tracked) and a grey one (no face)."""
    import tempfile

    from PIL import Image

    from .render.video import VideoWriter

    face = np.asarray(Image.open(os.path.join(_ROOT, "samples", "astronaut.png")).convert("RGB").resize((160, 160)))
    out = []
    with tempfile.TemporaryDirectory() as folder:
        for frames in ([face] * 6, [np.full((64, 64, 3), 120, np.uint8)] * 3):
            path = os.path.join(folder, "v.mp4")
            with VideoWriter(path, frames[0].shape[1::-1], 25.0) as v:
                for f in frames:
                    v.write(f)
            with open(path, "rb") as fh:
                out.append(fh.read())
    return out


def _head(seq, n):
    from .decoder.stream.fap_file import FapSequence

    n = min(n, len(seq))
    return FapSequence(seq.version, seq.name, seq.fps, seq.masks[:n].copy(), seq.values[:n].copy(),
                       seq.visemes[:n].copy(), seq.expressions[:n].copy(), seq.frame_numbers[:n].copy())


def _tetra_obj(uv: bool = False) -> bytes:
    t = "mtllib m.mtl\nvt 0 0\nvt 1 0\nvt 0 1\n" if uv else ""
    f = ["1/1 3/3 2/2", "1/1 2/2 4/3", "2/2 3/3 4/1", "1/1 4/3 3/2"] if uv else ["1 3 2", "1 2 4", "2 3 4", "1 4 3"]
    return ("# tetra\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n" + t + "".join(f"f {x}\n" for x in f)).encode()


def _small_scene() -> str:
    return ("DEF T Transform { translation 0 1 0 rotation 0 1 0 0.5 scale 2 2 2 children [ "
            "Shape { appearance Appearance { texture ImageTexture { url [ \"s.png\" ] } } "
            "geometry DEF F IndexedFaceSet { coord Coordinate { point [ 0 0 0, 1 0 0, 0 1 0, 0 0 1 ] } "
            "coordIndex [ 0 2 1 -1, 0 1 3 -1, 1 2 3 -1, 0 3 2 -1 ] "
            "texCoord TextureCoordinate { point [ 0 0, 1 0, 0 1, 1 1 ] } } } ] } "
            "Group { children [ USE T ] }")


# ----------------------------------------------------------------------------- mutations
_TOKENS = {
    "fap": [b"0", b"1", b"-1", b"2.1", b"25", b"#", b"\t", b"\r\n", b"99999999999", b"1e300", b"-0", b"nan", b"inf",
            b"0x10", b" 1" * 70],
    "fba": [b"\x00\x00\x01\xba", b"\x00\x00\x01\xbb", b"\x00\x00\x01\xb1", b"\x00\x00\x01", b"\xff" * 4, b"\x00" * 6],
    "fdp": [b"FDP {", b"}", b"[", b"]", b"{", b"featurePointsCoord", b"Coordinate", b"point", b"textureCoord",
            b"TextureCoordinate", b"faceSceneGraph", b"DEF A", b"USE A", b"NULL", b"useOrthoTexture TRUE", b"-10000",
            b"\"", b"\\", b",", b"#", b"2.1", b"11.6", b" 2.1", b"12.1", b"NUL 3", b"NLL -5", b"1e999", b"nan",
            b"\"feature_points\"", b":", b"null", b"true", b"<xfdp>", b"<?xml version='1.0'?>", b"IndexedFaceSet {",
            b"coordIndex [", b"-1", b"Transform {", b"children [", b"Group {", b"Shape {", b"geometry",
            b"faceDefTables [", b"FaceDefTables {", b"fapID 2", b"highLevelSelect 99", b"FaceDefMesh {",
            b"faceSceneGraphNode USE QM", b"intervalBorders [ 0 1e9 ]", b"displacements [", b"FaceDefTransform {",
            b"fieldId 2", b"rotationDef 0 0 0 1e30", b"FIT {", b"Graph [ 0 0 ]", b"numeratorExp [ 15 15", b"-1 -1",
            b"<!--", b"-->", b"<!DOCTYPE xfdp [", b"]>", b"\xff\xfe<\x00", b"1e100", b"scale 1e6 1e6 1e6",
            b"\"look\"", b"\"hair\"", b"\"hair_color\"", b"\"short02\"", b"\"none\"", b"\"#a05a2c\"", b"\"#zz\""],
    "net": [bytes([k]) for k in (1, 2, 4, 5, 0x11, 0x12, 0x13, 0x14, 0x15, 0x20, 0x21, 0x30, 0x31)]
           + [b"\x00\x00\x00\x05", b"\xff\xff\xff\xff", b"\x00\x00\x10\x00", b'{"version": 1}', b'"fps": 1e999',
              b'"name": "../x"', b"\x80\x7f", b"\x00" * 23],
    "video": [b"ftyp", b"moov", b"mdat", b"trak", b"stsz", b"avc1", b"\x00\x00\x00\x00", b"\xff\xff\xff\xff",
              b"\x00\x00\x00\x01", b"\x00\x00\x01"],
    "obj": [b"v", b"vt", b"vn", b"f", b"g", b"o", b"mtllib", b"usemtl", b"/", b"//", b"-1", b"0", b"1e400", b"nan",
            b"\n", b"#", b"99999999999999999999", b"1/1/1"],
}


def _family(parser: str) -> str:
    if parser.startswith("net-") or parser == "fdp-wire":
        return "net"
    if parser == "video":
        return "video"
    return "fba" if parser.startswith("fba") else "obj" if parser == "obj" else "fap" if parser == "fap" else "fdp"


def mutate(data: bytes, rng: random.Random, parser: str, corpus: list[bytes]) -> bytes:
    """One hostile variant of ``data`` (a few mutations, one of them perhaps structural)."""
    b = bytearray(data)
    tokens = _TOKENS[_family(parser)]
    for _ in range(rng.choice((1, 1, 2, 3, 5))):
        op = rng.randrange(16)
        n = len(b)
        at = rng.randrange(n + 1) if n else 0
        if op == 0 and n:                                   # flip bits
            for _ in range(rng.randrange(1, 9)):
                k = rng.randrange(n)
                b[k] ^= 1 << rng.randrange(8)
        elif op == 1 and n:                                 # random bytes in place
            for _ in range(rng.randrange(1, 9)):
                b[rng.randrange(n)] = rng.randrange(256)
        elif op == 2:                                       # insert random bytes
            b[at:at] = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 64)))
        elif op == 3 and n:                                 # delete a run
            del b[at:at + rng.randrange(1, 64)]
        elif op == 4 and n:                                 # truncate
            del b[rng.randrange(n):]
        elif op == 5 and n:                                 # duplicate a chunk many times
            k = rng.randrange(n)
            chunk = b[k:k + rng.randrange(1, 40)]
            b[at:at] = chunk * rng.choice((2, 10, 100, 1000))
        elif op == 6:                                       # a grammar token
            b[at:at] = rng.choice(tokens) + b" "
        elif op == 7:                                       # deep nesting
            depth = rng.choice((50, 200, 1000, 5000, 20000))
            if _family(parser) == "fdp" and rng.random() < 0.5:
                opener, closer = b"Group { children [ ", b" ] }"
            else:
                opener, closer = rng.choice(((b"[", b"]"), (b"{", b"}"), (b"[ ", b" ]"), (b'{"a": ', b"}")))
            b[at:at] = opener * depth + (closer * depth if rng.random() < 0.7 else b"")
        elif op == 8:                                       # huge and strange numbers
            b[at:at] = rng.choice((b"1" * rng.choice((20, 400, 4301, 100000)), b"1e99999", b"-1e-99999", b"1e308",
                                   b"0x" + b"f" * rng.choice((200, 300, 2000)), b"-0.0", b"NaN", b"Infinity", b".5", b"5.", b"1.2.3", b"+-1"))
        elif op == 9:                                       # a megabyte line
            b[at:at] = rng.choice((b"1 ", b"a", b"9", b"[", b" ")) * rng.choice((10000, 300000, 1 << 20))
        elif op == 10:                                      # a long digit run that is not a number
            b[at:at] = b"9" * rng.choice((1000, 20000, 200000)) + rng.choice((b"x", b".", b"e", b"e+"))
        elif op == 11:                                      # NUL and control bytes, other encodings
            b[at:at] = rng.choice((b"\x00", b"\r", b"\x1a", b"\xef\xbb\xbf", b"\xff\xfe", "é".encode("latin-1")))
        elif op == 12 and corpus:                           # splice with another input
            other = rng.choice(corpus)
            k = rng.randrange(len(other) + 1)
            b = b[:at] + bytearray(other[k:k + rng.randrange(1, 2000)]) + b[at:]
        elif op == 13 and _family(parser) == "fdp":         # DEF/USE chains
            depth = rng.choice((10, 22, 30, 500))
            chain = "DEF L0 Shape { geometry IndexedFaceSet { coord Coordinate { point [ 0 0 0, 1 0 0, 0 1 0 ] } " \
                    "coordIndex [ 0 1 2 -1 ] } } " + " ".join(
                        f"DEF L{k} Group {{ children [ USE L{k - 1} USE L{k - 1} ] }}" for k in range(1, depth))
            b[at:at] = chain.encode()
        elif op == 14 and n:                                # swap two chunks
            k = rng.randrange(n)
            j = rng.randrange(n)
            a, c = b[k:k + 30], b[j:j + 30]
            b[k:k + 30], b[j:j + 30] = c, a
        elif op == 15:                                      # quotes and escapes
            b[at:at] = rng.choice((b'"', b'\\"', b'"\\', b'"' * 1000, b'\\' * 1001 + b'"'))
        limit = MAX_FBA_INPUT if parser.startswith("fba") else MAX_NET_INPUT if _family(parser) == "net" \
            else MAX_VIDEO_INPUT if parser == "video" else MAX_INPUT
        if len(b) > limit:
            del b[limit:]
    return bytes(b)


# ----------------------------------------------------------------------------- the targets
class Failure(Exception):
    """An input broke a rule (not an exception of the parser itself)."""


def run_one(parser: str, data: bytes, rng: random.Random) -> str:
    """Feed one input; returns "ok" or "error" (a clean InputError); raises on anything
    else."""
    from .decoder.errors import InputError

    try:
        _TARGETS[parser](data, rng)
        return "ok"
    except InputError as exc:
        text = str(exc)
        if "\n" in text.strip() or not text.strip():
            raise Failure(f"an error message that is not one line: {text!r}") from None
        return "error"


def _fap(data, rng):
    from .decoder.stream.fap_file import parse_fap_bytes

    seq = parse_fap_bytes(data, "fuzz.fap")
    _finite_sequence(seq)


def _vmc_datagram(data, rng):
    from .encoder.vmc import VmcFaces

    faces = VmcFaces()
    faces.feed(data)
    faces.feed(data)
    if not np.all(np.isfinite(faces.latest())) or np.abs(faces.latest()).max() > 1:
        raise Failure("a face with coefficients that are not finite or beyond 0..1")


_VIEWER = []


def _viewer_page(data, rng):
    """The browser viewer's two inputs from a page: the HTTP path it asks for and its
    hello (net/watch.py)."""
    import collections

    from .net import watch

    if not _VIEWER:
        class Server:
            token, id, stats = "s3cret", "fuzz", collections.Counter()
        _VIEWER.append(watch.WatchGateway(Server(), None))
    gateway = _VIEWER[0]
    line, _, rest = data.partition(b"\n")
    path, _, query = line.decode("latin-1").partition("?")
    status, ctype, body = gateway.http(path, query)
    if status not in (200, 403, 404) or not isinstance(body, bytes) or not ctype:
        raise Failure(f"an HTTP answer that is not one: {status} {ctype!r}")
    hello = watch.page_hello(rest.decode("utf-8", errors="replace"))
    if hello is not None and not isinstance(hello, dict):
        raise Failure("a hello that is not a JSON object")
    if hello is not None:
        gateway.token_ok(hello.get("token"))


def _arkit_csv(data, rng):
    from .encoder.arkit import parse_arkit_csv

    seq = parse_arkit_csv(data.decode("utf-8", errors="replace"), "fuzz.csv")
    _finite_sequence(seq)


def _fba_file(data, rng):
    from .decoder.errors import InputError
    from .decoder.stream.bitstream import decode_fba

    try:
        seq, _ = decode_fba(data, "fuzz.fba")
        _finite_sequence(seq, increasing=True)
    except InputError:
        pass
    seq, _ = decode_fba(data, "fuzz.fba", resync=True)
    _finite_sequence(seq, increasing=True)


def _fba_stream(data, rng):
    from .decoder.errors import InputError
    from .decoder.stream.bitstream import FbaStreamDecoder, decode_fba

    try:
        ref, _ = decode_fba(data, "fuzz.fba", resync=True)
    except InputError:
        ref = None
    dec = FbaStreamDecoder("fuzz.fba")
    parts, i = [], 0
    top = max(rng.choice((2, 8, 64, 1000, 1 << 20)), 2 * len(data) // MAX_CHUNKS + 1)
    while i < len(data):
        k = rng.randrange(1, top + 1)
        got = dec.feed(data[i:i + k])
        if len(got):
            parts.append(got)
        i += k
    parts.append(dec.close())
    nums = np.concatenate([p.frame_numbers for p in parts])
    vals = np.concatenate([p.values for p in parts])
    if np.any(np.diff(nums) <= 0):
        raise Failure("the streaming decoder gave frames out of order")
    if ref is not None:
        for key in ("masks", "visemes", "expressions"):
            if not np.array_equal(np.concatenate([getattr(p, key) for p in parts]), getattr(ref, key)):
                raise Failure(f"the streaming decoder and the file decoder disagree ({key})")
    if ref is not None and not (np.array_equal(nums, ref.frame_numbers) and np.array_equal(vals, ref.values)):
        raise Failure("the streaming decoder and the file decoder disagree")
    if ref is None and len(nums):
        raise Failure("the streaming decoder found frames the file decoder did not")


def _finite_sequence(seq, increasing: bool = False):
    if len(seq) and increasing and np.any(np.diff(seq.frame_numbers) <= 0):
        raise Failure("frame numbers out of order")
    if not np.all(np.isfinite(seq.values)):
        raise Failure("a FAP value that is not finite")


#: a substitute model (a quad and a cube in a Transform, with Face Animation Tables) and a FIT
_SUBSTITUTE = """  faceSceneGraph [ DEF Q Shape { geometry DEF QM IndexedFaceSet {
      coord Coordinate { point [ -1 -1 0, 1 -1 0, 1 1 0, -1 1 0 ] } coordIndex [ 0 1 2 3 -1 ] } }
    DEF B Transform { translation 0 0 -2 children [ Shape { geometry IndexedFaceSet {
      coord Coordinate { point [ 0 0 0, 1 0 0, 0 1 0, 0 0 1 ] } coordIndex [ 0 2 1 -1 0 1 3 -1 1 2 3 -1 0 3 2 -1 ]
    } } ] } ]
  faceDefTables [
    FaceDefTables { fapID 3 faceDefMesh [ FaceDefMesh { faceSceneGraphNode USE QM
      intervalBorders [ -100 0 100 200 ] coordIndex [ 0 1 ]
      displacements [ 0 1 0, 0 -1 0, 0 -2 0, 0.5 0 0, 0 -1 0, 0 0 3 ] } ] }
    FaceDefTables { fapID 1 highLevelSelect 3 faceDefMesh [ FaceDefMesh { faceSceneGraphNode USE QM
      intervalBorders [ 0 63 ] coordIndex [ 2 ] displacements [ 0 0.01 0 ] } ] }
    FaceDefTables { fapID 49 faceDefTransform [ FaceDefTransform { faceSceneGraphNode USE B fieldId 1
      rotationDef 0 1 0 1 } FaceDefTransform { faceSceneGraphNode USE B fieldId 3 translationDef 0 1 0 } ] }
  ]
  useOrthoTexture FALSE
"""
_FIT = b"""Face { fit FIT { FAPs [ 4 -1 51 -1 12 13 -1 59 -1 ] Graph [ 0 1 2 3 ] numeratorTerms [ 1 2 ]
  denominatorTerms [ 0 1 ] numeratorExp [ 1 1 0 0 1 ] denominatorExp [ 0 0 ] numeratorImpulse [ 0 0 2 ]
  numeratorCoefs [ 0.9 0.5 0.25 ] denominatorCoefs [ 2 ] } }
"""


def _substitute_blob(points_json: bytes) -> bytes:
    """Parts 5 and 6 of an FDP blob: the substitute model above (its quad textured) with
    the FIT, and the quad's image."""
    import io
    import struct

    from PIL import Image

    from .decoder.face import tables

    doc = json.loads(points_json)["feature_points"]
    rows = [" ".join(str(c) for c in doc[k]) if k in doc else "-10000 -10000 -10000"     # absent
            for k in tables.feature_point_labels()]
    scene = _SUBSTITUTE.replace("DEF Q Shape { geometry", 'DEF Q Shape { appearance Appearance { texture '
                                'ImageTexture { url "q.png" } } geometry').replace(
        "coordIndex [ 0 1 2 3 -1 ] } }", "coordIndex [ 0 1 2 3 -1 ] texCoord TextureCoordinate { point [ 0 0, "
        "1 0, 1 1, 0 1 ] } } }")
    text = (b"#VRML V2.0 utf8\nFace { fdp FDP { featurePointsCoord Coordinate { point [ "
            + ", ".join(rows).encode() + b" ] }\n" + scene.encode() + b"}\n" + _FIT[len(b"Face { "):])
    png = io.BytesIO()
    Image.fromarray(np.full((16, 16, 3), 90, np.uint8)).save(png, format="PNG")
    one = struct.pack(">H", 5) + b"q.png" + struct.pack(">I", len(png.getvalue())) + png.getvalue()
    raw = struct.pack(">BI", 5, len(text)) + text
    return raw + struct.pack(">BI", 6, 2 + len(one)) + struct.pack(">H", 1) + one


def _check_substitute(fdp, rng) -> None:
    """A substitute model poses to a finite mesh, and its FIT derives finite FAPs."""
    from .decoder.face.head import load_generic_head
    from .decoder.personalise.substitute import substitute_model

    head, rig = substitute_model(fdp, load_generic_head())
    g = np.random.default_rng(rng.getrandbits(32))
    v = g.normal(0, 3000, 68) * (g.random(68) < 0.3)
    p = rig.pose(np.r_[v, g.uniform(0, 63, len(rig.high_channels))]).positions
    if not np.all(np.isfinite(p)) or p.shape != (head.n_vertices, 3):
        raise Failure("a substitute model posed to a mesh that is not finite")


def _check_fit(fit, rng) -> None:
    from .decoder.stream.fap_interpolation import FapInterpolator

    g = np.random.default_rng(rng.getrandbits(32))
    values = g.normal(0, 1e4, (8, 68)) * (g.random((8, 68)) < 0.5)
    out, _ = FapInterpolator(fit=fit).fill(values, values != 0)
    if not np.all(np.isfinite(out)):
        raise Failure("a Face Interpolation Table derived a FAP that is not finite")


def _fdp(data, rng):
    from .decoder.fdp import vrml
    from .decoder.fdp.definition import parse_fdp

    fdp = parse_fdp(data.decode("utf-8", errors="replace"), "fuzz.fdp")
    labels, pts = fdp.array()
    if not np.all(np.isfinite(pts)) or len(labels) != len(set(labels)):
        raise Failure("feature points that are not finite, or a label twice")
    if fdp.fit is not None:
        _check_fit(fdp.fit, rng)
    if fdp.is_substitute:
        _check_substitute(fdp, rng)
        if not fdp.texture_coords and not vrml.image_urls(fdp.scene_nodes):    # (no image to send)
            _check_wire(fdp)
        return
    surface = fdp.calibration_surface() if fdp.scene_nodes else None
    if surface is not None and not np.all(np.isfinite(surface.positions)):
        raise Failure("a calibration mesh that is not finite")


_FILES: dict = {}
#: in an fdp-files input, what follows this is the scene graph file ("scene.wrl") that a
#: JSON substitute model names
SCENE_SPLIT = b"\n#--- scene.wrl ---\n"


def _fdp_files(data, rng):
    """``read_fdp`` on a file, in a folder that holds the files the corpus names (a
    scan, a photo, a material library): names, references and reading all go through."""
    import tempfile

    from .decoder.fdp.definition import read_fdp

    folder = _FILES.get("dir")
    if folder is None:
        from PIL import Image

        folder = _FILES["dir"] = tempfile.mkdtemp(prefix="mpeg4face-fuzz-")
        with open(os.path.join(folder, "scan.obj"), "wb") as fh:
            fh.write(_tetra_obj(uv=True))
        with open(os.path.join(folder, "m.mtl"), "w") as fh:
            fh.write("newmtl a\nmap_Kd face.png\n")
        Image.new("RGB", (16, 16), (180, 120, 100)).save(os.path.join(folder, "face.png"))
    data, _, scene = data.partition(SCENE_SPLIT)
    with open(os.path.join(folder, "scene.wrl"), "wb") as fh:
        fh.write(scene)
    ext = ".json" if data.lstrip()[:1] == b"{" else ".wrl"
    path = os.path.join(folder, "fuzz" + ext)
    with open(path, "wb") as fh:
        fh.write(data)
    fdp = read_fdp(path)
    labels, pts = fdp.array()
    if not np.all(np.isfinite(pts)):
        raise Failure("feature points that are not finite")
    _check_wire(fdp)


def _check_wire(fdp) -> None:
    """What the files gave crosses the network: the wire reads back what the file path
    accepted (one grammar), with the same feature points."""
    from .decoder.errors import InputError
    from .decoder.fdp.wire import pack_fdp, unpack_fdp

    try:
        back = unpack_fdp(pack_fdp(fdp), "fuzz FDP (sent)", max_pixels=None)
    except InputError as exc:
        raise Failure(f"an FDP read from files is refused over the wire: {exc}") from None
    if back.labels() != fdp.labels() or back.is_substitute != fdp.is_substitute:
        raise Failure("an FDP read from files comes back over the wire with other points or another kind")


def _surface(kind):
    def target(data, rng):
        from .decoder.fdp.surface import parse_surface

        s = parse_surface(data, "fuzz" + kind, kind)
        if not np.all(np.isfinite(s.positions)) or s.triangles.min() < 0 or s.triangles.max() >= len(s.positions):
            raise Failure("a mesh with a coordinate that is not finite or a bad index")
    return target


#: the first bytes of a net- input that is a run of bus messages (fuzz_bus)
BUS_MARK = b"BUS\x01"


def _net_client(data, rng):
    from .decoder.stream import protocol as proto

    if data.startswith(BUS_MARK):
        from . import fuzz_bus

        fuzz_bus.run_case(data[len(BUS_MARK):], rng)
        return

    m = proto.parse_client(data, "fuzz peer")
    if m.meta is not None and not (np.isfinite(m.meta.fps) and np.isfinite(m.meta.start)):
        raise Failure("a session header with a number that is not finite")


def _net_receiver(data, rng):
    """A receiver fed the stream in random chunks: malformed messages are counted, never
    raised; the faces it shows stay finite."""
    from .decoder.receiver import Receiver

    if data.startswith(BUS_MARK):
        from . import fuzz_bus

        fuzz_bus.run_case(data[len(BUS_MARK):], rng)
        return
    clock = [1.8e9]
    rx = Receiver(clock=lambda: clock[0], personalise=False)
    i = 0
    try:
        while i < len(data):
            k = rng.randrange(1, 4096)
            rx.feed_bytes(data[i:i + k])
            i += k
            clock[0] += 0.04
    finally:
        views = rx.views()
        rx.health()
        rx.close()
    for v in views:
        if not np.all(np.isfinite(v.positions)):
            raise Failure(f"participant {v.name}: a mesh with a coordinate that is not finite")


def _fdp_wire(data, rng):
    import zlib

    from .decoder.fdp.wire import unpack_fdp

    from .decoder.limits import MAX_WIRE_IMAGE_PIXELS
    from .decoder.workers import check_fdp_job

    blob = zlib.compress(data) if rng.random() < 0.8 else data
    problem = check_fdp_job(blob, "fuzz FDP", MAX_WIRE_IMAGE_PIXELS)    # the server's check (socket or bus)
    if "\n" in problem.strip():
        raise Failure(f"an FDP check's reason that is not one line: {problem!r}")
    fdp = unpack_fdp(blob, "fuzz FDP")
    labels, pts = fdp.array()
    if not np.all(np.isfinite(pts)):
        raise Failure("feature points that are not finite")
    if fdp.fit is not None:
        _check_fit(fdp.fit, rng)
    if fdp.is_substitute:
        _check_substitute(fdp, rng)
        return
    s = fdp.calibration_surface()
    if s is not None and (not np.all(np.isfinite(s.positions)) or s.triangles.max() >= len(s.positions)):
        raise Failure("a calibration mesh that is not finite or has a bad index")


def _video(data, rng):
    import tempfile

    from .encoder.track import track_video

    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "fuzz.mp4")
        with open(path, "wb") as fh:
            fh.write(data)
        result = track_video(path)
    if not np.all(np.isfinite(result.sequence.values)) or not np.all(np.isfinite(result.neutral.reference)):
        raise Failure("FAPs or a neutral face that are not finite")


_TARGETS = {"fap": _fap, "fba-file": _fba_file, "fba-stream": _fba_stream, "fdp-text": _fdp, "fdp-json": _fdp,
            "fdp-vrml": _fdp, "fdp-files": _fdp_files, "obj": _surface(".obj"), "vrml-surface": _surface(".wrl"),
            "net-client": _net_client, "net-receiver": _net_receiver, "fdp-wire": _fdp_wire, "video": _video,
            "arkit-csv": _arkit_csv, "vmc-datagram": _vmc_datagram, "viewer-page": _viewer_page}


#: targets whose first call loads models (FaceMesh's; the generic head and its rig for
#: a Receiver): called once before the inputs are timed
_WARM_UP = ("video", "net-receiver", "net-client")


# ----------------------------------------------------------------------------- one parser
class _Hang(Exception):
    pass


def _alarm(signum, frame):
    raise _Hang()


def fuzz_parser(parser: str, n: int, seed: int, save_dir: str | None = None) -> dict:
    """Fuzz one parser with ``n`` inputs; returns its row of the table."""
    corpus = _corpus(parser)
    rng = random.Random(f"{seed}:{parser}")
    counts = {"ok": 0, "error": 0}
    failures: list[str] = []
    uncaught = 0
    slow = 0
    times: list[float] = []
    worst = 0.0
    worst_input = None
    use_alarm = hasattr(signal, "SIGALRM")
    if use_alarm:
        signal.signal(signal.SIGALRM, _alarm)
    if parser in _WARM_UP:
        # a one-off start-up cost (loading FaceMesh's models: about a second; the
        # generic head: half a second) is not the input's: pay it before the clock runs
        _TARGETS[parser](corpus[0], random.Random(0))
    if parser.startswith("fdp"):
        # the first substitute model loads the generic head and the rig's modules (half
        # a second), and the first wire check its modules: not an input's cost either
        from .decoder.errors import InputError

        for data in corpus:
            if b"aceDefTables" in data or b"face_def_tables" in data or data[5:6] == b"\x05":
                try:
                    _TARGETS[parser](data, random.Random(0))
                except InputError:
                    pass
                break
    started = time.perf_counter()
    for i in range(n):
        data = corpus[i % len(corpus)] if i < len(corpus) else mutate(rng.choice(corpus), rng, parser, corpus)
        local = random.Random(f"{seed}:{parser}:{i}")
        t0 = time.perf_counter()
        try:
            if use_alarm:
                signal.alarm(HANG_S)
            counts[run_one(parser, data, local)] += 1
        except _Hang:
            uncaught += 1
            failures.append(_save(save_dir, parser, seed, i, data, f"still running after {HANG_S} s"))
        except Exception as exc:                          # the very thing being looked for
            uncaught += 1
            failures.append(_save(save_dir, parser, seed, i, data, f"{type(exc).__name__}: {exc}"[:300]))
        finally:
            if use_alarm:
                signal.alarm(0)
        dt = time.perf_counter() - t0
        times.append(dt)
        if dt > worst:
            worst, worst_input = dt, (i, data)
        if dt > SLOW_S:
            slow += 1
            failures.append(_save(save_dir, parser, seed, i, data, f"slow: {dt:.2f} s"))
    if save_dir and worst_input is not None:
        _save(save_dir, parser, seed, worst_input[0], worst_input[1], f"the slowest input: {worst:.3f} s")
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return {"parser": parser, "inputs": n, "accepted": counts["ok"], "clean errors": counts["error"],
            "uncaught": uncaught, "slow": slow,
            "median ms": round(statistics.median(times) * 1000, 3) if times else 0.0,
            "worst s": round(worst, 3), "peak MB": round(peak_mb, 1), "seconds": round(time.perf_counter() - started, 1),
            "failures": failures[:20]}


def _save(folder: str | None, parser: str, seed: int, i: int, data: bytes, why: str) -> str:
    name = f"{parser}-seed{seed}-{i}.bin"
    if folder:
        os.makedirs(folder, exist_ok=True)
        with open(os.path.join(folder, name), "wb") as fh:
            fh.write(data)
        with open(os.path.join(folder, name + ".txt"), "w") as fh:
            fh.write(why + "\n")
    return f"{name}: {why}"


def replay(parser: str, path: str) -> str:
    """Run one saved input again (``--fuzz-replay``); returns what happened."""
    from .decoder.limits import MAX_FDP_FILE_BYTES
    from .decoder.reading import read_input_file

    data = read_input_file(path, "saved fuzzing input", MAX_FDP_FILE_BYTES)
    t0 = time.perf_counter()
    result = run_one(parser, data, random.Random(0))
    return f"{result} in {time.perf_counter() - t0:.3f} s"


# ----------------------------------------------------------------------------- all parsers
def fuzz_rows(n: int, seed: int = 0, parsers: tuple[str, ...] = PARSERS, jobs: int = 2,
              save_dir: str | None = None) -> list[dict]:
    """Every parser in its own process (``jobs`` at a time); one row each."""
    procs: list[tuple[str, subprocess.Popen, object]] = []
    rows: dict[str, dict] = {}
    todo = list(parsers)
    env = dict(os.environ)
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    while todo or procs:
        while todo and len(procs) < max(1, jobs):
            p = todo.pop(0)
            cmd = [sys.executable, "-c", "import json, sys; from mpeg4face.fuzz import fuzz_parser; "
                   f"print(json.dumps(fuzz_parser({p!r}, {int(n)}, {int(seed)}, {save_dir!r})))"]
            # stderr to a file, not a pipe: a child that logs a lot (FaceMesh, FFmpeg) would
            # block on a full pipe that is read only when it ends
            log = tempfile.TemporaryFile()
            procs.append((p, subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log, env=env), log))
        time.sleep(0.2)
        for p, proc, log in list(procs):
            if proc.poll() is None:
                continue
            out, _ = proc.communicate()
            log.seek(0)
            err = log.read()
            log.close()
            procs.remove((p, proc, log))
            try:
                rows[p] = json.loads(out.decode().strip().splitlines()[-1])
            except (ValueError, IndexError):
                rows[p] = {"parser": p, "inputs": n, "uncaught": 1, "slow": 0,
                           "failures": [f"the fuzzing process failed: {err.decode(errors='replace')[-500:]}"]}
    return [rows[p] for p in parsers]


def format_fuzz_table(rows: list[dict]) -> str:
    head = "| parser | inputs | accepted | clean errors | uncaught | slower than 1 s | median ms | worst s | peak MB |"
    lines = [head, "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['parser']} | {r.get('inputs', 0):,} | {r.get('accepted', 0):,} | "
                     f"{r.get('clean errors', 0):,} | {r.get('uncaught', 0)} | {r.get('slow', 0)} | "
                     f"{r.get('median ms', 0)} | {r.get('worst s', 0)} | {r.get('peak MB', 0)} |")
    for r in rows:
        for f in r.get("failures", []):
            lines.append(f"{r['parser']}: {f}")
    return "\n".join(lines)
