"""Lip sync from text: phoneme mapping, coarticulation, closures, the say command."""
import os

import numpy as np
import pytest
from conftest import run_cli, run_cli_env
from mpeg4face.decoder.face import tables
from mpeg4face.decoder.face.rig import generic_rig
from mpeg4face.decoder.stream.fap_file import read_fap
from mpeg4face.decoder.stream.high_level import resolve_sequence
from mpeg4face.encoder.lipsync import Phoneme, lipsync_sequence, normalise_phoneme, phoneme_info

V = {v.name: v.number for v in tables.visemes()}


@pytest.mark.parametrize("name, viseme", [
    ("p", "PP"), ("b", "PP"), ("m", "PP"), ("f", "FF"), ("v", "FF"), ("T", "TH"), ("D", "TH"),
    ("t", "DD"), ("d", "DD"), ("k", "kk"), ("g", "kk"), ("tS", "CH"), ("dZ", "CH"), ("S", "CH"),
    ("s", "SS"), ("z", "SS"), ("n", "nn"), ("l", "nn"), ("r", "RR"), ("A:", "aa"), ("e", "E"),
    ("I", "ih"), ("0", "oh"), ("U", "ou"), ("u:", "ou"), ("w", "ou"),
    # eSpeak's variations: stress and length marks, variants, syllabic and pause forms
    ("'A:", "aa"), (",I", "ih"), ("@2", "E"), ("I2", "ih"), ("3:", "E"), ("r-", "RR"), ("l/", "nn"),
    ("t#", "DD"), ("_:", "sil"), ("_!", "sil"), ("_", "sil"), ("n-", "nn"), ("@L", "E"), ("i@3", "ih"),
])
def test_phonemes_map_to_their_visemes(name, viseme):
    info, _ = phoneme_info(name)
    assert info.visemes[0] == V[viseme], (name, info)


def test_diphthongs_glide_between_two_visemes_and_unknowns_fall_back():
    assert phoneme_info("aI")[0].visemes == (V["aa"], V["ih"])
    assert phoneme_info("oU")[0].visemes == (V["oh"], V["ou"])
    info, known = phoneme_info("Q~")          # not an eSpeak English phoneme
    assert not known and info.visemes[0] in range(15)
    assert phoneme_info("")[0].visemes == (V["sil"],)
    assert normalise_phoneme("0") == "0" and normalise_phoneme("'oU") == "oU"


def _timed(names, step=0.08, start=0.1):
    return [Phoneme(n, start + i * step) for i, n in enumerate(names)], start + len(names) * step + 0.2


def test_duration_and_frames_match_the_audio():
    ph, dur = _timed("h @ l oU _ w 3: l d _".split())
    for fps in (25.0, 30.0, 12.5):
        seq, rep = lipsync_sequence(ph, dur, fps)
        assert abs(len(seq) / fps - dur) <= 1 / fps
        assert seq.masks[:, 0].all()                     # FAP 1 in every frame


def test_every_bilabial_closes_the_lips_even_when_short():
    rig = generic_rig()
    names = "_ a b a m a p a _ I m p r u: v _".split()
    ph = [Phoneme(n, 0.05 + i * 0.045) for i, n in enumerate(names)]   # 45 ms sounds: about a frame each
    dur = ph[-1].start + 0.3
    seq, rep = lipsync_sequence(ph, dur, 25.0)
    values = resolve_sequence(seq)
    fps = seq.fps
    for i, p in enumerate(ph):
        if p.name not in ("b", "m", "p"):
            continue
        start, end = p.start, ph[i + 1].start
        frames = range(max(0, int(start * fps) - 1), min(len(seq), int(end * fps) + 2))
        gaps = []
        for f in frames:
            fp = rig.head.feature_points.as_dict(rig.pose(values[f]).positions)
            gaps.append((fp["2.2"][1] - fp["2.3"][1]) * 100)        # mm
        neutral = rig.head.feature_points.as_dict(rig.head.positions)
        assert min(gaps) <= (neutral["2.2"][1] - neutral["2.3"][1]) * 100 + 0.1, (p, gaps)
        assert any(seq.visemes[f, 0] == V["PP"] and seq.visemes[f, 2] == 63 for f in frames)
    assert rep["closures"] == 5


def test_coarticulation_is_continuous_no_popping():
    """Mouth values are a continuous function of time: going from 100 to 400 frames a
    second, the largest step between frames shrinks about fourfold (a pop would not)."""
    names = "_ h @ l oU m aI n eI m I z b 0 b _ w ,I l j u: b aI s V m a p @ l z _".split()
    ph = [Phoneme(n, 0.05 + i * 0.07) for i, n in enumerate(names)]
    dur = ph[-1].start + 0.4
    steps = {}
    for fps in (100.0, 400.0):
        seq, _ = lipsync_sequence(ph, dur, fps)
        r = resolve_sequence(seq)
        mouth = r[:, [tables.fap(k).number - 1 for k in ("open_jaw", "raise_b_midlip", "lower_t_midlip",
                                                           "stretch_l_cornerlip", "push_b_lip")]]
        steps[fps] = np.abs(np.diff(mouth, axis=0)).max(axis=0)
    assert np.all(steps[400.0] <= 0.4 * steps[100.0] + 1.0), steps


def test_vowels_open_and_closures_close():
    ph, dur = _timed("_ b A: b A: _".split(), step=0.15)
    seq, _ = lipsync_sequence(ph, dur, 25.0)
    jaw = resolve_sequence(seq)[:, tables.fap("open_jaw").number - 1]
    aa = tables.fap("open_jaw")
    from mpeg4face.decoder.stream.high_level import viseme_table
    full = viseme_table()[V["aa"], aa.number - 1]
    mid_vowel = int((ph[2].start + 0.075) * 25)
    assert jaw[mid_vowel] > 0.7 * full
    assert jaw[int((ph[1].start + 0.075) * 25)] < 0.2 * full


def test_expression_is_sent_in_the_first_frame():
    ph, dur = _timed("h @ l oU".split())
    seq, _ = lipsync_sequence(ph, dur, 25.0, expressions=[(1, 40), (6, 10)])
    assert seq.masks[0, 1] and not seq.masks[1:, 1].any()
    assert seq.expressions[0, :4].tolist() == [1, 40, 6, 10]


def test_say_writes_a_fap_stream_and_a_wav_in_sync(tmp_path):
    from mpeg4face.audio import read_wav

    fap, wav = tmp_path / "s.fap", tmp_path / "s.wav"
    text = "Bob bought a map, and made a pumpkin pie for me."
    proc = run_cli("say", text, "--out", str(fap), "--wav", str(wav), "--expression", "joy:40")
    assert proc.returncode == 0, proc.stderr
    seq, audio = read_fap(fap), read_wav(wav)
    assert abs(len(seq) / seq.fps - audio.duration) <= 1 / seq.fps
    assert seq.expressions[0, :2].tolist() == [1, 40]
    # every p/b/m of the text gives a closure frame: 9 bilabials
    closures = np.flatnonzero((seq.visemes[:, 0] == V["PP"]) & (seq.visemes[:, 2] == 63))
    runs = np.sum(np.diff(closures) > 1) + (1 if len(closures) else 0)
    assert runs >= 8, closures           # adjacent bilabials ("mp" in pumpkin) may share a closure
    assert "lip closures" in proc.stderr
    # audible speech in the WAV
    assert np.abs(audio.samples).max() > 0.1


def test_say_without_espeak_says_how_to_install_it(tmp_path):
    proc = run_cli_env("say", "hello", "--out", str(tmp_path / "x.fap"),
                       env={"MPEG4FACE_ESPEAK_LIBRARY": "/nonexistent/libespeak-ng.so.1"})
    assert proc.returncode == 2
    assert "apt-get install espeak-ng" in proc.stderr and "Traceback" not in proc.stderr
    assert not os.path.exists(tmp_path / "x.fap")


@pytest.mark.parametrize("args, words", [
    (["say", "", "--out", "X.fap"], "no text"),
    (["say", "hi", "--out", "X.fap", "--expression", "glee:20"], "unknown expression"),
    (["say", "hi", "--out", "X.fap", "--expression", "joy:99"], "out of range"),
    (["say", "hi", "--out", "X.fap", "--voice", "klingon-xx"], "no voice"),
    (["say", "hi", "--out", "X.txt"], ".fap"),
    (["say", "hi", "--out", "X.fap", "--rate", "5"], "out of range"),
])
def test_say_bad_input(tmp_path, args, words):
    args = [a.replace("X.", str(tmp_path / "x.")) for a in args]
    proc = run_cli(*args)
    assert proc.returncode == 2 and words in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert not any(p.name.startswith("x.") for p in tmp_path.iterdir())
