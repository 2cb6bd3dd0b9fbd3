"""``mpeg4face bench``: the project's speed measurements (medians over repeated runs).

Rows (later issues add theirs; the live-call rows are in :mod:`.bench_call`):

* model load: reading the generic head from the package data (uncached);
* first frame: creating an EGL context, the scene and the framebuffers, and rendering
  and reading back the first frame;
* shell to PNG: ``mpeg4face render --out neutral.png`` as a fresh process;
* normals: recomputing the vertex normals of a deformed head (numpy);
* steady frames/s: per frame, a new pose (positions changed), normals, upload, draw
  with multisampling, resolve and read-back of the pixels; once with the head moving
  and the lips sealed (the mouth interior is skipped), once with every part drawn;
* FAP rig build, deformation per frame with all 66 low-level FAPs active, and headless
  playback with per-frame deformation against the same loop drawing a static mesh.
"""
from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

from .benchrows import median_time as _median_time
from .benchrows import row as _row
from .benchrows import synthetic_fap_stream


def _personalisation_rows(head, repeat: int) -> list[dict]:
    from .decoder.face.rig import FaceRig, generic_rig
    from .decoder.fdp.definition import FaceDefinition
    from .decoder.personalise.dffd import dffd_weights
    from .decoder.personalise.feature_points import fit_similarity
    from .decoder.personalise.pipeline import personalise

    rows = []
    generic = head.feature_points.positions(head.positions)
    times = []
    for _ in range(max(1, min(repeat, 2))):
        t0 = time.perf_counter()
        weights = dffd_weights(head.positions, generic, use_cache=False)
        times.append(time.perf_counter() - t0)
    rows.append(_row(f"Sibson coordinates, all {head.n_vertices} vertices of the generic head", statistics.median(times),
                     "s", "<= 5 s", times))
    ids = _identities()
    if ids is not None:
        person = ids.make_identity(7)
        fdp = ids.make_fdp(person, 7)
    else:                                     # installed without the repository: a warped copy
        fp = head.feature_point_positions()
        fdp = FaceDefinition({k: v * (1.05, 0.97, 1.0) for k, v in fp.items()}, "warped")
    from dataclasses import replace as _replace

    from .decoder.personalise import prior as _prior

    t0 = time.perf_counter()
    _prior.prior_data.cache_clear()
    _prior.identity_prior(_replace(head, _cache={}))
    rows.append(_row("shape prior: its 60 modes read and put on the head (once per process)",
                     (time.perf_counter() - t0) * 1e3, "ms", "", None))
    personalise(head, fdp, weights)                   # the prior on this head, once
    med, s = _median_time(lambda: personalise(head, fdp, weights), repeat)
    rows.append(_row("personalise from an FDP with the shape prior, cached weights and registration (align + fit, "
                     "DFFD, FAPUs)", med * 1e3, "ms", "<= 100 ms", s))
    med, s = _median_time(lambda: personalise(head, fdp, weights, prior=False), repeat)
    rows.append(_row("personalise from an FDP without the prior (--no-prior)", med * 1e3, "ms", "", s))
    result = personalise(head, fdp, weights)
    template = generic_rig()
    med, s = _median_time(lambda: FaceRig(result.head, template=template), repeat)
    rows.append(_row("carry the FAP rig over to the personalised head", med * 1e3, "ms", "", s))
    if ids is not None:
        from .decoder.face.head import MATERIALS
        from .decoder.face.mesh import surface_distance

        fp0 = head.feature_point_positions()
        p = head.positions
        face = np.zeros(len(p), bool)
        face[head.part("skin")] = True
        face &= (head.material == MATERIALS["skin"]) & (p[:, 2] > fp0["10.9"][2] + 0.1) \
            & (p[:, 1] > fp0["2.1"][1]) & (p[:, 1] < fp0["11.1"][1])
        idx = np.flatnonzero(face)
        tri = head.part_triangles("skin")
        tri = tri[np.all(face[tri], axis=1)]

        def two_sided(a, b):
            d = np.r_[surface_distance(a[idx], b, tri), surface_distance(b[idx], a, tri)]
            return float(np.sqrt((d ** 2).mean()))

        ours, base, plain = [], [], []
        for seed in range(1, 6):
            idn = ids.make_identity(seed)
            fdp = ids.make_fdp(idn, seed)
            res = personalise(head, fdp, weights)
            truth = fit_similarity(idn.feature_points, res.targets).apply(idn.positions)
            ours.append(two_sided(res.head.positions, truth))
            res0 = personalise(head, fdp, weights, prior=False)
            truth0 = fit_similarity(idn.feature_points, res0.targets).apply(idn.positions)
            plain.append(two_sided(res0.head.positions, truth0))
            base.append(two_sided(fit_similarity(generic, res0.targets).apply(p), truth0))
        ratio = [a / b for a, b in zip(ours, base)]
        ratio0 = [a / b for a, b in zip(plain, base)]
        rows.append(_row("test identities: face surface RMS, personalised (shape prior + DFFD)",
                         statistics.median(ours) * 100, "mm", "", ours))
        rows.append(_row("test identities: face surface RMS, DFFD alone (--no-prior)", statistics.median(plain) * 100,
                         "mm", "", plain))
        rows.append(_row("test identities: face surface RMS, similarity fit only", statistics.median(base) * 100, "mm", "",
                         base))
        rows.append(_row("test identities: personalised (prior + DFFD) / similarity-only", statistics.median(ratio), "x",
                         "<= 0.5", ratio))
        rows.append(_row("test identities: DFFD alone / similarity-only", statistics.median(ratio0), "x", "", ratio0))
    return rows


def _texture_and_calibration_rows(head, repeat: int) -> list[dict]:
    """Issue 6: photo texture fitting, calibration-mesh fitting and its accuracy."""
    from .decoder.fdp.definition import read_fdp
    from .decoder.fdp.image_file import read_image
    from .decoder.personalise.dffd import dffd_weights
    from .decoder.personalise.pipeline import personalise
    from .decoder.personalise.texture_fit import fit_texture

    rows = []
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    sample = os.path.join(root, "samples", "astronaut.json")
    weights = dffd_weights(head.positions, head.feature_points.positions(head.positions))
    if os.path.exists(sample):
        fdp = read_fdp(sample)
        person = personalise(head, fdp, weights).head
        img = read_image(fdp.texture_image)
        med, s = _median_time(lambda: fit_texture(person, fdp.texture_coords, img, source=fdp.texture_image), repeat)
        rows.append(_row("texture fitting from a photo (astronaut sample: 54 points, 512x512)", med * 1e3, "ms",
                         "<= 200 ms", s))
    ids = _identities()
    if ids is None:
        return rows
    try:
        import fast_simplification  # noqa: F401  (the scans are remeshed with it)
    except ImportError:
        return rows
    from scipy.spatial import cKDTree

    from .decoder.face.head import MATERIALS
    from .decoder.face.mesh import surface_distance
    from .decoder.fdp.surface import Surface
    from .decoder.personalise.calibration import fit_to_surface

    p = head.positions
    fp0 = head.feature_point_positions()
    face = np.zeros(len(p), bool)
    face[head.part("skin")] = True
    face &= (head.material == MATERIALS["skin"]) & (p[:, 2] > fp0["10.9"][2] + 0.1) \
        & (p[:, 1] > fp0["2.1"][1]) & (p[:, 1] < fp0["11.1"][1])
    tri = head.part_triangles("skin")
    outer = tri[np.all(head.material[tri] == MATERIALS["skin"], axis=1)]
    height = float(np.ptp(p[:, 1]))

    def two_sided(pos, surf, region):
        """fitted face -> scan, and the scan's face (its points nearest to the face of
        ``region``) -> the fitted outer skin; in % of the head's height"""
        d1 = surface_distance(pos[face], surf.positions, surf.triangles)
        _, near = cKDTree(region).query(surf.positions)
        d2 = surface_distance(surf.positions[face[near]], pos, outer)
        return np.r_[d1, d2] / height * 100

    n0 = np.cross(p[tri[:, 1]] - p[tri[:, 0]], p[tri[:, 2]] - p[tri[:, 0]])
    real = np.linalg.norm(n0, axis=1) > 1e-10

    def flips(pos):
        n1 = np.cross(pos[tri[:, 1]] - pos[tri[:, 0]], pos[tri[:, 2]] - pos[tri[:, 0]])
        return int((np.einsum("ij,ij->i", n0, n1)[real] <= 0).sum())

    times, stats, base, snap, flip_fit, flip_snap = [], [], [], [], [], []
    for seed in range(1, 6):
        idn = ids.make_identity(seed)
        scan = ids.make_scan(idn, seed, triangles=10000)
        res = personalise(head, ids.make_fdp(idn, seed), weights)
        surf = Surface(res.transform.apply(scan.positions), scan.triangles)
        t0 = time.perf_counter()
        fit = fit_to_surface(res.head, surf, res.targets, weights)
        times.append(time.perf_counter() - t0)
        stats.append(two_sided(fit.positions, surf, res.head.positions))
        flip_fit.append(flips(fit.positions))
        base.append(two_sided(res.head.positions, surf, res.head.positions))
        snapped = res.head.positions.copy()
        _, k = cKDTree(surf.positions).query(snapped[face])
        snapped[face] = surf.positions[k]
        snap.append(two_sided(snapped, surf, res.head.positions))
        flip_snap.append(flips(snapped))
    rows.append(_row("calibration fitting against a 10,000-triangle scan (5 test identities)", statistics.median(times),
                     "s", "<= 2 s", times))
    for name, data in (("fitted", stats), ("feature points only", base), ("snapped to the nearest scan vertex", snap)):
        mean = [float(d.mean()) for d in data]
        p95 = [float(np.percentile(d, 95)) for d in data]
        mx = [float(d.max()) for d in data]
        target = ("<= 0.1 %", "<= 0.3 %") if name == "fitted" else ("", "")
        rows.append(_row(f"calibration, {name}: face distance both ways, mean (% of head height)",
                         statistics.median(mean), "%", target[0], mean))
        rows.append(_row(f"calibration, {name}: 95th percentile", statistics.median(p95), "%", target[1], p95))
        rows.append(_row(f"calibration, {name}: max", statistics.median(mx), "%", "", mx))
    rows.append(_row("calibration, fitted: flipped triangles", float(statistics.median(flip_fit)), "", "0", flip_fit))
    rows.append(_row("calibration, snapped to the nearest scan vertex: flipped triangles",
                     float(statistics.median(flip_snap)), "", "", flip_snap))
    # face-only scans (cut in front of the ears and below the hairline): the shape prior
    # completes the head; the face distance is measured where the scan reaches
    from .decoder.personalise.prior import identity_prior

    prior = identity_prior(head)
    times, means = [], []
    labels = head.feature_points.labels
    for seed in range(1, 6):
        idn = ids.make_identity(seed)
        scan = ids.make_face_scan(idn, seed, triangles=10000)
        res = personalise(head, ids.make_fdp(idn, seed), weights)
        surf = Surface(res.transform.apply(scan.positions), scan.triangles)
        t0 = time.perf_counter()
        fit = fit_to_surface(res.head, surf, res.targets, weights, prior, head.positions)
        times.append(time.perf_counter() - t0)
        fp = idn.feature_points
        covered = face & (idn.positions[:, 2] > max(fp[labels.index("10.9")][2], fp[labels.index("10.10")][2]) + 0.05) \
            & (idn.positions[:, 1] < fp[labels.index("11.1")][1] - 0.05)
        d1 = surface_distance(fit.positions[covered], surf.positions, surf.triangles)
        _, near = cKDTree(res.head.positions).query(surf.positions)
        d2 = surface_distance(surf.positions[covered[near]], fit.positions, outer)
        means.append(float(np.r_[d1, d2].mean() / height * 100))
    rows.append(_row("calibration, face-only scan completed by the shape prior (5 test identities)",
                     statistics.median(times), "s", "<= 2 s", times))
    rows.append(_row("calibration, face-only scan: face distance both ways where the scan reaches, mean (% of H)",
                     statistics.median(means), "%", "<= 0.1 %", means))
    return rows


SAY_TEXT = ("The quick brown fox jumps over the lazy dog, and my big black cat watches him from the warm "
            "wooden porch while the morning sun comes up behind the hills. Then it begins to rain.")


def _lipsync_rows(repeat: int) -> list[dict]:
    """say: eSpeak NG's own time, then ours (phoneme mapping, coarticulation, FAP
    stream, .fap and WAV writing), and high-level resolution of the stream."""
    import tempfile

    from .decoder.errors import Mpeg4FaceError
    from .decoder.stream.fap_file import write_fap
    from .decoder.stream.high_level import resolve_sequence
    from .encoder.lipsync import lipsync_sequence

    try:
        from .audio import write_wav
        from .encoder.espeak import synthesize

        speech = synthesize(SAY_TEXT, rate=160)
    except Mpeg4FaceError as exc:
        return [{"metric": "say", "median": f"n/a ({exc})", "unit": "", "target": "", "runs": 0}]
    esp = []
    for _ in range(repeat):
        esp.append(synthesize(SAY_TEXT, rate=160).seconds["espeak"])
    with tempfile.TemporaryDirectory() as folder:
        def ours():
            seq, _ = lipsync_sequence(speech.phonemes, speech.duration, 25.0, [(1, 30)])
            write_fap(os.path.join(folder, "s.fap"), seq)
            write_wav(os.path.join(folder, "s.wav"), speech.samples, speech.rate)
            return seq

        med, s = _median_time(ours, repeat)
        seq = ours()
        med_r, s_r = _median_time(lambda: resolve_sequence(seq), repeat)
    label = f"{speech.duration:.1f}-second sentence"
    return [_row(f"say, {label}: eSpeak NG synthesis (theirs)", statistics.median(esp), "s", "", esp),
            _row(f"say, {label}: lip sync + .fap + WAV (ours, excluding eSpeak)", med, "s", "<= 1 s", s),
            _row(f"visemes + expression resolved to low-level FAPs, {len(seq)} frames", med_r * 1e3, "ms", "", s_r)]


def _identities():
    """The test-identity generator (tools/identities.py) when running from a checkout."""
    import importlib.util

    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tools", "identities.py")
    if not os.path.exists(path):
        return None
    spec = importlib.util.spec_from_file_location("mpeg4face_identities", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _stream_file(stream, folder: str) -> str:
    from .decoder.stream.fap_file import FapSequence, write_fap

    seq = FapSequence.empty(25.0, "bench", len(stream))
    seq.masks[:, 2:] = True
    seq.values[:] = np.round(np.asarray(stream)).astype(np.int32)
    path = os.path.join(folder, "bench.fap")
    write_fap(path, seq)
    return path


def _display():
    """A DISPLAY to run the player on: the user's, or a private Xvfb (None if neither)."""
    import shutil

    if os.environ.get("DISPLAY"):
        return os.environ["DISPLAY"], None
    exe = shutil.which("Xvfb")
    if not exe:
        return None, None
    r, w = os.pipe()
    proc = subprocess.Popen([exe, "-displayfd", str(w), "-screen", "0", "1280x1024x24", "-nolisten", "tcp"],
                            pass_fds=(w,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(w)
    with os.fdopen(r) as fh:
        number = fh.readline().strip()
    return (f":{number}", proc) if number else (None, proc)


def _window_and_video_rows(stream, repeat: int) -> list[dict]:
    import json

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        fap = _stream_file(stream, tmp)
        display, xvfb = _display()
        try:
            if display is None:
                rows.append({"metric": "window playback", "median": "n/a (no display, no Xvfb)", "unit": "",
                             "target": "", "runs": 0})
            else:
                env = {**os.environ, "DISPLAY": display}
                crashes: list[int] = []
                for label, extra in (("25 fps stream", []), ("turntable: every frame re-rendered",
                                                              ["--turntable", "30"])):
                    stats = []
                    for k in range(max(1, min(repeat, 3))):
                        status = os.path.join(tmp, f"status{k}.json")
                        cmd = [sys.executable, "-m", "mpeg4face", "play", "--fap", fap, "--loop",
                               "--exit-after", "4", "--size", "800x800", "--status-file", status, *extra]
                        run = subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                        if run.returncode < 0:
                            # killed by a signal: a rare crash of the player under Xvfb (seen
                            # once, SIGSEGV). Counted in a row of its own, and run again once
                            crashes.append(-run.returncode)
                            run = subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                        if run.returncode:
                            raise subprocess.CalledProcessError(run.returncode, cmd)
                        with open(status) as fh:
                            stats.append(json.load(fh))
                    shown = [s["presented"] / s["seconds"] for s in stats]
                    drawn = [s["rendered"] / s["seconds"] for s in stats]
                    rows.append(_row(f"window 800x800 4x MSAA (Xvfb), {label}: frames shown/s",
                                     statistics.median(shown), "frames/s", ">= 60" if not extra else "", shown))
                    rows.append(_row(f"window 800x800 4x MSAA (Xvfb), {label}: 3D frames drawn/s",
                                     statistics.median(drawn), "frames/s", "", drawn))
                    if not extra:
                        rows.append(_row("window, 25 fps stream: dropped frames in 4 s",
                                         float(statistics.median([s["dropped"] for s in stats])), "frames", "0",
                                         None))
                rows.append(_row("window player runs killed by a signal (each run again once)"
                                 + (f": signals {sorted(set(crashes))}" if crashes else ""),
                                 float(len(crashes)), "runs", "0", None))
        finally:
            if xvfb is not None:
                xvfb.terminate()
                xvfb.wait()
        import shutil

        if shutil.which("ffmpeg"):
            speed = []
            for k in range(max(1, min(repeat, 3))):
                out = os.path.join(tmp, f"v{k}.mp4")
                t0 = time.perf_counter()
                subprocess.run([sys.executable, "-m", "mpeg4face", "render", "--fap", fap, "--video", out,
                                "--size", "512x512"], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                speed.append(len(stream) / 25.0 / (time.perf_counter() - t0))
            rows.append(_row(f"video export 512x512 4x MSAA, H.264 ({len(stream)} frames, fresh process)",
                             statistics.median(speed), "x real time", ">= 4", speed))
        else:
            rows.append({"metric": "video export", "median": "n/a (no ffmpeg)", "unit": "", "target": "", "runs": 0})
    return rows


def _head_motion_poses(head, count: int) -> list[np.ndarray]:
    """Rigid nods and turns of the whole head about feature point 7.1 (up to 0.1 rad)."""
    pivot = head.feature_point_positions()["7.1"]
    poses = []
    for k in range(count):
        a = 0.1 * np.sin(2 * np.pi * k / count)
        b = 0.07 * np.cos(2 * np.pi * k / count)
        ca, sa, cb, sb = np.cos(a), np.sin(a), np.cos(b), np.sin(b)
        yaw = np.array([[ca, 0, sa], [0, 1, 0], [-sa, 0, ca]])
        pitch = np.array([[1, 0, 0], [0, cb, -sb], [0, sb, cb]])
        poses.append((head.positions - pivot) @ (yaw @ pitch).T + pivot)
    return poses


ERROR_TARGET_PERCENT = 0.1


def _dpcm_entropy_kbps(res, fq: int, fps: float = 25.0) -> float:
    """Zero-order entropy, in kbit/s at ``fps``, of the inter-plane differences an
    encoding codes (FAPs 3..68 and the FAP 1/2 fields), each FAP on its own: what a
    perfectly adapted model of the FBA syntax would spend, intra planes not counted."""
    from .decoder.stream.bitstream import default_quantisation

    qp, _, _ = default_quantisation()
    rec = res.reconstructed
    bits = 0.0
    columns = [(rec.values[:, k], int(qp[k]) * fq, res.transmitted[:, k]) for k in range(2, rec.values.shape[1])]
    columns += [(rec.visemes[:, j], 1, rec.masks[:, 0]) for j in range(3)]
    columns += [(rec.expressions[:, j], 1, rec.masks[:, 1]) for j in range(4)]
    for col, step, coded in columns:
        pairs = coded[1:] & coded[:-1]           # consecutive planes that both code it
        if not pairs.any():
            continue
        d = (np.diff(col.astype(np.int64)) // max(step, 1))[pairs]
        _, counts = np.unique(d, return_counts=True)
        p = counts / counts.sum()
        bits += float(-(counts * np.log2(p)).sum())
    return bits / len(rec) * fps / 1000


EMOTION_TEXTS = (("I am so glad you could come, this is wonderful news.", 1),
                 ("I am sorry, I really did not want it to end like this.", 2),
                 ("No, this is not what we agreed, and you know it.", 3),
                 ("Did you hear that? Something is moving behind the door.", 4),
                 ("That smells awful, please take it away from the table.", 5),
                 ("What? You mean the whole team is flying to Rio tomorrow?", 6))


def emotion_streams(fps: float = 25.0) -> list[tuple[str, object]]:
    """Six streams like the emotion files other systems write (Xface, VREng): low-level
    FAPs only, lips from ``say``, an expression rising and falling (brows, cheeks, lids,
    mouth corners), blinks and gaze shifts, and a slowly wandering head.  Needs eSpeak
    NG (none without it)."""
    from .decoder.face.idle import idle_overlay
    from .decoder.stream.fap_file import FapSequence
    from .decoder.stream.high_level import expression_values, resolve_sequence
    from .encoder.espeak import synthesize
    from .encoder.lipsync import lipsync_sequence

    out = []
    for i, (text, expression) in enumerate(EMOTION_TEXTS):
        sp = synthesize(text, rate=160)
        lips = resolve_sequence(lipsync_sequence(sp.phonemes, sp.duration, fps)[0]).astype(np.float64)
        n = len(lips)
        t = np.arange(n) / fps
        rise = np.clip(np.minimum(t / 0.6, (t[-1] - t) / 0.6), 0, 1)
        v = lips + rise[:, None] * expression_values(expression, 50)[None]
        v += idle_overlay(n, fps, seed=i)
        rng = np.random.default_rng(100 + i)
        for k, amp in ((47, 2500), (48, 4500), (49, 1500)):               # head pitch, yaw, roll (AU)
            knots = rng.normal(0, amp, int(t[-1] / 0.8) + 3)
            v[:, k] = np.interp(t, np.arange(len(knots)) * 0.8, knots)
        seq = FapSequence.empty(fps, f"emotion{i + 1}", n)
        moving = np.flatnonzero(np.any(np.rint(v[:, 2:]) != 0, axis=0)) + 2
        seq.masks[:, moving] = True
        seq.values[:, moving] = np.rint(v[:, moving]).astype(np.int32)
        out.append((f"emotion {i + 1} (expression {expression}, lips, eyes, head)", seq))
    return out


def _live_rd(seq) -> list:
    """The access units of ``seq`` coded live under the default budget."""
    from .decoder.stream.live import LiveRateEncoder

    enc = LiveRateEncoder(seq.fps, ERROR_TARGET_PERCENT)
    units = []
    for i in range(len(seq)):
        units += [au for au, _ in enc.push(seq.frame_numbers[i], seq.masks[i], seq.values[i], seq.visemes[i],
                                           seq.expressions[i])]
    return units + [au for au, _ in enc.flush()]


def bitstream_rows(repeat: int = 3, extra: tuple[str, ...] = (), quants=(1, 2, 4, 8),
                   rd_plot: str | None = None) -> list[dict]:
    """Rate and distortion of the FBA bitstream on the bundled samples, a sentence from
    ``say`` (when eSpeak NG is there) and any ``extra`` .fap files; encode/decode speed."""
    import lzma

    from .decoder.face.rig import generic_rig
    from .decoder.stream.bitstream import decode_fba, encode_fba
    from .decoder.stream.fap_file import format_fap, read_fap
    from .decoder.stream.high_level import resolve_sequence

    rig = generic_rig()
    head = rig.head
    from .decoder.stream.rate import head_height

    height = head_height()                  # H: the feature points' vertical extent
    here = os.path.dirname(os.path.abspath(__file__))
    samples = os.path.join(os.path.dirname(here), "samples")
    seqs = []
    for name in ("speech.fap", "smile.fap", "look_around.fap", "blink.fap", "head_turn.fap"):
        path = os.path.join(samples, name)
        if os.path.exists(path):
            seqs.append((name, read_fap(path)))
    try:
        from .encoder.espeak import synthesize
        from .encoder.lipsync import lipsync_sequence

        sp = synthesize(SAY_TEXT, rate=160)
        seqs.append(("say (FAP 1 + mouth FAPs)", lipsync_sequence(sp.phonemes, sp.duration, 25.0)[0]))
        seqs.append(("say --visemes-only", lipsync_sequence(sp.phonemes, sp.duration, 25.0, low_level=False)[0]))
        seqs.extend(emotion_streams())
    except Exception:            # eSpeak NG missing: the other rows still come
        pass
    for path in extra:
        seqs.append((os.path.basename(path), read_fap(path)))
    fp_vertices = None
    rows = []
    rd_rates = {25: [], 100: []}

    def fps_of(seq, values):
        return np.stack([np.stack(list(head.feature_points.as_dict(rig.pose(v).positions).values()))
                         for v in values])

    for name, seq in seqs:
        ref = fps_of(seq, resolve_sequence(seq))
        ascii_xz = len(lzma.compress(format_fap(seq).encode("latin-1"), preset=9))
        frames = len(seq)
        results = {}
        # a quick run (tests) sweeps fewer quantisers: the coarsest within the target is then approximate
        for q in range(1, 32) if repeat >= 3 else (1, 2, 3, 4, 6, 8, 12, 16, 24, 31):
            res = encode_fba(seq, quant=q)
            dec, _ = decode_fba(res.data)
            err = float(np.linalg.norm(fps_of(dec, resolve_sequence(dec)) - ref, axis=2).max()) / height * 100
            results[q] = (res.bits / frames * 25 / 1000, err, res)
            if q not in quants and q > max(quants) and err >= ERROR_TARGET_PERCENT:
                break
        for q in quants:
            kbps, err, _ = results[q]
            rows.append(_row(f"bitstream {name}, fap_quant {q}: kbit/s at 25 fps (worst feature-point error "
                             f"{err:.3f} % of head height)", kbps, "kbit/s", "", None))
        from .decoder.stream.rate import encode_rd, error_weights, stream_error

        error_weights()                              # the generic rig, loaded once, not timed
        for label, period in (("1 s", 25), ("4 s", 100)):
            frames_period = int(round(period * seq.fps / 25))
            dt, _ = _median_time(lambda: encode_rd(seq, ERROR_TARGET_PERCENT, max_intra_period=frames_period),
                                 repeat if period == 25 else 1)
            rd = encode_rd(seq, ERROR_TARGET_PERCENT, max_intra_period=frames_period)
            dec, _ = decode_fba(rd.data)
            e = stream_error(seq, dec)
            rd_rates[period].append(rd.bits / frames * 25 / 1000)
            rows.append(_row(f"bitstream {name}: --max-error {ERROR_TARGET_PERCENT} (worst {e.max():.3f} %, mean "
                             f"{e.mean():.3f} % of head height), intra at most every {label}: kbit/s at 25 fps",
                             rd.bits / frames * 25 / 1000, "kbit/s", "<= 2.0" if period == 25 else "<= 1.5", None))
            if period == 25:
                rows.append(_row(f"bitstream {name}: --max-error encoding speed", frames / dt, "frames/s",
                                 ">= 2000", None))
                t0 = time.perf_counter()
                units = _live_rd(seq)
                live_dt = time.perf_counter() - t0
                live_bits = sum(len(u.payload) for u in units) * 8
                rows.append(_row(f"bitstream {name}: live --max-error {ERROR_TARGET_PERCENT} (2-frame look-ahead), AU "
                                 f"payloads / the file encoder's", live_bits / max(rd.bits, 1), "x", "<= 1.15", None))
                rows.append(_row(f"bitstream {name}: live --max-error coding speed", frames / live_dt, "frames/s",
                                 ">= 500", None))
        ok = [q for q, (_, e, _) in results.items() if e < ERROR_TARGET_PERCENT]
        if ok:
            q = max(ok)
            kbps, err, res = results[q]
            size = len(res.data)
            rows.append(_row(f"bitstream {name}: coarsest fap_quant with error < {ERROR_TARGET_PERCENT} % is {q} "
                             f"({err:.3f} %): kbit/s at 25 fps", kbps, "kbit/s", "", None))
            rows.append(_row(f"bitstream {name}: zero-order entropy of the same coded differences (the floor for "
                             f"any adaptive model of this syntax)", _dpcm_entropy_kbps(res, q),
                             "kbit/s", "", None))
            long = encode_fba(seq, quant=q, intra_every=int(round(10 * seq.fps)))
            rows.append(_row(f"bitstream {name}: the same with an intra plane every 10 s instead of 1 s",
                             long.bits / frames * 25 / 1000, "kbit/s", "", None))
            rows.append(_row(f"bitstream {name}: size at fap_quant {q} / ASCII .fap under xz -9 "
                             f"({size} / {ascii_xz} bytes)", size / ascii_xz, "x", "<= 0.2", None))
    if rd_plot:
        from .rd_plot import draw_rd_curves, rd_curve

        budgets = {} if repeat >= 3 else {"budgets": (0.05, 0.2, 1.0)}     # quick runs: three points a curve
        curves = {name: rd_curve(seq, **budgets) for name, seq in seqs if not name.startswith("emotion")}
        curves.update({name.split(" (")[0]: rd_curve(seq, **budgets) for name, seq in seqs
                       if name.startswith("emotion")})
        draw_rd_curves(curves, rd_plot)
        rows.append(_row(f"bitstream: rate-distortion curves of --max-error drawn into {rd_plot}", len(curves),
                         "streams", "", None))
    if rd_rates[25]:
        for period, target in ((25, "<= 2.0 (moonshot 1.5)"), (100, "<= 1.5")):
            rows.insert(0, _row(f"bitstream --max-error {ERROR_TARGET_PERCENT}, intra at most every "
                                f"{period // 25} s: median kbit/s over the {len(rd_rates[period])} streams below",
                                statistics.median(rd_rates[period]), "kbit/s", target, None))
    speech = dict(seqs).get("speech.fap")
    if speech is not None:
        res = encode_fba(speech, quant=4)
        med, s = _median_time(lambda: encode_fba(speech, quant=4), repeat)
        rows.append(_row(f"bitstream encoding, speech.fap fap_quant 4 ({int(speech.masks[0].sum())} FAPs a frame)",
                         len(speech) / med, "frames/s", ">= 2000", [len(speech) / x for x in s]))
        med, s = _median_time(lambda: decode_fba(res.data), repeat)
        rows.append(_row("bitstream decoding, same stream", len(speech) / med, "frames/s", ">= 5000",
                         [len(speech) / x for x in s]))
        rows += _streaming_rows(speech, repeat)
    return rows


def _streaming_rows(speech, repeat: int) -> list[dict]:
    """The live decoder on a 20,000-frame stream (speech.fap repeated) fed in chunks of
    4 kB, 300 kB and 1 MB: its cost per frame must not depend on the chunk size."""
    from .decoder.stream.bitstream import FbaStreamDecoder, encode_fba
    from .decoder.stream.fap_file import FapSequence

    reps = 20000 // len(speech) + 1
    long = FapSequence(speech.version, speech.name, speech.fps, np.tile(speech.masks, (reps, 1)),
                       np.tile(speech.values, (reps, 1)), np.tile(speech.visemes, (reps, 1)),
                       np.tile(speech.expressions, (reps, 1)), np.arange(len(speech) * reps))
    data = encode_fba(long, quant=4).data
    rows = []
    for chunk in (4096, 300_000, 1 << 20):
        def run():
            dec = FbaStreamDecoder()
            for i in range(0, len(data), chunk):
                dec.feed(data[i:i + chunk])
            dec.close()
        med, s = _median_time(run, max(1, min(repeat, 3)))
        rows.append(_row(f"live FBA decoding, {len(long):,} frames fed in {chunk:,}-byte chunks", med / len(long) * 1e6,
                         "us/frame", "same for any chunk", [x / len(long) * 1e6 for x in s]))
    return rows


def run_benchmarks(size=(512, 512), repeat: int = 5, frames: int = 120,
                   bitstream_files: tuple[str, ...] = (), rd_plot: str | None = None) -> list[dict]:
    from .decoder.face.head import load_generic_head
    from .render.offscreen import OffscreenRenderer
    from .render.scene import EyeState

    rows = []
    med, s = _median_time(load_generic_head.__wrapped__, repeat)
    rows.append(_row("model load (generic head)", med * 1e3, "ms", "", s))

    def first_frame():
        r = OffscreenRenderer(size, samples=4)
        r.render()
        r.release()
        r.ctx.release()

    med, s = _median_time(first_frame, repeat)
    rows.append(_row(f"first frame {size[0]}x{size[1]} (context + scene + frame)", med * 1e3, "ms", "", s))

    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "neutral.png")
        cmd = [sys.executable, "-m", "mpeg4face", "render", "--out", out]

        def shell():
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)

        med, s = _median_time(shell, repeat)
    rows.append(_row("shell to neutral.png (512x512, fresh process)", med, "s", "<= 1.5 s", s))

    head = load_generic_head()
    poses = _head_motion_poses(head, 8)
    normals = head.normals
    med, s = _median_time(lambda: [normals(p) for p in poses], repeat)
    rows.append(_row(f"vertex normals per pose ({head.n_vertices} vertices)", med / len(poses) * 1e3, "ms", "", s))

    r = OffscreenRenderer(size, samples=4)
    r.render()
    cam = r.camera("front")

    def steady(pose_list):
        rates = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            for k in range(frames):
                r.render(positions=pose_list[k % len(pose_list)], camera=cam)
            rates.append(frames / (time.perf_counter() - t0))
        return rates

    rates = steady(poses)
    rows.append(_row(f"steady headless frames/s {size[0]}x{size[1]} 4x MSAA, head moving, lips sealed "
                     "(pose+draw+read)", statistics.median(rates), "frames/s", ">= 60", rates))
    # ---- hair, brows and lashes (issue 20) --------------------------------------------
    from .decoder.face.proxies import Look, load_proxy

    bare = r
    r = OffscreenRenderer(size, samples=4, ctx=bare.ctx, look=Look())
    r.render()
    rates = steady(poses)
    rows.append(_row(f"steady headless frames/s {size[0]}x{size[1]} 4x MSAA, head moving, with hair (short02), "
                     "brows and lashes (pose+draw+read)", statistics.median(rates), "frames/s", ">= 60", rates))
    layer = r.scene.proxy_layer
    med, s = _median_time(lambda: [layer.set_positions(poses[k % len(poses)]) for k in range(8)], repeat)
    rows.append(_row("proxies per frame on the CPU (the head's positions texture; the vertex shader poses them)",
                     med / 8 * 1e3, "ms", "", s))
    r.release()
    r = bare
    proxies = [load_proxy(n) for n in ("short02", "eyebrow001", "eyelashes01")]
    med, s = _median_time(lambda: [p.positions(poses[k % len(poses)]) for k in range(8) for p in proxies], repeat)
    rows.append(_row("proxies posed in numpy (hair, brows, lashes; the decoder's reference)", med / 8 * 1e3, "ms",
                     "", s))
    from dataclasses import replace as _replace_head

    bigger = _replace_head(head, positions=head.positions * np.array([1.04, 0.98, 1.03]), _cache={})
    Look().proxies(bigger)                                   # the proxies read once
    med, s = _median_time(lambda: Look().proxies(_replace_head(bigger, _cache={})), repeat)
    rows.append(_row("proxy fitting at personalisation (hair lifted out of a new head's scalp)", med * 1e3, "ms",
                     "<= 20 ms", s))
    rng = np.random.default_rng(1)
    rough = [p + rng.normal(0.0, 0.002, p.shape) for p in poses]
    rates = steady(rough)
    rows.append(_row(f"steady headless frames/s {size[0]}x{size[1]} 4x MSAA, every part drawn "
                     "(lips apart; pose+draw+read)", statistics.median(rates), "frames/s", "", rates))
    rates = []
    r.scene.set_positions(poses[0])
    for _ in range(repeat):
        t0 = time.perf_counter()
        for k in range(frames):
            r.target.multisampled.use()
            r.scene.draw(cam, r.size)
        r.ctx.finish()
        rates.append(frames / (time.perf_counter() - t0))
    rows.append(_row(f"draw only frames/s {size[0]}x{size[1]} 4x MSAA (no pose, no read-back)",
                     statistics.median(rates), "frames/s", "", rates))
    # ---- animation (issue 3) -------------------------------------------------------
    from .decoder.face.rig import generic_rig

    t0 = time.perf_counter()
    rig = generic_rig.__wrapped__()
    rows.append(_row("FAP rig build (generic head, once per head)", (time.perf_counter() - t0) * 1e3, "ms", "", None))
    stream = synthetic_fap_stream(frames)
    med, s = _median_time(lambda: [rig.pose(v) for v in stream], repeat)
    rows.append(_row("deformation per frame, all 66 low-level FAPs active", med / len(stream) * 1e3, "ms",
                     "<= 1 ms", s))

    still = rig.pose(stream[0])       # the "static mesh": one pose of the stream, lips apart

    def playback(animated: bool):
        rates = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            for v in stream:
                pose = rig.pose(v) if animated else still
                r.render(positions=pose.positions, camera=cam, eyes=EyeState(*pose.pupil_scale))
            rates.append(len(stream) / (time.perf_counter() - t0))
        return rates

    static = playback(False)
    animated = playback(True)
    rows.append(_row(f"headless playback {size[0]}x{size[1]} 4x MSAA, static mesh, same content (upload+draw+read)",
                     statistics.median(static), "frames/s", "", static))
    rows.append(_row(f"headless playback {size[0]}x{size[1]} 4x MSAA, per-frame deformation, all FAPs",
                     statistics.median(animated), "frames/s", ">= 60", animated))
    ratio = statistics.median(static) / statistics.median(animated)
    rows.append(_row("animated / static frame time", ratio, "x", "<= 1.15", None))
    # ---- personalisation (issue 5) ---------------------------------------------------
    rows += _personalisation_rows(head, repeat)
    rows += _texture_and_calibration_rows(head, repeat)
    rows += _lipsync_rows(repeat)
    rows += bitstream_rows(repeat, bitstream_files, rd_plot=rd_plot)

    # ---- window playback and video export (issue 4) ----------------------------------
    rows += _window_and_video_rows(stream, repeat)
    from .bench_call import call_rows

    rows += call_rows(quick=repeat < 3)
    from .bench_track import track_rows

    rows += track_rows(quick=repeat < 3)
    from .bench_substitute import substitute_rows

    rows += substitute_rows(repeat, frames)
    from .bench_gltf import gltf_rows, viewer_rows

    rows += gltf_rows(repeat)
    rows += viewer_rows(6.0 if repeat >= 3 else 3.0)
    renderer = r.ctx.info.get("GL_RENDERER", "?")
    rows.append({"metric": "OpenGL renderer", "median": renderer, "unit": "", "target": "", "runs": 0})
    r.release()
    return rows


def format_table(rows: list[dict]) -> str:
    lines = ["| metric | median | unit | target | runs |", "|---|---:|---|---|---:|"]
    for row in rows:
        v = row["median"]
        text = f"{v:.3g}" if isinstance(v, float) and v < 10 else (f"{v:.1f}" if isinstance(v, float) else str(v))
        lines.append(f"| {row['metric']} | {text} | {row['unit']} | {row['target']} | {row['runs']} |")
    return "\n".join(lines)
