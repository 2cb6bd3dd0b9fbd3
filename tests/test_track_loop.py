"""The tracker in a closed loop: FAP streams rendered on the project's own heads (the
generic one, the textured astronaut, a personalised test identity), tracked back with
MediaPipe FaceMesh, and compared with the source per FAP (correlation, RMS error in FAP
units).  Needs the track extra (installed by .ci/run)."""
from __future__ import annotations

import os

import numpy as np
import pytest
from trackkit import blinks, correlation, padded, render_frames, track_frames

pytest.importorskip("mediapipe", reason="the tracker needs the track extra: pip install -e '.[track]'")

from mpeg4face.decoder.face import tables
from mpeg4face.decoder.stream.high_level import resolve_sequence

SAMPLES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "samples")
LIPS = tuple(range(4, 14)) + tuple(range(51, 61))
NEUTRAL = 25


def _say_sequence():
    from mpeg4face.encoder.espeak import synthesize
    from mpeg4face.encoder.lipsync import lipsync_sequence

    speech = synthesize("We promise to be there, my friend; the boat leaves at noon.")
    seq, _ = lipsync_sequence(speech.phonemes, speech.duration, 25.0)
    return seq


def _sample(name):
    from mpeg4face.decoder.stream.fap_file import read_fap

    return read_fap(os.path.join(SAMPLES, name))


def _loop(seq, head=None):
    seq = padded(seq, NEUTRAL / seq.fps)
    src = resolve_sequence(seq, True).astype(float)
    frames = render_frames(src, head)
    out, found, neutral, _ = track_frames(frames, seq.fps, NEUTRAL)
    return {"src": src[NEUTRAL:], "out": out[NEUTRAL:], "found": found, "neutral": neutral}


@pytest.fixture(scope="module")
def loops(identities):
    from mpeg4face.decoder.face.head import load_generic_head
    from mpeg4face.decoder.fdp.definition import read_fdp
    from mpeg4face.decoder.personalise.pipeline import personalise

    generic = load_generic_head()
    astronaut = personalise(generic, read_fdp(os.path.join(SAMPLES, "astronaut.json"))).head
    ident = identities.make_identity(3)
    person = personalise(generic, identities.make_fdp(ident, 3)).head
    say = _say_sequence()
    out = {
        "say": _loop(say),
        "speech": _loop(_sample("speech.fap")),
        "blink": _loop(_sample("blink.fap")),
        "head_turn": _loop(_sample("head_turn.fap")),
        "look_around": _loop(_sample("look_around.fap")),
        "say_astronaut": _loop(say, astronaut),
        "say_identity": _loop(say, person),
    }
    _report(out)
    return out


def _report(loops) -> None:
    """The per-FAP table (pytest -s shows it; the benchmark prints the same)."""
    for name, lp in loops.items():
        rows = []
        for k in range(3, 69):
            s = lp["src"][:, k - 1]
            if np.ptp(s) > 0:
                o = lp["out"][:, k - 1]
                rows.append(f"{tables.fap(k).name}({k}) r={correlation(s, o):.2f} "
                            f"rms={np.sqrt(np.mean((s - o) ** 2)):.0f}")
        print(f"\n{name}: " + "; ".join(rows))


def _r(lp, k):
    return correlation(lp["src"][:, k - 1], lp["out"][:, k - 1])


def _rms_deg(lp, k):
    return float(np.degrees(np.sqrt(np.mean((lp["src"][:, k - 1] - lp["out"][:, k - 1]) ** 2)) * tables.AU))


def test_every_frame_of_the_renders_has_a_face(loops):
    for name, lp in loops.items():
        assert lp["found"].all(), name


@pytest.mark.parametrize("name", ["say", "say_astronaut", "say_identity"])
def test_jaw_and_lips_follow_speech(loops, name):
    lp = loops[name]
    moving = [k for k in LIPS if np.ptp(lp["src"][:, k - 1]) > 0]
    assert len(moving) >= 16
    lips = [_r(lp, k) for k in moving]
    assert np.median(lips) >= 0.85, lips
    assert _r(lp, 3) >= 0.75                          # open_jaw (the target is 0.95: see docs/tracking.md)
    # the mouth corners and the lower lip, the biggest motions, are tracked closely
    for k in (5, 6, 7, 52, 57, 58):
        assert _r(lp, k) >= 0.85, (k, _r(lp, k))


def test_head_rotation_is_within_two_degrees(loops):
    for name in ("head_turn", "speech"):
        lp = loops[name]
        for k in (48, 49, 50):
            assert _rms_deg(lp, k) <= 2.0, (name, k, _rms_deg(lp, k))
    lp = loops["head_turn"]
    for k in (48, 49):
        if np.ptp(lp["src"][:, k - 1]) > 0:
            assert _r(lp, k) >= 0.9


def test_blinks_are_all_detected_and_the_lids_follow(loops):
    lp = loops["blink"]
    for k in (19, 20, 21, 22):
        assert _r(lp, k) >= 0.85, (k, _r(lp, k))
    for top, bottom in ((19, 21), (20, 22)):
        src = (lp["src"][:, top - 1] + lp["src"][:, bottom - 1]) / 1024
        out = (lp["out"][:, top - 1] + lp["out"][:, bottom - 1]) / 1024
        from mpeg4face.encoder.tracking import BLINK_CLOSURE

        # a source blink closes the eye at least half way; the tracker's detector fires
        # at its own threshold
        want, got = blinks(src, 0.5), blinks(out, BLINK_CLOSURE)
        assert want, "the sample blinks"
        for b in want:
            assert any(abs(b - g) <= 2 for g in got), (want, got)
        assert len(got) == len(want)


def test_gaze_follows_the_eyes(loops):
    lp = loops["look_around"]
    moving = [k for k in (23, 24, 25, 26) if np.ptp(lp["src"][:, k - 1]) > 0]
    assert moving
    for k in moving:
        assert _r(lp, k) >= 0.6, (k, _r(lp, k))


def test_still_parts_stay_still(loops):
    """FAPs the source never moves stay near zero: the blink sample has no mouth motion."""
    lp = loops["blink"]
    for k in (3, 4, 5, 6, 7, 51, 52):
        assert np.abs(lp["out"][:, k - 1]).max() < 150, (k, np.abs(lp["out"][:, k - 1]).max())
