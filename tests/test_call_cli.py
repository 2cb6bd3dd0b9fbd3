"""The call commands as a user runs them: a loopback call through `serve` recorded and
rendered by `receive`, and clear errors (exit status 2) for bad input."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from callkit import SAMPLES, free_port, reconstruction, speech
from conftest import run_cli


def _cli(*args):
    return subprocess.Popen([sys.executable, "-m", "mpeg4face", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _connected(*receivers):
    """Wait until each `receive` process says it is connected (its first stderr line)."""
    for rx in receivers:
        line = rx.stderr.readline()
        assert "connected to" in line, line + rx.stderr.read()


@pytest.fixture()
def server():
    proc = _cli("serve", "--listen", "127.0.0.1:0", "--token", "tok", "--exit-after", "100")
    url = proc.stdout.readline().strip()
    assert url.startswith("ws://"), proc.stderr.read()
    yield url
    proc.terminate()
    proc.wait(10)


def test_send_and_receive_record_and_render_a_call(server, tmp_path):
    from mpeg4face.decoder.stream.fap_file import read_fap
    from mpeg4face.render.video import probe

    rec, stats, video = tmp_path / "got.fap", tmp_path / "stats.json", tmp_path / "got.mp4"
    rx = _cli("receive", f"{server}/room1", "--token", "tok", "--record", str(rec), "--stats", str(stats))
    rv = _cli("receive", f"{server}/room1", "--token", "tok", "--from", "alice", "--video", str(video),
              "--size", "128x128")
    _connected(rx, rv)
    tx = run_cli("send", f"{server}/room1/alice", "--token", "tok", "--fdp", os.path.join(SAMPLES, "person.wrl"),
                 "--fap", os.path.join(SAMPLES, "speech.fap"), "--as-fast-as-possible")
    assert tx.returncode == 0, tx.stderr
    assert "95/95 frames" in tx.stderr and "kbit/s" in tx.stderr
    out, err = rx.communicate(timeout=60)
    assert rx.returncode == 0, err
    got = read_fap(rec)
    assert np.array_equal(got.values, reconstruction(speech()))
    doc = json.loads(stats.read_text())["participants"]["alice"]
    assert doc["frames"] == 95 and doc["lost"] == 0 and doc["state"] == "left"
    assert doc["latency_all_p50_ms"] is not None
    out, err = rv.communicate(timeout=90)
    assert rv.returncode == 0, err
    v = [s for s in probe(str(video))["streams"] if s["codec_type"] == "video"][0]
    assert int(v["nb_read_frames"]) == 95 and v["width"] == 128


def test_an_fba_file_is_sent_plane_by_plane_as_it_is(server, tmp_path):
    from mpeg4face.decoder.stream.bitstream import decode_fba, encode_fba
    from mpeg4face.decoder.stream.fap_file import read_fap

    fba = tmp_path / "s.fba"
    data = encode_fba(speech(), quant=2).data
    fba.write_bytes(data)
    rec = tmp_path / "got.fap"
    rx = _cli("receive", f"{server}/r2", "--token", "tok", "--record", str(rec))
    _connected(rx)
    tx = run_cli("send", f"{server}/r2/bob", "--token", "tok", "--fba", str(fba), "--as-fast-as-possible")
    assert tx.returncode == 0, tx.stderr
    out, err = rx.communicate(timeout=60)
    assert rx.returncode == 0, err
    want, _ = decode_fba(data)
    got = read_fap(rec)
    assert np.array_equal(got.values, want.values) and np.array_equal(got.frame_numbers, want.frame_numbers)


def test_send_max_error_codes_a_file_with_the_rate_control(server, tmp_path):
    from mpeg4face.decoder.stream.fap_file import read_fap
    from mpeg4face.decoder.stream.rate import stream_error

    rec = tmp_path / "got.fap"
    rx = _cli("receive", f"{server}/r3", "--token", "tok", "--record", str(rec))
    _connected(rx)
    tx = run_cli("send", f"{server}/r3/carol", "--token", "tok", "--fap", os.path.join(SAMPLES, "speech.fap"),
                 "--max-error", "0.1", "--as-fast-as-possible")
    assert tx.returncode == 0, tx.stderr
    out, err = rx.communicate(timeout=60)
    assert rx.returncode == 0, err
    got = read_fap(rec)
    assert np.array_equal(got.frame_numbers, speech().frame_numbers)
    assert stream_error(speech(), got).max() <= 0.1 + 1e-9
    assert not np.array_equal(got.values, reconstruction(speech()))      # not the --quant coding


@pytest.mark.parametrize("args, words", [
    (["send", "http://x/r/a", "--fap", "samples/speech.fap"], "not a ws://"),
    (["send", "ws://127.0.0.1:9/r", "--fap", "samples/speech.fap"], "needs a name"),
    (["send", "ws://127.0.0.1:9/r/a b", "--fap", "samples/speech.fap"], "participant name"),
    (["send", "ws://127.0.0.1:9/r/a", "--fap", "no-such.fap"], "no-such.fap"),
    (["send", "ws://127.0.0.1:9/r/a", "--fap", "samples/speech.fap", "--quant", "40"], "1..31"),
    (["send", "ws://127.0.0.1:9/r/a", "--fap", "samples/speech.fap", "--max-error", "-1"], "--max-error"),
    (["receive", "ws://127.0.0.1:9/r/a"], "--from"),
    (["receive", "ws://127.0.0.1:9/r", "--record", "x.txt"], ".fap"),
    (["serve", "--listen", "nowhere"], "HOST:PORT"),
    (["serve", "--listen", "127.0.0.1:70000"], "out of range"),
])
def test_bad_call_arguments_exit_2(args, words):
    r = run_cli(*args)
    assert r.returncode == 2 and words in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_no_server_and_a_wrong_token_are_clear_errors(server):
    dead = f"ws://127.0.0.1:{free_port()}/r/a"
    r = run_cli("send", dead, "--fap", "samples/speech.fap", "--connect-timeout", "1")
    assert r.returncode == 2 and "no room server answered" in r.stderr
    r = run_cli("send", f"{server}/r/a", "--fap", "samples/speech.fap", "--token", "wrong")
    assert r.returncode == 2 and "token" in r.stderr and "Traceback" not in r.stderr
    r = run_cli("receive", f"{server}/r", "--exit-after", "1")
    assert r.returncode == 2 and "token" in r.stderr


def test_a_server_over_tls(tmp_path):
    key, cert = tmp_path / "k.pem", tmp_path / "c.pem"
    made = subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out",
                           str(cert), "-days", "1", "-subj", "/CN=localhost", "-addext",
                           "subjectAltName=IP:127.0.0.1"], capture_output=True)
    assert made.returncode == 0, made.stderr
    proc = _cli("serve", "--listen", "127.0.0.1:0", "--cert", str(cert), "--key", str(key), "--exit-after", "60")
    try:
        url = proc.stdout.readline().strip()
        assert url.startswith("wss://"), proc.stderr.read()
        rec = tmp_path / "got.fap"
        rx = _cli("receive", f"{url}/r", "--cafile", str(cert), "--record", str(rec))
        _connected(rx)
        tx = run_cli("send", f"{url}/r/alice", "--cafile", str(cert), "--fap", os.path.join(SAMPLES, "smile.fap"),
                     "--as-fast-as-possible")
        assert tx.returncode == 0, tx.stderr
        out, err = rx.communicate(timeout=60)
        assert rx.returncode == 0, err
        assert rec.exists()
        # a client that does not trust the certificate is refused with a clear error
        r = run_cli("send", f"{url}/r/bob", "--fap", os.path.join(SAMPLES, "smile.fap"), "--connect-timeout", "3")
        assert r.returncode == 2 and "Traceback" not in r.stderr
    finally:
        proc.terminate()
        proc.wait(10)



def test_send_tells_where_it_is_and_how_it_goes_unless_quiet(server, tmp_path):
    import time

    def send(*extra):
        return subprocess.run([sys.executable, "-m", "mpeg4face", "send", f"{server}/r5/dora", "--token", "tok",
                               "--fap", os.path.join(SAMPLES, "speech.fap"), "--loop", "--exit-after", "6", *extra],
                              capture_output=True, text=True, timeout=60)

    t0 = time.monotonic()
    r = send()
    assert r.returncode == 0, r.stderr
    assert r.stdout == ""                                   # standard output stays clean
    lines = r.stderr.strip().splitlines()
    assert "connected to ws://127.0.0.1:" in lines[0] and "room r5" in lines[0] and "name dora" in lines[0], lines
    assert "server " in lines[0] and "protocol 1" in lines[0], lines
    status = [line for line in lines if "frames sent" in line]
    assert len(status) == 1 and "kbit/s" in status[0] and "0 reconnection(s)" in status[0], lines
    sent = int(status[0].split("send: ")[1].split()[0])
    assert 100 <= sent <= 160, status                       # 25 frames/s for about 5 s
    assert time.monotonic() - t0 < 30
    q = send("--quiet")
    assert q.returncode == 0 and q.stdout == "" and q.stderr == "", q.stderr


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGINT"])
def test_receive_killed_by_a_signal_writes_its_stats(server, tmp_path, sig):
    import signal
    import time

    stats = tmp_path / "stats.json"
    rx = _cli("receive", f"{server}/r6", "--token", "tok", "--stats", str(stats))
    tx = _cli("send", f"{server}/r6/erin", "--token", "tok", "--fap", os.path.join(SAMPLES, "speech.fap"), "--loop",
              "--quiet")
    try:
        _connected(rx)
        time.sleep(5.0)
        rx.send_signal(getattr(signal, sig))
        out, err = rx.communicate(timeout=10)
    finally:
        tx.terminate()
        tx.wait(10)
    assert rx.returncode == 0, err
    assert "Traceback" not in err
    doc = json.loads(stats.read_text())
    assert doc["stopped_by"] == sig and doc["room"] == "r6"
    erin = doc["participants"]["erin"]
    assert erin["frames"] > 30 and erin["lost"] == 0 and erin["latency_all_p50_ms"] is not None, erin


def test_receive_stopped_while_still_connecting_writes_its_stats(tmp_path):
    import signal
    import time

    stats = tmp_path / "stats.json"
    rx = _cli("receive", f"ws://127.0.0.1:{free_port()}/r", "--stats", str(stats), "--connect-timeout", "30")
    time.sleep(2.0)
    rx.send_signal(signal.SIGTERM)
    out, err = rx.communicate(timeout=10)
    assert rx.returncode == 0, err
    doc = json.loads(stats.read_text())
    assert doc["participants"] == {} and doc["connects"] == 0 and doc["stopped_by"] == "SIGTERM"


def test_send_stopped_by_sigterm_says_bye(server, tmp_path):
    import signal

    stats = tmp_path / "stats.json"
    rx = _cli("receive", f"{server}/r7", "--token", "tok", "--stats", str(stats), "--exit-after", "30")
    _connected(rx)
    tx = _cli("send", f"{server}/r7/finn", "--token", "tok", "--fap", os.path.join(SAMPLES, "speech.fap"), "--loop")
    line = tx.stderr.readline()
    assert "connected to" in line, line + tx.stderr.read()
    import time
    time.sleep(2.0)
    tx.send_signal(signal.SIGTERM)
    out, err = tx.communicate(timeout=10)
    assert tx.returncode == 0 and "frames to" in err and "Traceback" not in err, err
    rx.send_signal(signal.SIGTERM)
    rx.communicate(timeout=10)
    doc = json.loads(stats.read_text())["participants"]["finn"]
    assert doc["state"] == "left" and doc["detail"] == "done", doc       # a bye, not a timeout
