"""Video export: an H.264 MP4 with the right frames, size and rate, audio muxed in."""
import os

import numpy as np
import pytest
from conftest import run_cli

SAMPLES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "samples")


def _tone(path, seconds=3.0, rate=22050):
    from scipy.io import wavfile

    t = np.arange(int(rate * seconds)) / rate
    wavfile.write(path, rate, (0.2 * np.sin(2 * np.pi * 330 * t) * 32767).astype(np.int16))


def test_video_has_the_streams_frames_size_and_rate(tmp_path):
    from mpeg4face.decoder.stream.fap_file import read_fap
    from mpeg4face.render.video import probe

    path = os.path.join(SAMPLES, "blink.fap")
    out = tmp_path / "blink.mp4"
    r = run_cli("render", "--fap", path, "--video", str(out), "--size", "160x128", timeout=300)
    assert r.returncode == 0, r.stderr
    streams = probe(str(out))["streams"]
    assert [s["codec_type"] for s in streams] == ["video"]
    v = streams[0]
    assert v["codec_name"] == "h264" and (v["width"], v["height"]) == (160, 128)
    assert v["r_frame_rate"] == "25/1"
    assert int(v["nb_read_frames"]) == len(read_fap(path))
    assert [p.name for p in tmp_path.iterdir()] == ["blink.mp4"]     # no temporary left


def test_video_with_audio(tmp_path):
    from mpeg4face.render.video import probe

    wav = tmp_path / "a.wav"
    _tone(wav)
    out = tmp_path / "speech.mp4"
    r = run_cli("render", "--fap", os.path.join(SAMPLES, "speech.fap"), "--video", str(out), "--audio", str(wav),
                "--size", "128x128", timeout=300)
    assert r.returncode == 0, r.stderr
    kinds = {s["codec_type"]: s for s in probe(str(out))["streams"]}
    assert set(kinds) == {"video", "audio"}
    assert kinds["audio"]["codec_name"] == "aac" and int(kinds["audio"]["sample_rate"]) == 22050


def test_video_frames_show_the_animation(tmp_path):
    import subprocess

    out = tmp_path / "smile.mp4"
    assert run_cli("render", "--fap", os.path.join(SAMPLES, "smile.fap"), "--video", str(out),
                   "--size", "128x128", timeout=300).returncode == 0
    raw = subprocess.run(["ffmpeg", "-v", "error", "-i", str(out), "-f", "rawvideo", "-pix_fmt", "rgb24", "-"],
                         capture_output=True, check=True).stdout
    frames = np.frombuffer(raw, np.uint8).reshape(-1, 128, 128, 3).astype(int)
    assert np.abs(frames[40] - frames[0]).max() > 40        # the smile differs from the neutral start


@pytest.mark.parametrize("args, words", [
    (["--video", "x.mp4"], "needs --fap"),
    (["--fap", "SAMPLE", "--video", "x.avi"], "MP4"),
    (["--fap", "SAMPLE", "--video", "x.mp4", "--size", "101x100"], "even"),
    (["--fap", "SAMPLE", "--video", "x.mp4", "--audio", "NOTWAV"], "not a WAV file"),
    (["--fap", "SAMPLE", "--video", "x.mp4", "--audio", "MISSING"], "not found"),
    (["--fap", "EMPTY", "--video", "x.mp4"], "no frames"),
    (["--fap", "SAMPLE", "--out", "x.png", "--audio", "NOTWAV"], "--audio"),
])
def test_video_errors(tmp_path, args, words):
    empty = tmp_path / "empty.fap"
    empty.write_text("2.1 e 25 0\n")
    notwav = tmp_path / "n.wav"
    notwav.write_text("RIFF? no")
    subst = {"SAMPLE": os.path.join(SAMPLES, "blink.fap"), "EMPTY": str(empty), "NOTWAV": str(notwav),
             "MISSING": str(tmp_path / "missing.wav")}
    args = [subst.get(a, a) for a in args]
    args = [str(tmp_path / a) if a.startswith("x.") else a for a in args]
    r = run_cli("render", *args)
    assert r.returncode == 2, r.stderr
    assert words in r.stderr and "Traceback" not in r.stderr
    assert not list(tmp_path.glob("x.*")) and not list(tmp_path.glob(".tmp-*"))
