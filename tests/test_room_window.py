"""The teleconference window under Xvfb: three talking heads in three tiles; and the
embedding sample, a host application showing a remote participant in a corner. Every
process is the real command line: `serve`, `send`, `room`."""
import json
import os
import subprocess
import sys

import pytest
from conftest import load_png

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLES = os.path.join(ROOT, "samples")


def _cli(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "mpeg4face", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


@pytest.fixture()
def room_server():
    proc = _cli("serve", "--listen", "127.0.0.1:0", "--exit-after", "120")
    url = proc.stdout.readline().strip()
    assert url.startswith("ws://"), proc.stderr.read()
    yield url
    proc.terminate()
    proc.wait(10)


@pytest.fixture()
def three_senders(room_server):
    procs = [_cli("send", f"{room_server}/call/{name}", "--fdp", os.path.join(SAMPLES, fdp),
                  "--fap", os.path.join(SAMPLES, "speech.fap"), "--loop", "--exit-after", "60")
             for name, fdp in (("ann", "person.wrl"), ("bea", "person_partial.json"), ("cal", "astronaut.json"))]
    yield room_server
    for p in procs:
        p.terminate()
        p.wait(10)


def _skin(px):
    r, g, b = (int(c) for c in px)
    return r > b + 25 and r > 90


def test_the_room_window_shows_three_talking_heads(xvfb, three_senders, tmp_path):
    shot, status, stats = tmp_path / "room.png", tmp_path / "status.json", tmp_path / "stats.json"
    p = _cli("room", f"{three_senders}/call", "--name", "dee", "--exit-after", "8", "--screenshot", str(shot),
             "--status", str(status), "--stats", str(stats), "--size", "640x480",
             env={**os.environ, "DISPLAY": xvfb})
    out, err = p.communicate(timeout=90)
    assert p.returncode == 0, err
    st = json.loads(status.read_text())
    assert sorted(st["names"]) == ["ann", "bea", "cal"] and st["tiles"] == 3
    assert all(st["states"][n] == "live" for n in st["names"])
    # talking: each face was redrawn with new frames many times
    assert all(st["frames_shown"][n] > 15 for n in st["names"]), json.dumps(st)
    # the window's latency budget says where it stands (the level it draws at, and why it moved)
    q = st["quality"]
    assert q["adaptive"] and q["budget_ms"] > 0 and q["frame_ms_p50"] > 0
    assert q["text"].endswith("resolution") and 0 <= q["level"] < q["levels"]
    assert all(c["why"] in ("over budget", "room to spare") for c in q["changes"])
    img = load_png(shot)
    assert img.shape == (480, 640, 3)
    for cx, cy in ((160, 140), (480, 140), (160, 380)):        # the three tiles' face centres
        assert _skin(img[cy, cx]), (cx, cy, img[cy, cx])
    assert not _skin(img[360, 480]) and img[360, 480].max() < 60   # the fourth quarter stays empty
    # dee's own stream (a neutral, idle face) reached the room: the others' stats are in it
    doc = json.loads(stats.read_text())
    for n in ("ann", "bea", "cal"):
        h = doc["participants"][n]
        assert h["frames"] > 100 and h["lost"] == 0 and h["presented_p95_ms"] is not None


def test_the_embedding_sample_shows_a_remote_participant(xvfb, three_senders, tmp_path):
    shot = tmp_path / "embed.png"
    p = subprocess.run([sys.executable, os.path.join(SAMPLES, "embed_glfw.py"), f"{three_senders}/call",
                        "--from", "cal", "--exit-after", "4", "--screenshot", str(shot)],
                       capture_output=True, text=True, timeout=90, env={**os.environ, "DISPLAY": xvfb})
    assert p.returncode == 0, p.stderr
    assert "showed cal (frame " in p.stderr and "frame None" not in p.stderr
    img = load_png(shot)
    h, w = img.shape[:2]
    # the face, bottom right: between the eyes (higher up is the fringe: the stand-in's
    # dark hair on a loaded machine, where the personalised head comes late; the mouth,
    # lower down, shows white teeth once the textured head replaces the generic one)
    assert _skin(img[int(h * 0.72), 3 * w // 4]), img[int(h * 0.72), 3 * w // 4]
    assert not _skin(img[h // 4, 3 * w // 4])                  # the host's own backdrop elsewhere
    assert img[h // 2, int(w * 0.325)][0] > 200                # the host's orange square still drawn
