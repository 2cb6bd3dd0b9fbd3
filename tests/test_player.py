"""The player in a real window on Xvfb: it plays, answers keys sent through X, exits."""
import json
import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import load_png, run_cli_env

SAMPLES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "samples")


def test_play_opens_a_window_plays_and_exits(xvfb, tmp_path):
    shot, status = tmp_path / "s.png", tmp_path / "status.json"
    r = run_cli_env("play", "--fap", os.path.join(SAMPLES, "speech.fap"), "--exit-after", "2",
                    "--screenshot", str(shot), "--status-file", str(status), "--size", "400x400",
                    env={"DISPLAY": xvfb})
    assert r.returncode == 0, r.stderr
    img = load_png(shot)
    assert img.shape == (400, 400, 3)
    centre = img[200, 200].astype(int)
    assert centre[0] > centre[2] + 30             # the face (warm skin) fills the centre
    assert img[5, 5, 2] >= img[5, 5, 0]           # the cool backdrop in the corner
    st = json.loads(status.read_text())
    assert st["frame"] > 30 and not st["paused"]  # it played, in real time
    assert st["presented"] >= st["rendered"] > 20
    assert 1.9 < st["seconds"] < 4.0


def _xdotool(display, *args):
    return subprocess.run(["xdotool", *args], capture_output=True, text=True, env={**os.environ, "DISPLAY": display})


def test_keys_reach_the_player_through_x(xvfb, tmp_path):
    assert shutil.which("xdotool"), "xdotool is needed (scripts/setup.sh installs it)"
    status = tmp_path / "status.json"
    proc = subprocess.Popen([sys.executable, "-m", "mpeg4face", "play", "--fap", os.path.join(SAMPLES, "speech.fap"),
                             "--loop", "--exit-after", "30", "--status-file", str(status), "--size", "320x320"],
                            env={**os.environ, "DISPLAY": xvfb}, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        win = ""
        for _ in range(100):
            win = _xdotool(xvfb, "search", "--name", "mpeg4face").stdout.split()
            if win:
                break
            time.sleep(0.1)
        assert win, "the player window did not appear"
        time.sleep(1.0)
        for key in ("space", "Right", "Right", "Left", "2", "4", "1", "f", "q"):
            assert _xdotool(xvfb, "key", "--window", win[0], key).returncode == 0
            time.sleep(0.25)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    st = json.loads(status.read_text())
    assert st["keys"][:3] == ["space", "right", "right"]
    events = {e[0]: e for e in st["events"]}
    kinds = [e[0] for e in st["events"]]
    assert kinds == ["pause", "step", "step", "step", "view", "view", "view", "hud", "quit"]
    paused_at = st["events"][0][1]
    assert st["events"][0][3] is False                        # paused
    assert [e[1] for e in st["events"][1:4]] == [paused_at + 1, paused_at + 2, paused_at + 1]
    assert [e[2] for e in st["events"][4:7]] == ["left", "three-quarter", "front"]
    assert st["paused"] and st["frame"] == paused_at + 1 and st["hud"] is False
    assert st["seconds"] < 25                                  # q quit, not the timeout


def test_play_errors(tmp_path, xvfb):
    r = run_cli_env("play", "--fap", str(tmp_path / "none.fap"), env={"DISPLAY": xvfb})
    assert r.returncode == 2 and "not found" in r.stderr and "Traceback" not in r.stderr
    empty = tmp_path / "empty.fap"
    empty.write_text("2.1 e 25 0\n")
    r = run_cli_env("play", "--fap", str(empty), env={"DISPLAY": xvfb})
    assert r.returncode == 2 and "no frames" in r.stderr
    notwav = tmp_path / "a.wav"
    notwav.write_text("this is not audio")
    r = run_cli_env("play", "--fap", os.path.join(SAMPLES, "blink.fap"), "--audio", str(notwav),
                    env={"DISPLAY": xvfb})
    assert r.returncode == 2 and "not a WAV file" in r.stderr
    r = run_cli_env("play", "--fap", os.path.join(SAMPLES, "blink.fap"), "--speed", "9", env={"DISPLAY": xvfb})
    assert r.returncode == 2 and "speed" in r.stderr
    env = dict(os.environ)
    env.pop("DISPLAY", None)
    r = subprocess.run([sys.executable, "-m", "mpeg4face", "play", "--fap", os.path.join(SAMPLES, "blink.fap")],
                       capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 2 and "display" in r.stderr and "Traceback" not in r.stderr


def test_play_with_audio_and_no_audio_device(tmp_path, xvfb):
    from scipy.io import wavfile

    wav = tmp_path / "tone.wav"
    t = np.arange(16000 * 2) / 16000
    wavfile.write(wav, 16000, (0.3 * np.sin(2 * np.pi * 440 * t) * 32767).astype(np.int16))
    status = tmp_path / "st.json"
    r = run_cli_env("play", "--fap", os.path.join(SAMPLES, "blink.fap"), "--audio", str(wav), "--exit-after", "1.5",
                    "--status-file", str(status), "--size", "200x200", env={"DISPLAY": xvfb})
    assert r.returncode == 0, r.stderr
    # this machine has no sound card: the player says so once and plays on the wall clock
    if "audio" in r.stderr:
        assert r.stderr.count("playing silently") == 1
    assert json.loads(status.read_text())["frame"] > 20


def test_play_help_lists_the_keys():
    from conftest import run_cli

    r = run_cli("play", "--help")
    assert r.returncode == 0
    for words in ("space", "pause", "step one frame", "restart", "faster", "three-quarter", "orbit", "zoom",
                  "screenshot", "overlay", "quit", "--exit-after", "--screenshot"):
        assert words in r.stdout, words


def _face_box(img):
    warm = (img[..., 0].astype(int) - img[..., 2].astype(int)) > 30
    ys, xs = np.nonzero(warm)
    return xs.max() - xs.min(), ys.max() - ys.min()


def test_resizing_keeps_the_aspect_ratio(xvfb, tmp_path):
    shot, status = tmp_path / "wide.png", tmp_path / "st.json"
    proc = subprocess.Popen([sys.executable, "-m", "mpeg4face", "play", "--fap", os.path.join(SAMPLES, "blink.fap"),
                             "--loop", "--exit-after", "30", "--size", "300x300", "--screenshot", str(shot),
                             "--status-file", str(status), "--no-overlay"],
                            env={**os.environ, "DISPLAY": xvfb}, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        win = []
        for _ in range(100):
            win = _xdotool(xvfb, "search", "--name", "mpeg4face").stdout.split()
            if win:
                break
            time.sleep(0.1)
        assert win
        time.sleep(0.8)
        assert _xdotool(xvfb, "windowsize", win[0], "600", "300").returncode == 0
        time.sleep(1.0)
        _xdotool(xvfb, "key", "--window", win[0], "q")
        proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0
    img = load_png(shot)
    assert img.shape == (300, 600, 3)
    square = load_png(_square_reference(tmp_path))
    (w1, h1), (w0, h0) = _face_box(img), _face_box(square)
    assert w1 / h1 == pytest.approx(w0 / h0, rel=0.08)      # not stretched


def _square_reference(tmp_path):
    from conftest import run_cli

    out = tmp_path / "square.png"
    assert run_cli("render", "--out", str(out), "--size", "300x300").returncode == 0
    return out
