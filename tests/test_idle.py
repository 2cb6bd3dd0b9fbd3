"""Idle life: blinks and gaze shifts where the stream leaves the eyes alone."""
import numpy as np
from mpeg4face.decoder.face.idle import BLINK_FAPS, GAZE_FAPS, apply_idle, idle_overlay


def test_blinks_come_at_natural_intervals_and_close_the_eye():
    fps = 25.0
    o = idle_overlay(int(60 * fps), fps, seed=1)
    closure = o[:, 18] + o[:, 20]                       # upper + lower left lid, IRISD units
    assert closure.max() == 1024.0                       # the lids meet
    closed = closure > 900
    starts = np.flatnonzero(closed & ~np.r_[False, closed[:-1]])
    gaps = np.diff(starts) / fps
    assert 8 <= len(starts) <= 35                        # 8..35 blinks a minute
    assert gaps.min() >= 1.4 and gaps.max() <= 9.5
    lengths = [np.sum(closure[s:s + 20] > 100) / fps for s in starts[:-1]]
    assert all(0.08 <= x <= 0.4 for x in lengths)
    assert np.allclose(o[:, 18], o[:, 19]) and np.allclose(o[:, 20], o[:, 21])   # both eyes


def test_gaze_shifts_are_small_saccades_of_both_eyes():
    fps = 25.0
    o = idle_overlay(int(30 * fps), fps, seed=2)
    yaw = o[:, 22]
    assert np.allclose(o[:, 22], o[:, 23]) and np.allclose(o[:, 24], o[:, 25])
    assert np.abs(np.degrees(yaw * 1e-5)).max() <= 4.0 + 1e-9
    moves = np.flatnonzero(np.abs(np.diff(yaw)) > 1)
    assert len(moves) >= 5
    # a saccade lasts at most 2 frames at 25 fps: the eyes hold still in between
    assert np.mean(np.abs(np.diff(yaw)) > 1) < 0.2


def test_the_same_seed_gives_the_same_life():
    assert np.array_equal(idle_overlay(200, 25, seed=5), idle_overlay(200, 25, seed=5))
    assert not np.array_equal(idle_overlay(200, 25, seed=5), idle_overlay(200, 25, seed=6))


def test_streams_that_drive_the_eyes_keep_them():
    v = np.zeros((300, 68))
    out, added = apply_idle(v, 25)
    assert added == {"blinks": True, "gaze": True} and out[:, [k - 1 for k in BLINK_FAPS]].max() > 0
    v[100, 18] = 300                                     # the stream moves an eyelid once
    out, added = apply_idle(v, 25)
    assert added == {"blinks": False, "gaze": True}
    assert np.array_equal(out[:, [k - 1 for k in BLINK_FAPS]], v[:, [k - 1 for k in BLINK_FAPS]])
    assert out[:, [k - 1 for k in GAZE_FAPS]].any()
