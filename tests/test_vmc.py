"""Live ARKit blendshapes over VMC (OSC over UDP) into a call: send --vmc-listen."""
import os
import socket
import subprocess
import sys
import threading
import time

import numpy as np
from mpeg4face.decoder.face import tables
from mpeg4face.encoder.vmc import MAX_DATAGRAM, VmcFaces
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder


def _msg(address, *args) -> bytes:
    b = OscMessageBuilder(address=address)
    for a in args:
        b.add_arg(a)
    return b.build().dgram


def _face(**values) -> list[bytes]:
    return [_msg("/VMC/Ext/Blend/Val", k, float(v)) for k, v in values.items()] + [_msg("/VMC/Ext/Blend/Apply")]


def test_faces_are_collected_and_hostile_datagrams_counted():
    faces = VmcFaces()
    for d in _face(jawOpen=0.7, EyeBlinkLeft=1.0, notAShape=0.5):   # either case of the first letter
        faces.feed(d)
    c = faces.latest()
    assert c[tables.ARKIT_NAMES.index("jawOpen")] == np.float64(np.float32(0.7))
    assert c[tables.ARKIT_NAMES.index("eyeBlinkLeft")] == 1.0
    assert faces.faces == 1 and faces.values == 2 and faces.ignored == 1
    # a value is not applied before its Apply
    faces.feed(_msg("/VMC/Ext/Blend/Val", "jawOpen", 0.1))
    assert faces.latest()[tables.ARKIT_NAMES.index("jawOpen")] == np.float64(np.float32(0.7))
    before = faces.malformed
    for bad in (b"", b"\x00" * 7, os.urandom(300), b"x" * (MAX_DATAGRAM + 1),
                _msg("/VMC/Ext/Blend/Val", "jawOpen"), _msg("/VMC/Ext/Blend/Val", "jawOpen", float("nan")),
                _msg("/VMC/Ext/Blend/Val", 3, 0.5)):
        faces.feed(bad)
    assert faces.malformed - before >= 6
    # out of range values are clipped; bundles (nested a little) are read, too deep is refused
    inner = OscBundleBuilder(IMMEDIATELY)
    for d in _face(jawOpen=5.0):
        inner.add_content(_parse(d))
    outer = OscBundleBuilder(IMMEDIATELY)
    outer.add_content(inner.build())
    faces.feed(outer.build().dgram)
    assert faces.latest()[tables.ARKIT_NAMES.index("jawOpen")] == 1.0
    deep = OscBundleBuilder(IMMEDIATELY)
    deep.add_content(_parse(_msg("/VMC/Ext/Blend/Apply")))
    bundle = deep.build()
    for _ in range(6):
        b = OscBundleBuilder(IMMEDIATELY)
        b.add_content(bundle)
        bundle = b.build()
    n = faces.malformed
    faces.feed(bundle.dgram)
    assert faces.malformed == n + 1


def _parse(dgram):
    from pythonosc.osc_message import OscMessage

    return OscMessage(dgram)


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_send_vmc_listen_puts_the_blendshapes_into_a_call(tmp_path):
    from mpeg4face.decoder.stream.fap_file import read_fap

    serve = subprocess.Popen([sys.executable, "-m", "mpeg4face", "serve", "--listen", "127.0.0.1:0",
                              "--exit-after", "40"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url = serve.stdout.readline().strip()
        rec = tmp_path / "got.fap"
        recv = subprocess.Popen([sys.executable, "-m", "mpeg4face", "receive", f"{url}/room", "--record", str(rec),
                                 "--exit-after", "9"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(1.5)
        port = _free_udp_port()
        send = subprocess.Popen([sys.executable, "-m", "mpeg4face", "send", f"{url}/room/phone", "--vmc-listen",
                                 f"127.0.0.1:{port}", "--exit-after", "4"], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        stop = threading.Event()

        def phone():
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            k = 0
            while not stop.is_set():
                for d in _face(jawOpen=1.0, eyeBlinkLeft=0.0):
                    sock.sendto(d, ("127.0.0.1", port))
                if k % 10 == 0:
                    sock.sendto(os.urandom(64), ("127.0.0.1", port))      # a hostile sender on the port too
                k += 1
                time.sleep(1 / 60)
            sock.close()

        t = threading.Thread(target=phone, daemon=True)
        t.start()
        _, err = send.communicate(timeout=60)
        stop.set()
        t.join(2)
        assert send.returncode == 0, err
        assert "listening for VMC" in err and "malformed" in err
        recv.wait(30)
        got = read_fap(rec)
        assert len(got) >= 60                                        # about 4 s at 30 fps
        want = tables.arkit_faps()[tables.ARKIT_NAMES.index("jawOpen")][2]
        from mpeg4face.decoder.stream.high_level import resolve_sequence

        shown = resolve_sequence(got)[-1]
        assert abs(shown[2] - want) <= 0.05 * want, (shown[2], want)
    finally:
        serve.terminate()
        serve.wait(10)


def test_a_bad_vmc_address_is_a_clear_error():
    from conftest import run_cli

    r = run_cli("send", "ws://127.0.0.1:9/r/a", "--vmc-listen", "nowhere")
    assert r.returncode == 2 and "HOST:PORT" in r.stderr and "Traceback" not in r.stderr
