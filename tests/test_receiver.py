"""The Receiver without a network: messages in, views and health out (a fake clock)."""
import numpy as np
from callkit import speech
from mpeg4face.decoder import receiver as receiver_module
from mpeg4face.decoder.receiver import LOST_AFTER, NEUTRAL_RETURN, Receiver
from mpeg4face.decoder.stream import protocol as proto
from mpeg4face.decoder.stream.live import LiveEncoder

T0 = 1.8e9


class Clock:
    def __init__(self):
        self.t = T0

    def __call__(self):
        return self.t


def _call(frames=60, name="ann", slot=0):
    seq = speech()
    enc = LiveEncoder(seq.fps)
    out = [proto.joined(slot, proto.SessionMeta(name, seq.fps, 1, 25, T0, "s"), b"")]
    for i in range(frames):
        au, _ = enc.encode(i, seq.masks[i], seq.values[i], seq.visemes[i], seq.expressions[i])
        out.append(proto.relayed_au(slot, proto.au(i, au.payload, au.random_access)))
    return out


def test_frames_show_as_they_arrive_and_talking_is_seen():
    clock = Clock()
    rx = Receiver(clock=clock, personalise=False)
    msgs = _call()
    rx.feed(msgs[0])
    talking = []
    for k, m in enumerate(msgs[1:]):
        clock.t = T0 + k / 25 + 0.003                       # 3 ms after each frame's time
        rx.feed(m)
        v = rx.view("ann")
        assert v.frame == k
        talking.append(v.health.talking)
    h = rx.health("ann")
    assert h.frames == 60 and h.lost == 0 and h.state == "live"
    assert abs(h.latency_p50_ms - 3.0) < 0.5
    assert any(talking) and h.bit_rate > h.payload_bit_rate > 1000


def test_a_silent_participant_is_lost_and_returns_smoothly_to_neutral():
    clock = Clock()
    rx = Receiver(clock=clock, personalise=False)
    msgs = _call(40)
    for k, m in enumerate(msgs):
        clock.t = T0 + k / 25
        rx.feed(m)
    last = rx.view("ann")
    moving = np.abs(last.values).max()
    assert moving > 0 and last.health.state == "live"
    seen = []
    for dt in (0.2, LOST_AFTER + 0.1, LOST_AFTER + NEUTRAL_RETURN / 2, LOST_AFTER + NEUTRAL_RETURN + 0.1):
        clock.t = T0 + 39 / 25 + dt
        v = rx.view("ann")
        seen.append((v.health.state, np.abs(v.values).max()))
    assert seen[0][0] == "live" and seen[0][1] == moving
    assert seen[1][0] == "lost" and 0 < seen[1][1] < moving
    assert seen[2][1] < seen[1][1] and seen[3][1] == 0.0           # neutral, no jump
    rx.feed(_call(42)[41])                                          # data again: live again
    assert rx.health("ann").state == "live"


def test_a_jitter_delay_shows_the_frame_sent_that_long_ago():
    clock = Clock()
    rx = Receiver(clock=clock, personalise=False, delay=0.2)
    for k, m in enumerate(_call(50)):
        clock.t = T0 + k / 25
        rx.feed(m)
    clock.t = T0 + 49 / 25
    assert rx.view("ann").frame == 49 - 5                            # 0.2 s = 5 frames at 25 fps


def test_events_and_hostile_servers():
    clock = Clock()
    rx = Receiver(clock=clock, personalise=False)
    for m in _call(5):
        rx.feed(m)
    rx.feed(proto.event(0, "ann", "left", "bye"))
    assert rx.names() == [] and rx.health("ann").state == "left" and rx.health("ann").frames == 5
    rx.feed(b"\x99 garbage")
    rx.feed(b"")
    assert rx.rejected == 2 and rx.errors
    # a server inventing names without end: what is remembered of them stays bounded
    for k in range(500):
        rx.feed(proto.joined(k % 200, proto.SessionMeta(f"n{k}", 25.0, 1, 25, T0, "s"), b""))
        rx.feed(proto.event(k % 200, f"n{k}", "left"))
    assert len(rx.health()) <= receiver_module.MAX_REMEMBERED + len(rx.names())
    # an access unit for a slot nobody holds, and one that is damage, change nothing
    rx.feed(proto.relayed_au(250, proto.au(1, b"\x80\x7f", True)))
    rx.feed(_call(1, "zed", 7)[0])
    rx.feed(proto.relayed_au(7, proto.au(0, b"\xff\xff\xff", True)))
    h = rx.health("zed")
    assert h.frames == 0 and h.damaged == 1 and h.lost == 1
    rx.close()


def test_a_lost_plane_counts_every_frame_not_shown_once():
    clock = Clock()
    rx = Receiver(clock=clock, personalise=False)
    msgs = _call(40)
    for k, m in enumerate(msgs):
        if k == 1 + 10:                                # the plane of frame 10 never arrives
            continue
        clock.t = T0 + (k - 1) / 25
        rx.feed(m)
    h = rx.health("ann")
    assert h.lost + h.frames == 40 and h.lost > 1 and h.resyncs == 1     # every frame counted once


def test_arrivals_take_nothing_and_health_percentiles_follow_within_their_period():
    """``arrivals`` gives the sender times of the frames decoded since a cursor without
    taking them (a host's ``take`` still gets every frame); the latency percentiles are
    taken again at most every PERCENTILES_EVERY seconds, so a render loop asking each
    frame pays for them a few times a second."""
    clock = Clock()
    rx = Receiver(clock=clock, personalise=False)
    msgs = _call(frames=30)
    rx.feed(msgs[0])
    for k, m in enumerate(msgs[1:11]):
        clock.t = T0 + k / 25 + 0.003
        rx.feed(m)
    cursor, sent = rx.arrivals("ann")
    assert cursor == 10 and np.allclose(sent, [T0 + k / 25 for k in range(10)])
    assert rx.arrivals("ann", cursor) == (10, [])
    for k, m in enumerate(msgs[11:16], start=10):
        clock.t = T0 + k / 25 + 0.003
        rx.feed(m)
    cursor, sent = rx.arrivals("ann", cursor)
    assert cursor == 15 and np.allclose(sent, [T0 + k / 25 for k in range(10, 15)])
    assert [f for f, _, _ in rx.take("ann")] == list(range(15))        # nothing was taken
    assert rx.arrivals("nobody") == (0, [])
    # percentiles: 3 ms late so far; later frames 50 ms late show within the period
    p50 = rx.health("ann").latency_p50_ms
    assert abs(p50 - 3.0) < 0.5
    for k, m in enumerate(msgs[16:], start=15):
        clock.t = T0 + k / 25 + 0.050
        rx.feed(m)
    same = rx.health("ann", now=clock.t).latency_p50_ms
    clock.t += receiver_module.PERCENTILES_EVERY
    later = rx.health("ann").latency_p50_ms
    assert later > 20.0 and same <= later
