"""Idle life: natural blinks and small gaze shifts for streams that leave the eyes alone.

A FAP stream that never moves the eyelids (FAPs 19-22) or the eyeballs (23-26) makes a
face that stares; a player adds what a living face does at rest:

* **blinks**: intervals drawn from a log-normal distribution (median 3.5 s, clipped to
  1.5..9 s); each blink closes in 90 ms (ease in), stays closed 40 ms and opens in
  160 ms (ease out); the upper lid does 90 % of the closure and the lower lid 10 %,
  together exactly IRISD0, the rig's closed eye;
* **gaze shifts**: every 1.2..3.5 s both eyes jump (a 50 ms saccade) to a new point
  within +-4 degrees of yaw and +-2.5 degrees of pitch, returning to the centre a third of
  the time.

The motion is a deterministic function of the seed, so renders are reproducible.  It is
added only to the groups the stream does not drive; anything the stream sends wins.
"""
from __future__ import annotations

import numpy as np

from . import tables

__all__ = ["idle_overlay", "apply_idle", "BLINK_FAPS", "GAZE_FAPS"]

BLINK_FAPS = (19, 20, 21, 22)
GAZE_FAPS = (23, 24, 25, 26)
BLINK_MEDIAN_S = 3.5
BLINK_RANGE_S = (1.5, 9.0)
CLOSE_S, HOLD_S, OPEN_S = 0.09, 0.04, 0.16
UPPER_SHARE = 0.9
SACCADE_S = 0.05
GAZE_EVERY_S = (1.2, 3.5)
GAZE_YAW_DEG, GAZE_PITCH_DEG = 4.0, 2.5


def _smooth(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def idle_overlay(frames: int, fps: float, seed: int = 0, blinks: bool = True, gaze: bool = True) -> np.ndarray:
    """``(frames, 68)`` FAP units to add: blinks on 19-22, gaze on 23-26."""
    out = np.zeros((frames, tables.FAP_COUNT))
    if frames <= 0:
        return out
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / fps
    end = frames / fps
    # each event touches only the frames it reaches (time linear in frames + events), and
    # there are never many more events than frames (a tiny frame rate spans aeons)
    budget = 4 * frames + 100
    if blinks:
        closure = np.zeros(frames)
        at = rng.uniform(0.8, 2.5)
        length = CLOSE_S + HOLD_S + OPEN_S
        events = 0
        while at < end and events < budget:
            a, b = np.searchsorted(t, [at, at + length])
            if b > a:
                u = t[a:b] - at
                shape = np.where(u < CLOSE_S, _smooth(u / CLOSE_S),
                                 np.where(u < CLOSE_S + HOLD_S, 1.0, 1.0 - _smooth((u - CLOSE_S - HOLD_S) / OPEN_S)))
                closure[a:b] = np.maximum(closure[a:b], shape)
            at += float(np.clip(rng.lognormal(np.log(BLINK_MEDIAN_S), 0.45), *BLINK_RANGE_S))
            events += 1
        full = 1024.0                                   # IRISD units: the lids meet
        for k in (19, 20):
            out[:, k - 1] = closure * full * UPPER_SHARE
        for k in (21, 22):
            out[:, k - 1] = closure * full * (1 - UPPER_SHARE)
    if gaze:
        yaw = np.zeros(frames)
        pitch = np.zeros(frames)
        cur = np.zeros(2)
        at = rng.uniform(*GAZE_EVERY_S)
        events = 0
        while at < end and events < budget:
            if rng.random() < 1 / 3:
                new = np.zeros(2)
            else:
                new = np.array([rng.uniform(-GAZE_YAW_DEG, GAZE_YAW_DEG), rng.uniform(-GAZE_PITCH_DEG, GAZE_PITCH_DEG)])
            nxt = at + rng.uniform(*GAZE_EVERY_S)
            # from this saccade to the next one the gaze moves to `new` and stays there
            a, b = np.searchsorted(t, [at, nxt])
            if b > a:
                s = _smooth((t[a:b] - at) / SACCADE_S)
                yaw[a:b] = cur[0] + (new[0] - cur[0]) * s
                pitch[a:b] = cur[1] + (new[1] - cur[1]) * s
            cur = new
            at = nxt
            events += 1
        au = np.radians(1.0) / tables.AU                 # AU per degree
        out[:, 23 - 1] = out[:, 24 - 1] = yaw * au
        out[:, 25 - 1] = out[:, 26 - 1] = pitch * au
    return out


def apply_idle(values: np.ndarray, fps: float, seed: int = 0) -> tuple[np.ndarray, dict[str, bool]]:
    """``values`` ``(F, 68)`` resolved FAP units -> with idle life added where the stream
    does not drive the eyelids / eyeballs; and which of the two were added."""
    v = np.asarray(values, float)
    lids_driven = bool(np.any(v[:, [k - 1 for k in BLINK_FAPS]] != 0))
    gaze_driven = bool(np.any(v[:, [k - 1 for k in GAZE_FAPS]] != 0))
    added = {"blinks": not lids_driven, "gaze": not gaze_driven}
    if not any(added.values()):
        return v, added
    return v + idle_overlay(len(v), fps, seed, blinks=added["blinks"], gaze=added["gaze"]), added
