"""``say`` and ``track`` write all their outputs or none: an output that fails at the end
(here a symbolic link to ``/dev/full``, which every write fills) takes the others with
it, and the command exits 2 with one line naming it."""
from __future__ import annotations

import importlib.util
import json
import os
import shutil

import numpy as np
import pytest
from conftest import run_cli


def _refused(r, *words):
    """Exit status 2, one line on stderr (no traceback), naming ``words``."""
    assert r.returncode == 2, (r.returncode, r.stdout[-500:], r.stderr[-2000:])
    assert "Traceback" not in r.stderr and "internal error" not in r.stderr
    errors = [line for line in r.stderr.splitlines() if "error" in line]
    assert len(errors) == 1, r.stderr
    for w in words:
        assert w in errors[0], errors[0]
    return errors[0]


def _listing(folder):
    return sorted(os.listdir(folder))


def _full(path):
    """A symbolic link to /dev/full at ``path``."""
    path.symlink_to("/dev/full")
    return path


# ------------------------------------------------------------------ say

espeak_needed = pytest.mark.skipif(shutil.which("espeak-ng") is None and shutil.which("espeak") is None,
                                   reason="needs eSpeak NG")


@espeak_needed
def test_say_writes_the_stream_and_the_wav(tmp_path):
    from mpeg4face.audio import read_wav
    from mpeg4face.decoder.stream.fap_file import read_fap

    r = run_cli("say", "hello", "--out", str(tmp_path / "h.fap"), "--wav", str(tmp_path / "h.wav"))
    assert r.returncode == 0, r.stderr
    assert _listing(tmp_path) == ["h.fap", "h.wav"]
    assert len(read_fap(str(tmp_path / "h.fap"))) > 5 and len(read_wav(str(tmp_path / "h.wav")).samples) > 1000


@espeak_needed
def test_say_whose_wav_fails_leaves_no_stream(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    full = _full(tmp_path / "full.wav")
    _refused(run_cli("say", "hello", "--out", str(out / "h.fap"), "--wav", str(full)), "full.wav")
    assert _listing(out) == []
    assert full.is_symlink() and _listing(tmp_path) == ["full.wav", "out"]


@espeak_needed
def test_say_whose_stream_fails_leaves_no_wav(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.wav").write_bytes(b"old")
    full = _full(tmp_path / "full.fap")
    _refused(run_cli("say", "hello", "--out", str(full), "--wav", str(out / "old.wav")), "full.fap")
    assert _listing(out) == ["old.wav"] and (out / "old.wav").read_bytes() == b"old"     # untouched


# ------------------------------------------------------------------ track

mp_needed = pytest.mark.skipif(not importlib.util.find_spec("mediapipe"),
                               reason="needs the track extra: pip install -e '.[track]'")


@pytest.fixture(scope="module")
def face_video(tmp_path_factory):
    """Ten frames of the generic head, neutral, at 320x320 (short: the tracker is slow)."""
    from mpeg4face.render.video import VideoWriter
    from trackkit import render_frames

    frames = render_frames(np.zeros((10, 68)), size=(320, 320))
    path = str(tmp_path_factory.mktemp("face") / "face.mp4")
    with VideoWriter(path, (320, 320), 25.0) as v:
        for f in frames:
            v.write(f)
    return path


@mp_needed
def test_track_writes_every_output(face_video, tmp_path):
    r = run_cli("track", face_video, "--out", str(tmp_path / "t.fap"), "--fdp-out", str(tmp_path / "t.json"),
                "--neutral-frames", "0:5", timeout=300)
    assert r.returncode == 0, r.stderr
    assert _listing(tmp_path) == ["t.fap", "t.json", "t_calibration.obj", "t_photo.png"]
    doc = json.loads((tmp_path / "t.json").read_text())
    assert doc["texture"]["image"] == "t_photo.png" and doc["calibration_mesh"] == "t_calibration.obj"
    assert "wrote the FDP" in r.stderr
    assert not [n for n in os.listdir(tmp_path) if n.startswith(".tmp-")]


@mp_needed
def test_track_whose_preview_fails_leaves_nothing(face_video, tmp_path):
    """The stream and the FDP (JSON, photo, mesh) are complete before the preview goes to
    a full device: none of them is left."""
    out = tmp_path / "out"
    out.mkdir()
    full = _full(tmp_path / "full.mp4")
    r = run_cli("track", face_video, "--out", str(out / "t.fap"), "--fdp-out", str(out / "t.json"),
                "--preview", str(full), "--neutral-frames", "0:5", timeout=300)
    _refused(r, "full.mp4")
    assert "wrote" not in r.stderr
    assert _listing(out) == [] and full.is_symlink()


@mp_needed
def test_track_whose_fdp_fails_leaves_no_stream(face_video, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    _full(out / "full.json")
    r = run_cli("track", face_video, "--out", str(out / "t.fap"), "--fdp-out", str(out / "full.json"),
                "--neutral-frames", "0:5", timeout=300)
    _refused(r, "full.json")
    assert _listing(out) == ["full.json"]                  # the link alone: no stream, photo or mesh
