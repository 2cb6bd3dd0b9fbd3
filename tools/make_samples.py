#!/usr/bin/env python3
"""Write the project's sample FAP streams into samples/ (they are the project's own, MIT).

    python tools/make_samples.py

Every sample is a ``.fap`` file (version 2.1, 25 frames/s) with smooth curves:
blink, look_around, head_turn, smile, speech (jaw and lip motion).
"""
from __future__ import annotations

import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from decoder.face import tables  # noqa: E402
from decoder.stream.fap_file import FapSequence, write_fap  # noqa: E402

FPS = 25


def ease(t):
    """0 -> 1 smoothly for t in [0, 1]."""
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


def bump(t, start, rise, hold, fall):
    """A pulse: rises over `rise` s from `start`, holds, falls over `fall` s."""
    return ease((t - start) / rise) * (1 - ease((t - start - rise - hold) / fall))


def sequence(name, seconds, curves):
    n = int(round(seconds * FPS))
    t = np.arange(n) / FPS
    seq = FapSequence.empty(FPS, name, n)
    for key, fn in curves.items():
        k = tables.fap(key).number - 1
        seq.masks[:, k] = True
        seq.values[:, k] = np.round(fn(t)).astype(np.int32)
    return seq


def blink():
    # two blinks: the upper lid does most of the closing, the lower lid a little
    def lid(t, share):
        close = bump(t, 0.6, 0.08, 0.04, 0.16) + bump(t, 1.9, 0.08, 0.04, 0.18) + 0.6 * bump(t, 2.35, 0.07, 0.0, 0.14)
        return share * close
    return sequence("blink", 3.0, {
        "close_t_l_eyelid": lambda t: lid(t, 860), "close_t_r_eyelid": lambda t: lid(t, 860),
        "close_b_l_eyelid": lambda t: lid(t, 190), "close_b_r_eyelid": lambda t: lid(t, 190),
    })


def look_around():
    # saccades: left, right, up, down-left, centre; lids follow the vertical gaze a little
    keys = [(0.0, 0, 0), (0.5, 28000, 0), (1.3, -28000, 0), (2.1, 0, -18000), (2.9, 20000, 14000), (3.7, 0, 0)]

    def path(t, which):
        out = np.zeros_like(t)
        for (t0, *a), (t1, *b) in zip(keys, keys[1:]):
            s = ease((t - t1 + 0.08) / 0.08)        # a saccade takes ~80 ms
            out = np.where(t >= t0, a[which] + (b[which] - a[which]) * s, out)
        return out

    yaw = lambda t: path(t, 0)            # noqa: E731
    pitch = lambda t: path(t, 1)          # noqa: E731
    return sequence("look_around", 4.4, {
        "yaw_l_eyeball": yaw, "yaw_r_eyeball": yaw, "pitch_l_eyeball": pitch, "pitch_r_eyeball": pitch,
        "close_t_l_eyelid": lambda t: 0.008 * pitch(t), "close_t_r_eyelid": lambda t: 0.008 * pitch(t),
        "head_yaw": lambda t: 0.18 * yaw(t),
    })


def head_turn():
    return sequence("head_turn", 4.0, {
        "head_yaw": lambda t: 30000 * np.sin(2 * np.pi * t / 2.0) * (t < 2.0),
        "head_pitch": lambda t: 15000 * np.sin(2 * np.pi * (t - 2.0) / 1.0) * ((t >= 2.0) & (t < 3.0)),
        "head_roll": lambda t: 12000 * np.sin(2 * np.pi * (t - 3.0) / 1.0) * (t >= 3.0),
        "yaw_l_eyeball": lambda t: -12000 * np.sin(2 * np.pi * t / 2.0) * (t < 2.0),
        "yaw_r_eyeball": lambda t: -12000 * np.sin(2 * np.pi * t / 2.0) * (t < 2.0),
    })


def smile():
    s = lambda t: bump(t, 0.3, 0.6, 1.2, 0.6)      # noqa: E731
    c = {}
    for name, amount in (("raise_l_cornerlip", 210), ("raise_r_cornerlip", 210), ("raise_l_cornerlip_o", 200),
                         ("raise_r_cornerlip_o", 200), ("stretch_l_cornerlip", 120), ("stretch_r_cornerlip", 120),
                         ("stretch_l_cornerlip_o", 110), ("stretch_r_cornerlip_o", 110),
                         ("lift_l_cheek", 220), ("lift_r_cheek", 220), ("close_b_l_eyelid", 150),
                         ("close_b_r_eyelid", 150), ("open_jaw", 70),
                         ("raise_b_midlip", -150), ("raise_b_lip_lm", -120), ("raise_b_lip_rm", -120),
                         ("raise_b_midlip_o", -140), ("raise_b_lip_lm_o", -110), ("raise_b_lip_rm_o", -110),
                         ("lower_t_midlip", -70), ("lower_t_lip_lm", -60), ("lower_t_lip_rm", -60),
                         ("lower_t_midlip_o", -60), ("lower_t_lip_lm_o", -55), ("lower_t_lip_rm_o", -55),
                         ("raise_l_o_eyebrow", 40), ("raise_r_o_eyebrow", 40)):
        c[name] = (lambda a: (lambda t: a * s(t)))(amount)
    return sequence("smile", 3.2, c)


def speech():
    # syllables at about 4 per second: the jaw opens and the lower lip follows it (the
    # lip FAPs are absolute, see docs/animation.md); a bilabial closure presses the lips,
    # a rounded vowel pushes them forward and narrows the mouth
    t_syll = np.array([0.25, 0.5, 0.8, 1.05, 1.45, 1.7, 2.0, 2.3, 2.55, 2.9, 3.15, 3.45])
    depth = np.array([0.9, 0.5, 1.0, 0.6, 0.8, 0.4, 1.0, 0.7, 0.5, 0.9, 0.6, 0.8])

    def open_(t):
        out = np.zeros_like(t)
        for tc, d in zip(t_syll, depth):
            out = np.maximum(out, d * np.exp(-((t - tc) / 0.09) ** 2))
        return out

    round_ = lambda t: bump(t, 1.3, 0.12, 0.35, 0.15) + bump(t, 2.8, 0.1, 0.3, 0.15)   # noqa: E731
    press = lambda t: bump(t, 2.12, 0.05, 0.05, 0.06)                                # noqa: E731
    jaw = lambda t: 330 * open_(t)                                                   # noqa: E731
    lower = lambda t: -1.1 * jaw(t) + 60 * press(t)                                  # noqa: E731
    upper = lambda t: -90 * open_(t) + 40 * press(t)                                 # noqa: E731
    c = {"open_jaw": jaw}
    for name, k in (("raise_b_midlip", 1.0), ("raise_b_lip_lm", 0.9), ("raise_b_lip_rm", 0.9),
                    ("raise_b_midlip_o", 1.0), ("raise_b_lip_lm_o", 0.9), ("raise_b_lip_rm_o", 0.9)):
        c[name] = (lambda k: (lambda t: k * lower(t)))(k)
    for name, k in (("lower_t_midlip", 1.0), ("lower_t_lip_lm", 0.85), ("lower_t_lip_rm", 0.85),
                    ("lower_t_midlip_o", 0.9), ("lower_t_lip_lm_o", 0.8), ("lower_t_lip_rm_o", 0.8)):
        c[name] = (lambda k: (lambda t: k * upper(t)))(k)
    for name in ("stretch_l_cornerlip", "stretch_r_cornerlip", "stretch_l_cornerlip_o", "stretch_r_cornerlip_o"):
        c[name] = lambda t: -140 * round_(t) + 40 * open_(t)
    c["push_b_lip"] = lambda t: 160 * round_(t)
    c["push_t_lip"] = lambda t: 160 * round_(t)
    c["raise_l_i_eyebrow"] = c["raise_r_i_eyebrow"] = lambda t: 60 * bump(t, 1.4, 0.2, 0.6, 0.3)
    c["head_pitch"] = lambda t: 2500 * np.sin(2 * np.pi * t / 1.7)
    c["head_yaw"] = lambda t: 3000 * np.sin(2 * np.pi * t / 3.1)
    return sequence("speech", 3.8, c)


SAMPLES = {"blink": blink, "look_around": look_around, "head_turn": head_turn, "smile": smile, "speech": speech}


def fdp_samples(out):
    """Two FDPs of a test identity (MakeHuman macro targets, CC0): the complete set as
    an MPEG-4 FDP node in millimetres in another frame, and a partial set as JSON."""
    sys.path.insert(0, os.path.join(ROOT, "tools"))
    import identities

    from decoder.fdp.definition import FaceDefinition, format_fdp_json, format_fdp_vrml

    person = identities.make_identity(7, strength=1.4)
    c, s = np.cos(0.3), np.sin(0.3)
    frame = (100.0, np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]), np.array([10.0, -700.0, 40.0]))
    full = identities.make_fdp(person, 7, transform=frame)
    with open(os.path.join(out, "person.wrl"), "w") as fh:
        fh.write(format_fdp_vrml(full))
    keep = [k for k in tables.feature_point_labels() if not k.startswith(("6.", "7.", "10.", "11."))
            and k not in ("9.8", "9.9", "9.10", "9.11")]
    partial = FaceDefinition({k: full.points[k] for k in keep}, "person_partial")
    with open(os.path.join(out, "person_partial.json"), "w") as fh:
        fh.write(format_fdp_json(partial))
    print("wrote", os.path.join(out, "person.wrl"), "and person_partial.json")


def main():
    out = os.path.join(ROOT, "samples")
    for name, make in SAMPLES.items():
        path = os.path.join(out, f"{name}.fap")
        write_fap(path, make())
        print("wrote", path)
    fdp_samples(out)


if __name__ == "__main__":
    main()
