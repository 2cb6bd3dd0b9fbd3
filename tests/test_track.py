"""The tracker's parts: the landmark table, pose and FAP arithmetic on synthetic
landmarks (pure numpy), then with MediaPipe: the FDP from a tracked render, the track
command, send --track, and bad input (no face, a face that leaves, a corrupt file)."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import run_cli, run_cli_env
from mpeg4face.decoder.face import tables
from mpeg4face.encoder import tracking as T

SAMPLES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "samples")


# ------------------------------------------------------------------ pure numpy
def test_the_landmark_table_maps_what_the_camera_sees():
    m = T.landmark_map()
    assert len(m.labels) + len(m.unseen) == 84
    assert len(set(m.landmarks.tolist())) == len(m.labels)          # one landmark per point
    assert all(0 <= i < T.LANDMARKS for i in m.landmarks)
    for label in ("6.1", "6.2", "9.8", "9.9", "9.10", "9.11", "10.1", "10.2", "7.1"):
        assert label in m.unseen                                      # tongue, teeth, ears, spine
    for label in ("2.1", "2.2", "2.3", "3.1", "3.3", "3.5", "3.6", "8.3", "8.4", "9.3", "9.15", "4.3"):
        assert label in m.labels
    assert m.index("3.5") == 473 and m.index("3.6") == 468               # iris centres
    assert T.canonical_triangles().shape == (898, 3)


def _canonical_points():
    """The canonical face as camera points (pixels-ish, y up, z to the camera), with
    iris centres added between the eye corners."""
    v = []
    with open(os.path.join(os.path.dirname(T.__file__), "data", "mediapipe", "canonical_face_model.obj")) as fh:
        for line in fh:
            if line.startswith("v "):
                v.append([float(t) for t in line.split()[1:4]])
    v = np.asarray(v) * 10.0
    left = (v[263] + v[362]) / 2 + [0, 0, 3.0]
    right = (v[33] + v[133]) / 2 + [0, 0, 3.0]
    irises = np.zeros((10, 3))
    irises[0:5] = right
    irises[5:10] = left
    return np.vstack([v, irises])


def test_pose_round_trip_and_still_face_gives_zero():
    p = _canonical_points()
    nt = T.calibrate(np.stack([p, p]))
    ex = T.FapExtractor(nt, smoothing=False)
    assert np.abs(ex.measure(p).values).max() < 1e-6
    pitch, yaw, roll = 0.1, -0.2, 0.05
    from mpeg4face.decoder.face.rig import FaceRig

    R = FaceRig.head_rotation(pitch, yaw, roll)
    moved = (p @ R.T) * 1.3 + [40.0, -7.0, 3.0]
    v = ex.measure(moved).values
    assert v[47] * tables.AU == pytest.approx(pitch, abs=1e-6)
    assert v[48] * tables.AU == pytest.approx(yaw, abs=1e-6)
    assert v[49] * tables.AU == pytest.approx(roll, abs=1e-6)
    rest = np.delete(v, [47, 48, 49])
    assert np.abs(rest).max() < 1e-3                                  # a turned head has no expression


def test_translational_faps_are_displacement_over_fapu():
    p = _canonical_points()
    nt = T.calibrate(p[None])
    ex = T.FapExtractor(nt, smoothing=False)
    m = T.landmark_map()
    q = p.copy()
    q[m.index("2.2"), 1] -= 200 * nt.fapu.MNS                       # inner upper lip 200 MNS down
    q[m.index("8.3"), 0] += 100 * nt.fapu.MW                        # left outer corner 100 MW out
    q[m.index("4.3"), 1] += 50 * nt.fapu.ENS                        # left brow up
    v = ex.measure(q).values
    assert v[4 - 1] == pytest.approx(200, abs=1e-6)                 # lower_t_midlip
    assert v[53 - 1] == pytest.approx(100, abs=1e-6)                # stretch_l_cornerlip_o
    assert v[33 - 1] == pytest.approx(50, abs=1e-6)                 # raise_l_m_eyebrow
    q = p.copy()
    q[list(T.JAW_LANDMARKS), 1] -= 300 * nt.fapu.MNS                # the mandible drops
    assert ex.measure(q).values[3 - 1] == pytest.approx(300, abs=1e-6)


def test_eyelids_close_from_the_lid_gap_and_gaze_from_the_iris():
    p = _canonical_points()
    nt = T.calibrate(p[None])
    ex = T.FapExtractor(nt, smoothing=False)
    m = T.landmark_map()
    q = p.copy()
    gap = nt.lid_gap[0]
    q[m.index("3.1"), 1] -= gap * (1 - T.CLOSED_GAP)                 # the left upper lid comes down
    meas = ex.measure(q)
    assert meas.closure[0] == pytest.approx(1.0)
    assert meas.values[19 - 1] + meas.values[21 - 1] == pytest.approx(1024)
    assert meas.values[19 - 1] > 0.9 * 1024                          # the upper lid did it
    assert meas.closure[1] == pytest.approx(0.0, abs=1e-9)
    q = p.copy()
    r = T.EYE_RADIUS_ES0 * nt.fapu.ES0
    q[473, 0] += r * np.sin(0.2)                                     # the left iris looks left
    v = ex.measure(q).values
    assert v[23 - 1] * tables.AU == pytest.approx(0.2, abs=1e-6)
    assert abs(v[24 - 1]) < 1e-6


def test_the_filter_smooths_jitter_but_never_a_blink():
    p = _canonical_points()
    nt = T.calibrate(p[None])
    ex = T.FapExtractor(nt)
    m = T.landmark_map()
    rng = np.random.default_rng(1)
    raw, smooth = [], []
    for i in range(60):
        q = p + rng.normal(0, 0.003 * nt.fapu.ES0, p.shape) * (np.arange(len(p)) < 468)[:, None]
        q[list(T.STABLE_LANDMARKS)] = p[list(T.STABLE_LANDMARKS)]
        raw.append(ex.measure(q).values[52 - 1])
        smooth.append(ex.step(q, 0.04)[52 - 1])
    assert np.std(smooth[10:]) < 0.7 * np.std(raw[10:])
    # one closed frame: it comes through whole
    q = p.copy()
    q[m.index("3.1"), 1] -= nt.lid_gap[0] * (1 - T.CLOSED_GAP)
    q[m.index("3.2"), 1] -= nt.lid_gap[1] * (1 - T.CLOSED_GAP)
    out = ex.step(q, 0.04)
    assert out[19 - 1] + out[21 - 1] == pytest.approx(1024, rel=1e-6)


def test_no_face_holds_then_returns_to_neutral():
    p = _canonical_points()
    nt = T.calibrate(p[None])
    ex = T.FapExtractor(nt, smoothing=False)
    q = p.copy()
    q[list(T.JAW_LANDMARKS), 1] -= 300 * nt.fapu.MNS
    assert ex.step(q, 0.04)[2] == pytest.approx(300)
    held = [ex.step(None, 0.04)[2] for _ in range(int(T.HOLD_S / 0.04))]
    assert np.allclose(held, 300)
    later = [ex.step(None, 0.04)[2] for _ in range(int(T.RETURN_S / 0.04) + 2)]
    assert later[-1] == 0 and np.all(np.diff(later) <= 1e-9)
    assert ex.step(p, 0.04)[2] == pytest.approx(0, abs=1e-6)           # the face is back


def _collapsed(p, how):
    """``p`` with its landmarks collapsed as FaceMesh may give them for a face at the
    image's border: all in one place, all on one line, or not finite."""
    q = p.copy()
    if how == "point":
        q[:] = q[0]
    elif how == "line":
        q[:] = np.linspace(0, 1, len(q))[:, None] * [3.0, 1.0, 0.5] + [7.0, -2.0, 1.0]
    elif how == "stable":
        q[list(T.STABLE_LANDMARKS)] = q[T.STABLE_LANDMARKS[0]]      # only the pose's landmarks
    else:
        q[5] = np.nan
    return q


@pytest.mark.parametrize("how", ["point", "line", "stable", "nan"])
def test_a_frame_whose_landmarks_collapsed_counts_as_no_face(how):
    """fit_similarity refuses such points (DegenerateFit): the extractor takes the frame
    as one without a face -- the last FAPs held, then eased to neutral -- and a good
    frame afterwards is measured again."""
    p = _canonical_points()
    nt = T.calibrate(p[None])
    ex = T.FapExtractor(nt, smoothing=False)
    q = p.copy()
    q[list(T.JAW_LANDMARKS), 1] -= 300 * nt.fapu.MNS
    assert ex.step(q, 0.04)[2] == pytest.approx(300)
    bad = _collapsed(q, how)
    assert not T.has_pose(bad) and T.has_pose(q)
    held = [ex.step(bad, 0.04) for _ in range(int(T.HOLD_S / 0.04))]
    assert np.isfinite(held).all() and np.allclose(np.array(held)[:, 2], 300)
    assert ex.last_measure is None
    later = [ex.step(bad, 0.04)[2] for _ in range(int(T.RETURN_S / 0.04) + 2)]
    assert later[-1] == 0 and np.all(np.diff(later) <= 1e-9)
    assert ex.step(q, 0.04)[2] == pytest.approx(300)                # a face again: measured from it


def test_the_neutral_face_is_measured_on_the_frames_with_a_pose():
    p = _canonical_points()
    good = T.calibrate(p[None])
    nt = T.calibrate(np.stack([_collapsed(p, "point"), p, _collapsed(p, "nan")]))
    assert np.allclose(nt.reference, good.reference) and nt.fapu.ES0 == pytest.approx(good.fapu.ES0)
    from mpeg4face.decoder.errors import InputError

    with pytest.raises(InputError, match="no frame with a face"):
        T.calibrate(np.stack([_collapsed(p, "point"), _collapsed(p, "line")]), source="cam")


class _FakeMesh:
    """FaceMesh's stand-in: the landmarks of a list of camera points (None: no face)."""

    def __init__(self, frames, size):
        self.frames, self.size, self.i = list(frames), size, 0

    def process(self, rgb):
        pts = self.frames[self.i]
        self.i += 1
        if pts is None:
            return None
        w, h = self.size
        return np.stack([pts[:, 0] / w, -pts[:, 1] / h, -pts[:, 2] / w], axis=1).astype(np.float32)

    def close(self):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _frames_with_collapses(fps=25):
    p = _canonical_points() + [320.0, -240.0, 0.0]
    q = p.copy()
    q[list(T.JAW_LANDMARKS), 1] -= 5.0
    frames = [p] * fps + [q] * 5 + [_collapsed(q, "point")] * 3 + [_collapsed(q, "line")] * 2 + [q] * 3
    frames.insert(3, _collapsed(p, "point"))          # one in the neutral second as well
    return frames


def test_the_live_tracker_takes_collapsed_landmarks_as_no_face():
    """send --track's per-frame step (LiveTracker.feed) never fails on them."""
    from mpeg4face.encoder.track import LiveTracker

    size = (640, 480)
    frames = _frames_with_collapses()
    tracker = LiveTracker(25.0, size, smoothing=False, mesh=_FakeMesh(frames, size))
    rgb = np.zeros((480, 640, 3), np.uint8)
    out = [tracker.feed(rgb) for _ in frames]
    assert tracker.calibrated and tracker.neutral.frames == (0, 26)      # the collapsed frame skipped
    values = np.stack([v for v in out if v is not None])
    assert np.isfinite(values).all()
    jaw = values[:, 2]
    assert jaw[-1] > 50 and np.allclose(jaw[-8:-3], jaw[-9])        # held through the collapsed frames
    assert tracker.last_landmarks is not None


def test_track_video_takes_collapsed_landmarks_as_no_face(monkeypatch):
    """track's pipeline: such frames are frames without a face (held FAPs, an event),
    never the command's error."""
    from mpeg4face.encoder import track as track_module
    from mpeg4face.encoder import tracker

    size = (640, 480)
    frames = _frames_with_collapses()

    class Video:
        def __init__(self, path):
            self.info = type("Info", (), {"fps": 25.0, "size": size, "frames": len(frames)})()

        def frames(self):
            for _ in frames:
                yield np.zeros((480, 640, 3), np.uint8)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            pass

    monkeypatch.setattr(tracker, "VideoSource", Video)
    monkeypatch.setattr(tracker, "FaceMesh", lambda: _FakeMesh(frames, size))
    result = track_module.track_video("x.mp4", smoothing=False)
    n = len(frames)
    assert result.found.tolist() == [i != 3 and not n - 8 <= i < n - 3 for i in range(n)]
    assert "no face from frame 3 (0.12 s)" in result.events and f"no face from frame {n - 8} (1.24 s)" in result.events
    v = result.sequence.values
    assert v[-4, 2] > 50 and np.array_equal(v[n - 8:n - 3, 2], np.full(5, v[n - 9, 2]))
    assert result.neutral.frames == (0, 26)


# ------------------------------------------------------------------ with MediaPipe
mp_needed = pytest.mark.skipif(not __import__("importlib").util.find_spec("mediapipe"),
                               reason="needs the track extra: pip install -e '.[track]'")


def _video(path, frames, fps=25.0):
    from mpeg4face.render.video import VideoWriter

    h, w = frames[0].shape[:2]
    with VideoWriter(path, (w, h), fps) as v:
        for f in frames:
            v.write(f)


@pytest.fixture(scope="module")
def identity_video(tmp_path_factory, identities):
    """A personalised test identity, 1 s neutral then speaking, rendered to MP4."""
    from mpeg4face.decoder.face.head import load_generic_head
    from mpeg4face.decoder.personalise.pipeline import personalise
    from mpeg4face.decoder.stream.fap_file import read_fap
    from mpeg4face.decoder.stream.high_level import resolve_sequence
    from trackkit import padded, render_frames

    ident = identities.make_identity(5, strength=2.5)
    head = personalise(load_generic_head(), identities.make_fdp(ident, 5)).head
    seq = padded(read_fap(os.path.join(SAMPLES, "smile.fap")))
    frames = render_frames(resolve_sequence(seq, True)[:60], head)
    path = str(tmp_path_factory.mktemp("track") / "person.mp4")
    _video(path, frames)
    return path, ident


def _surface_distance(a, b):
    from scipy.spatial import cKDTree

    return float(cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean()) / 2


@mp_needed
def test_the_camera_fdp_brings_the_head_closer_to_the_person(identity_video, tmp_path):
    from mpeg4face.decoder.face.head import load_generic_head
    from mpeg4face.decoder.fdp.definition import read_fdp
    from mpeg4face.decoder.personalise.feature_points import fit_similarity
    from mpeg4face.decoder.personalise.pipeline import personalise

    path, ident = identity_video
    r = run_cli("track", path, "--out", str(tmp_path / "p.fap"), "--fdp-out", str(tmp_path / "p.json"))
    assert r.returncode == 0, r.stderr
    fdp = read_fdp(str(tmp_path / "p.json"))
    assert fdp.texture is not None and fdp.calibration is not None and len(fdp.points) >= 50
    generic = load_generic_head()
    result = personalise(generic, fdp)
    skin = generic.part("skin")
    face = skin.start + np.flatnonzero(generic.positions[skin, 2] > generic.positions[skin, 2].mean())
    truth = ident.positions[face]

    def dist(pos):
        sim = fit_similarity(pos[face], truth)                     # the FDP's scale is assumed
        return _surface_distance(sim.apply(pos[face]), truth)

    before, after = dist(generic.positions), dist(result.head.positions)
    assert after < before, (before, after)          # measured: 0.0261 vs 0.0275 dm (docs/tracking.md)


@mp_needed
def test_track_writes_the_stream_the_fdp_and_a_preview(identity_video, tmp_path):
    from mpeg4face.decoder.stream.fap_file import read_fap
    from mpeg4face.render.video import probe

    path, _ = identity_video
    out, fdp, prev = tmp_path / "t.fap", tmp_path / "t.json", tmp_path / "t.mp4"
    r = run_cli("track", path, "--out", str(out), "--fdp-out", str(fdp), "--preview", str(prev),
                "--neutral-frames", "0:20")
    assert r.returncode == 0, r.stderr
    seq = read_fap(str(out))
    assert len(seq) == 60 and seq.fps == 25
    smile = seq.values[-1]
    assert smile[53 - 1] > 40 and smile[54 - 1] > 40                  # the smile stretches the corners
    doc = json.loads(fdp.read_text())
    assert (tmp_path / doc["texture"]["image"]).exists() and (tmp_path / doc["calibration_mesh"]).exists()
    streams = probe(str(prev))["streams"]
    assert streams[0]["width"] == 1024 and int(streams[0]["nb_read_frames"]) == 60
    assert "neutral from frames 0..19" in r.stderr


@mp_needed
def test_no_face_a_face_that_leaves_and_corrupt_files(tmp_path, identity_video):
    import cv2

    blank = [np.full((256, 256, 3), 90, np.uint8) for _ in range(10)]
    _video(str(tmp_path / "blank.mp4"), blank)
    r = run_cli("track", str(tmp_path / "blank.mp4"), "--out", str(tmp_path / "b.fap"))
    assert r.returncode == 2 and "no face was found" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "b.fap").exists()
    (tmp_path / "bad.mp4").write_bytes(os.urandom(5000))
    r = run_cli("track", str(tmp_path / "bad.mp4"), "--out", str(tmp_path / "c.fap"))
    assert r.returncode == 2 and "bad.mp4" in r.stderr and "Traceback" not in r.stderr
    r = run_cli("track", str(tmp_path / "missing.mp4"))
    assert r.returncode == 2 and "no such file" in r.stderr
    path, _ = identity_video
    data = open(path, "rb").read()
    (tmp_path / "cut.mp4").write_bytes(data[: len(data) * 2 // 3])         # cut short: the frames up to there
    r = run_cli("track", str(tmp_path / "cut.mp4"), "--out", str(tmp_path / "cut.fap"))
    assert r.returncode == 0 and "of the 60 its header announces" in r.stderr, r.stderr
    # the face leaves for 40 frames (1.6 s) and comes back
    path, _ = identity_video
    cap = cv2.VideoCapture(path)
    frames = []
    while True:
        ok, bgr = cap.read()
        if not ok:
            break
        frames.append(bgr[..., ::-1].copy())
    gone = frames[:30] + [np.full_like(frames[0], 60)] * 40 + frames[30:]
    _video(str(tmp_path / "gone.mp4"), gone)
    r = run_cli("track", str(tmp_path / "gone.mp4"), "--out", str(tmp_path / "g.fap"))
    assert r.returncode == 0, r.stderr
    assert "no face from frame 30" in r.stderr and "the face is back at frame 70" in r.stderr
    from mpeg4face.decoder.stream.fap_file import read_fap

    v = read_fap(str(tmp_path / "g.fap")).values
    assert np.array_equal(v[31], v[29]) or np.abs(v[31] - v[29]).max() <= 1     # held
    assert np.abs(v[69]).max() == 0                                    # then neutral


def test_without_the_extra_track_says_how_to_install_it(tmp_path):
    blocker = tmp_path / "block"
    blocker.mkdir()
    (blocker / "mediapipe.py").write_text("raise ImportError('blocked for the test')\n")
    r = run_cli_env("track", "x.mp4", env={"PYTHONPATH": str(blocker)})
    assert r.returncode == 2, r.stderr
    assert "pip install -e '.[track]'" in r.stderr and "Traceback" not in r.stderr


@mp_needed
@pytest.mark.parametrize("coding", [[], ["--max-error", "0.1"]], ids=["quant", "max-error"])
def test_send_track_puts_the_tracked_face_into_a_call(identity_video, tmp_path, coding):
    from mpeg4face.decoder.stream.fap_file import read_fap

    path, _ = identity_video
    serve = subprocess.Popen([sys.executable, "-m", "mpeg4face", "serve", "--listen", "127.0.0.1:0",
                              "--exit-after", "60"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url = serve.stdout.readline().strip()
        recv = subprocess.Popen([sys.executable, "-m", "mpeg4face", "receive", f"{url}/room", "--record",
                                 str(tmp_path / "got.fap"), "--exit-after", "12", "--stats",
                                 str(tmp_path / "s.json")], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        import time

        time.sleep(1.5)
        r = run_cli("send", f"{url}/room/cam", "--track", path, *coding, timeout=60)
        assert r.returncode == 0, r.stderr
        assert "tracked frames" in r.stderr
        recv.wait(30)
        stats = json.loads((tmp_path / "s.json").read_text())
        cam = stats["participants"]["cam"]
        assert cam["personalised"] and cam["lost"] == 0
        got = read_fap(str(tmp_path / "got.fap"))
        assert len(got) >= 30                                         # 60 frames less the calibration second
        from mpeg4face.decoder.stream.high_level import resolve_sequence

        # the smile arrived: shown at the end (the coder need not resend a held FAP in the last frame)
        assert resolve_sequence(got)[-1][53 - 1] > 40
    finally:
        serve.terminate()
        serve.wait(10)
