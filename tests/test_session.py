"""Playback timing: never slow, drops frames when behind, holds them when ahead."""
import numpy as np
import pytest
from mpeg4face.decoder.session import Playback, PlaybackClock
from mpeg4face.decoder.stream.fap_file import FapSequence


class FakeTime:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def _playback(frames=50, fps=25.0, loop=False, speed=1.0):
    ft = FakeTime()
    seq = FapSequence.empty(fps=fps, frames=frames)
    return Playback.for_sequence(seq, PlaybackClock(ft, speed=speed), loop=loop), ft


def test_slow_renderer_drops_frames_and_ends_on_time():
    pb, ft = _playback(frames=50)           # 2 s at 25 fps
    pb.clock.resume()
    shown = []
    while not pb.finished:
        k, changed = pb.update()
        assert k == pb.due(pb.clock.now() if pb.clock.now() < pb.duration else pb.duration)   # never behind
        if changed:
            shown.append(k)
            ft.t += 0.07                     # a renderer that needs 70 ms a frame
        else:
            ft.t += 0.001
    elapsed = ft.t - 100.0
    assert pb.duration == pytest.approx(2.0)
    assert 2.0 <= elapsed < 2.0 + 2 * 0.07 + 0.002   # on time: at most the frame being drawn runs over
    assert pb.stats.dropped > 20 and len(shown) + pb.stats.dropped == 50
    assert shown == sorted(shown) and shown[-1] == 49


def test_fast_renderer_holds_frames_and_drops_none():
    pb, ft = _playback(frames=25)
    pb.clock.resume()
    shown = []
    while not pb.finished:
        k, changed = pb.update()
        if changed:
            shown.append(k)
        ft.t += 1 / 120                      # a 120 Hz refresh
    assert shown == list(range(25))
    assert pb.stats.dropped == 0 and pb.stats.held > 50


def test_pause_step_restart_and_speed():
    pb, ft = _playback(frames=100)
    pb.clock.resume()
    ft.t += 1.0
    assert pb.update()[0] == 25
    pb.toggle_pause()
    ft.t += 5.0
    assert pb.update()[0] == 25              # paused: time stands still
    pb.step(1)
    assert pb.update()[0] == 26
    pb.step(-3)
    assert pb.update()[0] == 23
    pb.toggle_pause()
    assert pb.faster() == 1.25
    ft.t += 0.8
    assert pb.update()[0] == 23 + 25         # 0.8 s at 1.25x is 1 s of stream
    pb.restart()
    assert pb.update()[0] == 0
    for _ in range(20):
        pb.slower()
    assert pb.clock.speed == 0.25


def test_loop_wraps_around():
    pb, ft = _playback(frames=10, loop=True)  # 0.4 s
    pb.clock.resume()
    ft.t += 0.5
    k, _ = pb.update()
    assert k == 2 and not pb.finished


def test_skipped_frame_numbers_keep_their_time():
    seq = FapSequence.empty(fps=10, frames=3)
    seq.frame_numbers[:] = [0, 5, 6]
    ft = FakeTime()
    pb = Playback.for_sequence(seq, PlaybackClock(ft))
    assert pb.due(0.3) == 0 and pb.due(0.55) == 1 and pb.due(0.65) == 2


class FakeAudio:
    def __init__(self):
        self.pos, self.playing, self.seeks = 0.0, False, []

    def position(self):
        return self.pos

    def seek(self, s):
        self.pos = s
        self.seeks.append(s)

    def pause(self):
        self.playing = False

    def resume(self):
        self.playing = True


def test_clock_follows_the_audio_at_normal_speed():
    ft = FakeTime()
    clock = PlaybackClock(ft)
    audio = FakeAudio()
    clock.external = audio
    clock.resume()
    assert audio.playing and audio.seeks == [0.0]
    ft.t += 1.0
    audio.pos = 0.9                          # the audio device is a little behind the wall clock
    assert clock.now() == pytest.approx(0.9)
    clock.set_speed(2.0)                     # audio plays at speed 1 only: silent, wall clock
    assert not audio.playing
    ft.t += 0.5
    assert clock.now() == pytest.approx(1.9)
    clock.set_speed(1.0)
    assert audio.playing and audio.seeks[-1] == pytest.approx(1.9)
    clock.pause()
    assert not audio.playing
