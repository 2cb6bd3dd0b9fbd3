"""Regression tests for the reproducers of the independent fuzzing campaign
(``shared/repro/calls-and-inputs``): every input is built here, so nothing skips."""
from __future__ import annotations

import struct
import threading
import time

import numpy as np
import pytest


def _returns_within(fn, seconds: float):
    """Runs ``fn()`` in a thread; fails when it has not returned after ``seconds`` (a
    hang leaves a daemon thread behind, not a stuck test run)."""
    box = {}

    def run():
        try:
            box["value"] = fn()
        except BaseException as exc:  # noqa: BLE001 - handed to the test
            box["error"] = exc

    t = threading.Thread(target=run, daemon=True)
    t0 = time.perf_counter()
    t.start()
    t.join(seconds)
    assert not t.is_alive(), f"still running after {seconds} s"
    if "error" in box:
        raise box["error"]
    return box.get("value"), time.perf_counter() - t0


# --------------------------------------------------------------------- 1. VMC: OSC bundles
def _osc_string(s: bytes) -> bytes:
    s += b"\x00"
    return s + b"\x00" * (-len(s) % 4)


def _osc_msg(address: str, *args) -> bytes:
    tags, body = ",", b""
    for a in args:
        if isinstance(a, str):
            tags, body = tags + "s", body + _osc_string(a.encode())
        else:
            tags, body = tags + "f", body + struct.pack(">f", a)
    return _osc_string(address.encode()) + _osc_string(tags.encode()) + body


def _osc_bundle(*elements: bytes, sizes=None) -> bytes:
    out = b"#bundle\x00" + b"\x00" * 7 + b"\x01"
    for k, e in enumerate(elements):
        n = len(e) if sizes is None or sizes[k] is None else sizes[k]
        out += struct.pack(">i", n) + e
    return out


def test_vmc_bundle_with_an_element_size_of_minus_4_is_dropped_at_once():
    from mpeg4face.encoder.vmc import VmcFaces

    datagram = b"#bundle\x00" + b"\x00" * 8 + struct.pack(">i", -4)
    assert len(datagram) == 20
    faces = VmcFaces()
    _, took = _returns_within(lambda: faces.feed(datagram), 1.0)
    assert faces.malformed == 1 and faces.faces == 0
    # and the listener still works afterwards
    faces.feed(_osc_bundle(_osc_msg("/VMC/Ext/Blend/Val", "jawOpen", 0.5), _osc_msg("/VMC/Ext/Blend/Apply")))
    assert faces.faces == 1 and faces.malformed == 1


@pytest.mark.parametrize("size", [-4, -1, 0, 2, 7, 1 << 30, -(1 << 31)])
def test_vmc_bad_element_sizes_are_counted(size):
    from mpeg4face.encoder.vmc import VmcFaces

    faces = VmcFaces()
    apply = _osc_msg("/VMC/Ext/Blend/Apply")
    _returns_within(lambda: faces.feed(_osc_bundle(apply, apply, sizes=[None, size])), 1.0)
    assert faces.malformed == 1 and faces.faces == 0          # dropped whole


def test_vmc_element_counts_and_nesting_are_bounded():
    from mpeg4face.encoder.vmc import MAX_BUNDLE_DEPTH, MAX_OSC_ELEMENTS, VmcFaces

    apply = _osc_msg("/VMC/Ext/Blend/Apply")          # 24 bytes: "/VMC/Ext/Blend/Apply\0..." and ","
    faces = VmcFaces()
    faces.feed(_osc_bundle(*[b"/\x00\x00\x00"] * (MAX_OSC_ELEMENTS + 1)))
    assert faces.malformed == 1
    faces.feed(_osc_bundle(*[b"/\x00\x00\x00"] * (MAX_OSC_ELEMENTS - 1), apply))
    assert faces.malformed == 1 and faces.faces == 1 and faces.ignored == MAX_OSC_ELEMENTS - 1
    nested = apply
    for _ in range(MAX_BUNDLE_DEPTH + 1):
        nested = _osc_bundle(nested)
    faces.feed(nested)
    assert faces.faces == 2                                       # top bundle + MAX_BUNDLE_DEPTH inside
    faces.feed(_osc_bundle(nested))
    assert faces.malformed == 2 and faces.faces == 2


def test_vmc_random_bundles_return_within_a_second():
    from mpeg4face.encoder.vmc import MAX_DATAGRAM, VmcFaces

    rng = np.random.default_rng(7)
    faces = VmcFaces()
    leaves = [_osc_msg("/VMC/Ext/Blend/Val", "jawOpen", 0.25), _osc_msg("/VMC/Ext/Blend/Apply"),
              b"/\x00\x00\x00", b"#bundle\x00", b"\x00" * 4]

    def bundle(depth):
        elements, sizes = [], []
        for _ in range(int(rng.integers(0, 5))):
            e = bundle(depth + 1) if depth < 7 and rng.random() < 0.4 else leaves[int(rng.integers(len(leaves)))]
            elements.append(e)
            r = rng.random()
            sizes.append(None if r < 0.6 else int(rng.choice([-4, -8, -1, 0, 3, 1 << 31 - 1, -(1 << 31),
                                                               len(e) + 4, len(e) - 4])))
        b = _osc_bundle(*elements, sizes=sizes)
        if rng.random() < 0.2:                            # truncated, or with a random tail
            b = b[: int(rng.integers(8, len(b) + 1))] if rng.random() < 0.5 else b + rng.bytes(int(rng.integers(1, 9)))
        return b

    worst = 0.0
    for _ in range(400):
        d = bundle(0)[:MAX_DATAGRAM]
        _, took = _returns_within(lambda: faces.feed(d), 1.0)
        worst = max(worst, took)
    assert worst < 1.0
    assert faces.malformed > 50 and faces.faces > 10
    assert np.all((faces.latest() >= 0) & (faces.latest() <= 1))
