"""Lip sync: timed phonemes -> a FAP stream of visemes (FAP 1), with coarticulation.

Phonemes are eSpeak NG's ASCII mnemonics with their start times (seconds).  Each maps,
through the package table ``lipsync/espeak_phonemes.csv``, to one viseme (two for
diphthongs, each taking half of the phoneme's time), a *strength* (how far towards the
viseme the mouth goes: a schwa is weak), a *dominance* (how strongly the phoneme holds
its shape against its neighbours: lip closures and labiodentals are strong, /h/ takes
the shape of the sounds around it) and a *spread* (how far its influence reaches in
time, relative to its duration: lip rounding is anticipated early).

Coarticulation follows the dominance model of Cohen & Massaro: at time ``t`` segment
``i`` (centre ``c``, duration ``d``) weighs ``D_i(t) = dominance * exp(-((t-c)/s)^2)``
with ``s = spread * (0.6 d/2 + 30 ms)`` (wide enough that neighbours overlap at 25 fps); the mouth is the dominance-weighted mean of the
segments' visemes, a segment giving ``1 - strength`` of its weight to the neutral mouth.
Every p/b/m is guaranteed full lip closure: a gate that is 1 on a plateau around its
centre (at least half a frame wide, so the nearest frame is always closed, however short
the sound) and falls off smoothly pulls the weights to viseme PP.

The stream carries the result twice: as low-level mouth FAPs (the exact blend of all
visemes: smooth at any frame rate) and as FAP 1, which holds two visemes a frame: the
two heaviest, with the third's weight subtracted from both (``blend = 63 (W1-W3) /
(W1+W2-2 W3)``), so that a viseme enters and leaves the pair at zero share.
"""
from __future__ import annotations

import csv
import functools
import io
import re
from dataclasses import dataclass
from importlib import resources

import numpy as np

from ..decoder.face import tables
from ..decoder.stream.fap_file import EXPRESSION_FIELDS, FAP_COUNT, VISEME_FIELDS, FapSequence

__all__ = ["Phoneme", "PhonemeInfo", "phoneme_info", "normalise_phoneme", "lipsync_sequence",
           "viseme_weights", "CLOSURE_PHONEMES"]

CLOSURE_PHONEMES = ("p", "b", "m")
CLOSURE_FALL = 0.03             # seconds: the gate's fall-off outside the closure
WIDTH_BASE = 0.030              # seconds
WIDTH_HALF = 0.6                # times half the segment's duration
_STRIP = re.compile(r"[',%=:;!#/\-\^~|+\"]")


@dataclass(frozen=True)
class Phoneme:
    name: str          # eSpeak mnemonic as reported, e.g. "oU", "_:", "@2"
    start: float       # seconds from the start of the audio


@dataclass(frozen=True)
class PhonemeInfo:
    phoneme: str
    visemes: tuple[int, ...]
    strength: float
    dominance: float
    spread: float
    kind: str


@functools.cache
def _table() -> dict[str, PhonemeInfo]:
    text = resources.files(__package__).joinpath("data", "espeak_phonemes.csv").read_text("utf-8")
    out = {}
    for row in csv.DictReader(io.StringIO(text)):
        vis = tuple(tables.viseme(v).number for v in row["visemes"].split())
        out[row["phoneme"]] = PhonemeInfo(row["phoneme"], vis, float(row["strength"]), float(row["dominance"]),
                                          float(row["spread"]), row["kind"])
    return out


def normalise_phoneme(name: str) -> str:
    """eSpeak's mnemonic without stress, length and variant marks: ``"'oU"`` -> ``"oU"``,
    ``"@2"`` -> ``"@"``, ``"A:"`` -> ``"A"``, ``"_:"`` / ``"_!"`` -> ``"_"``, ``"r-"`` -> ``"r"``;
    the vowel ``"0"`` and ``"3"`` stay."""
    n = _STRIP.sub("", name.strip())
    if len(n) > 1:
        n = n.rstrip("0123456789") or n[0]
    return n or "_"


def phoneme_info(name: str) -> tuple[PhonemeInfo, bool]:
    """The table entry for an eSpeak phoneme and whether it was known.

    Unknown names fall back, in order, to the normalised name, its longest known
    prefix, its first letter in either case, and finally a pause."""
    table = _table()
    if name in table:
        return table[name], True
    n = normalise_phoneme(name)
    if n in table:
        return table[n], True
    for k in range(len(n) - 1, 0, -1):
        if n[:k] in table:
            return table[n[:k]], True
    for c in (n[:1], n[:1].lower(), n[:1].upper()):
        if c in table:
            return table[c], False
    return table["_"], False


@dataclass
class _Segments:
    centre: np.ndarray
    half: np.ndarray
    viseme: np.ndarray
    strength: np.ndarray
    dominance: np.ndarray
    spread: np.ndarray
    closure: list[tuple[float, float, float]]     # (start, end, centre) of every p/b/m
    unknown: list[str]


def _segments(phonemes: list[Phoneme], duration: float) -> _Segments:
    ph = sorted((p for p in phonemes if np.isfinite(p.start)), key=lambda p: p.start)
    cols = {k: [] for k in ("centre", "half", "viseme", "strength", "dominance", "spread")}
    closure, unknown = [], []
    for i, p in enumerate(ph):
        start = min(max(p.start, 0.0), duration)
        end = min(max(ph[i + 1].start if i + 1 < len(ph) else duration, start), duration)
        if end <= start:
            continue
        info, known = phoneme_info(p.name)
        if not known:
            unknown.append(p.name)
        if normalise_phoneme(p.name) in CLOSURE_PHONEMES:
            closure.append((start, end, (start + end) / 2))
        parts = info.visemes
        step = (end - start) / len(parts)
        for k, v in enumerate(parts):
            a = start + k * step
            cols["centre"].append(a + step / 2)
            cols["half"].append(step / 2)
            cols["viseme"].append(v)
            cols["strength"].append(info.strength)
            cols["dominance"].append(info.dominance)
            cols["spread"].append(info.spread)
    arr = {k: np.asarray(v, float) for k, v in cols.items()}
    return _Segments(arr["centre"], arr["half"], arr["viseme"].astype(np.int64), arr["strength"],
                     arr["dominance"], arr["spread"], closure, unknown)


def viseme_weights(phonemes: list[Phoneme], times: np.ndarray, duration: float) -> np.ndarray:
    """``(len(times), 15)``: the dominance-weighted share of each viseme at each time
    (rows sum to 1; viseme 0 takes silence and the weakness of weak phonemes)."""
    seg = _segments(phonemes, duration)
    n_vis = len(tables.visemes())
    W = np.zeros((len(times), n_vis))
    if len(seg.centre) == 0:
        W[:, 0] = 1.0
        return W
    width = seg.spread * (WIDTH_HALF * seg.half + WIDTH_BASE)
    D = seg.dominance * np.exp(-((np.asarray(times)[:, None] - seg.centre) / width) ** 2)     # (T, N)
    onehot = np.zeros((len(seg.centre), n_vis))
    onehot[np.arange(len(seg.centre)), seg.viseme] = seg.strength
    onehot[:, 0] += 1.0 - seg.strength
    W = D @ onehot
    total = W.sum(axis=1, keepdims=True)
    W = np.where(total > 1e-12, W / np.maximum(total, 1e-300), np.eye(n_vis)[0])
    return W


def closure_gate(phonemes: list[Phoneme], times: np.ndarray, duration: float, fps: float) -> np.ndarray:
    """``(len(times),)`` in [0, 1]: how far each time is pulled to full lip closure.

    1 on a plateau around each p/b/m (its half-duration, and at least half a frame, so
    the frame nearest its centre is always inside), falling off smoothly outside."""
    seg = _segments(phonemes, duration)
    g = np.zeros(len(times))
    for start, end, centre in seg.closure:
        plateau = max((end - start) / 2, 0.5 / fps)
        fall = CLOSURE_FALL
        d = np.maximum(np.abs(np.asarray(times) - centre) - plateau, 0.0)
        g = np.maximum(g, np.exp(-(d / fall) ** 2))
    return g


def lipsync_sequence(phonemes: list[Phoneme], duration: float, fps: float = 25.0,
                     expressions: list[tuple[int, int]] | None = None, name: str = "mpeg4face_say",
                     low_level: bool = True) -> tuple[FapSequence, dict]:
    """A FAP stream lasting ``duration`` seconds, and a report ``{"frames", "closures",
    "closure_frames", "unknown_phonemes"}``.

    Every frame sends FAP 1 (the two heaviest visemes); with ``low_level`` it also sends
    the low-level mouth FAPs of the full coarticulated blend of all visemes, which a
    decoder following this project's combination rule shows instead of the two-viseme
    approximation (FAP 1 stays for decoders that use visemes only).  FAP 2 is sent in
    the first frame when ``expressions`` ``[(number, intensity 0..63), ...]`` (at most
    two) are given."""
    from ..decoder.stream.high_level import VISEME_FAPS, viseme_table

    if not np.isfinite(duration) or duration <= 0:
        raise ValueError("the speech has no duration")
    n = max(1, int(np.ceil(duration * fps - 1e-9)))
    times = (np.arange(n) + 0.5) / fps              # the middle of each frame's interval
    W = viseme_weights(phonemes, times, duration)
    gate = closure_gate(phonemes, times, duration, fps)
    pp = tables.viseme("PP").number
    W = W * (1.0 - gate[:, None])
    W[:, pp] += gate
    order = np.argsort(-W, axis=1, kind="stable")
    rows = np.arange(n)
    v1, v2, v3 = order[:, 0], order[:, 1], order[:, 2]
    w1, w2, w3 = W[rows, v1], W[rows, v2], W[rows, v3]
    den = w1 + w2 - 2 * w3
    blend = np.where(den > 1e-12, 63.0 * (w1 - w3) / np.maximum(den, 1e-300), 63.0)
    blend = np.rint(np.clip(blend, 0, 63)).astype(np.int16)
    sel1, sel2 = v1.astype(np.int16), np.where(blend >= 63, v1, v2).astype(np.int16)
    closed = sorted(int(f) for f in np.flatnonzero(gate >= 1.0 - 1e-9))
    masks = np.zeros((n, FAP_COUNT), bool)
    masks[:, 0] = True
    values = np.zeros((n, FAP_COUNT), np.int32)
    if low_level:
        mouth = np.array(VISEME_FAPS) - 1
        values[:, mouth] = np.rint(W @ viseme_table()[:, mouth]).astype(np.int32)
        masks[:, mouth] = True
    values[:, 0] = blend
    visemes = np.zeros((n, VISEME_FIELDS), np.int16)
    visemes[:, 0], visemes[:, 1], visemes[:, 2] = sel1, sel2, blend
    exprs = np.zeros((n, EXPRESSION_FIELDS), np.int16)
    if expressions:
        if len(expressions) > 2:
            raise ValueError("FAP 2 carries at most two expressions")
        (e1, i1), (e2, i2) = (list(expressions) + [(0, 0)])[:2]
        exprs[0, :4] = (e1, i1, e2, i2)
        masks[0, 1] = True
        values[0, 1] = i1
    seq = FapSequence("2.1", name, float(fps), masks, values, visemes, exprs, np.arange(n, dtype=np.int64))
    seg = _segments(phonemes, duration)
    return seq, {"frames": n, "closures": len(seg.closure), "closure_frames": closed,
                 "unknown_phonemes": sorted(set(seg.unknown))}
