"""Live ARKit blendshapes over the VMC protocol (OSC over UDP), as face-capture apps send
them (iFacialMocap, Waidayo, VSeeFace's "perfect sync" senders, ...).

The messages this reads::

    /VMC/Ext/Blend/Val   s:name f:value     one blendshape coefficient (ARKit names,
                                            the first letter in either case)
    /VMC/Ext/Blend/Apply                    the values so far make one face

Other addresses are ignored; so are unknown names.  The datagrams come from anywhere on
the port and are hostile until read: each is at most :data:`MAX_DATAGRAM` bytes and is
parsed here (:func:`parse_osc`), with bounds of its own: every size is checked against
what is left of the datagram before it is used (a negative or oversized bundle element
is refused, not looped over), bundles nest at most :data:`MAX_BUNDLE_DEPTH` deep, one
datagram holds at most :data:`MAX_OSC_ELEMENTS` messages and bundles, a message at most
:data:`MAX_OSC_ARGUMENTS` arguments, nested in arrays at most :data:`MAX_OSC_ARRAY_DEPTH`
deep.  The work is linear in the datagram.  A value must be a finite number (clipped to
0..1), at most :data:`MAX_NAMES_PER_FACE` values count towards one face, and everything
malformed is counted, never raised: a datagram that cannot be read is dropped whole.
:class:`VmcFaces` keeps only the latest applied face: a sender at any rate costs one
dictionary update per value.

(python-osc's parser is not used on received datagrams: its bundle reader never
advances past an element size of -4, so one 20-byte datagram hung the sender's event
loop.)
"""
from __future__ import annotations

import math
import struct
import threading
from typing import NamedTuple

import numpy as np

from ..decoder.face import tables

__all__ = ["MAX_BUNDLE_DEPTH", "MAX_DATAGRAM", "MAX_NAMES_PER_FACE", "MAX_OSC_ARGUMENTS", "MAX_OSC_ARRAY_DEPTH",
           "MAX_OSC_ELEMENTS", "OscError", "OscMessage", "VmcFaces", "parse_osc"]

#: bytes of one datagram read (a face of 52 values is about 2.5 kB)
MAX_DATAGRAM = 16 * 1024
#: values collected between two Apply messages (more are dropped)
MAX_NAMES_PER_FACE = 256
#: bundles inside bundles (OSC allows any depth)
MAX_BUNDLE_DEPTH = 4
#: messages and bundles in one datagram, at every depth (a face is 53 messages)
MAX_OSC_ELEMENTS = 1024
#: arguments of one message, array brackets included (a VMC message has at most a few)
MAX_OSC_ARGUMENTS = 256
#: arrays inside arrays in one message's arguments
MAX_OSC_ARRAY_DEPTH = 4

_BUNDLE = b"#bundle\x00"
# type tags with a fixed size in bytes, and how they read
_FIXED = {"i": (4, ">i"), "f": (4, ">f"), "h": (8, ">q"), "d": (8, ">d"), "t": (8, ">Q"),
          "c": (4, ">I"), "r": (4, ">I"), "m": (4, ">I")}
_EMPTY = {"T": True, "F": False, "N": None, "I": math.inf}


class OscError(ValueError):
    """A datagram that is not OSC, or goes beyond this reader's bounds."""


class OscMessage(NamedTuple):
    """One OSC message: its address and its arguments (arrays as lists)."""
    address: str
    params: list


def _string(data: bytes, i: int, end: int) -> tuple[str, int]:
    """The OSC string at ``data[i:end]`` (NUL-terminated, padded to 4 bytes) and the index
    after it."""
    z = data.find(b"\x00", i, end)
    if z < 0:
        raise OscError(f"a string at byte {i} is not terminated")
    after = (z + 4) & ~3
    if after > end:
        raise OscError(f"a string at byte {i} runs past its end")
    try:
        return data[i:z].decode("utf-8"), after
    except UnicodeDecodeError:
        raise OscError(f"a string at byte {i} is not UTF-8") from None


def _osc_message(data: bytes, i: int, end: int) -> OscMessage:
    address, i = _string(data, i, end)
    params: list = []
    if i == end:
        return OscMessage(address, params)             # no type tags: no arguments
    tags, i = _string(data, i, end)
    if not tags.startswith(","):
        raise OscError("the type tags do not start with ','")
    if len(tags) - 1 > MAX_OSC_ARGUMENTS:
        raise OscError(f"more than {MAX_OSC_ARGUMENTS} arguments")
    stack = [params]
    for tag in tags[1:]:
        if tag in _FIXED:
            size, fmt = _FIXED[tag]
            if i + size > end:
                raise OscError(f"argument {tag!r} runs past the end")
            value = struct.unpack_from(fmt, data, i)[0]
            i += size
        elif tag in _EMPTY:
            value = _EMPTY[tag]
        elif tag in "sS":
            value, i = _string(data, i, end)
        elif tag == "b":
            if i + 4 > end:
                raise OscError("a blob's size runs past the end")
            n = struct.unpack_from(">i", data, i)[0]
            if n < 0 or i + 4 + n > end:
                raise OscError(f"a blob of {n} bytes at byte {i} does not fit")
            value = data[i + 4:i + 4 + n]
            i += 4 + ((n + 3) & ~3)
            if i > end:
                raise OscError("a blob's padding runs past the end")
        elif tag == "[":
            if len(stack) > MAX_OSC_ARRAY_DEPTH:
                raise OscError(f"arrays nested more than {MAX_OSC_ARRAY_DEPTH} deep")
            inner: list = []
            stack[-1].append(inner)
            stack.append(inner)
            continue
        elif tag == "]":
            if len(stack) < 2:
                raise OscError("']' without '[' in the type tags")
            stack.pop()
            continue
        else:
            raise OscError(f"unknown type tag {tag!r}")   # its size is unknown: nothing after it can be read
        stack[-1].append(value)
    if len(stack) != 1:
        raise OscError("'[' without ']' in the type tags")
    return OscMessage(address, params)


def parse_osc(data: bytes) -> list[OscMessage]:
    """The messages of one OSC datagram (a message, or a bundle of messages and bundles),
    in order.  Raises :class:`OscError` for anything malformed or beyond the bounds; the
    work is linear in ``len(data)``."""
    if len(data) > MAX_DATAGRAM:
        raise OscError(f"a datagram of more than {MAX_DATAGRAM} bytes")
    out: list[OscMessage] = []
    elements = 0
    # (end of the bundle, index of its next element, depth)
    if data.startswith(_BUNDLE):
        if len(data) < 16:
            raise OscError("a bundle without its time tag")
        stack = [(len(data), 16, 0)]
    elif data.startswith(b"/"):
        return [_osc_message(data, 0, len(data))]
    else:
        raise OscError("neither a message nor a bundle")
    while stack:
        end, i, depth = stack.pop()
        if i == end:
            continue
        if i + 4 > end:
            raise OscError(f"a bundle element's size at byte {i} runs past the end")
        n = struct.unpack_from(">i", data, i)[0]
        start = i + 4
        if n <= 0 or n % 4 or start + n > end:
            raise OscError(f"a bundle element of {n} bytes at byte {i}")
        elements += 1
        if elements > MAX_OSC_ELEMENTS:
            raise OscError(f"more than {MAX_OSC_ELEMENTS} elements")
        stack.append((end, start + n, depth))            # the rest of this bundle, after the element
        if data.startswith(_BUNDLE, start):
            if depth + 1 > MAX_BUNDLE_DEPTH:
                raise OscError(f"bundles nested more than {MAX_BUNDLE_DEPTH} deep")
            if n < 16:
                raise OscError(f"a bundle without its time tag at byte {start}")
            stack.append((start + n, start + 16, depth + 1))
        elif data.startswith(b"/", start):
            out.append(_osc_message(data, start, start + n))
        else:
            raise OscError(f"a bundle element at byte {start} is neither a message nor a bundle")
    return out


class VmcFaces:
    """Collects VMC blendshape messages into faces: :meth:`feed` one datagram,
    :meth:`latest` the last applied face as 52 ARKit coefficients (thread-safe)."""

    def __init__(self):
        self._index = {n.lower(): k for k, n in enumerate(tables.ARKIT_NAMES)}
        self._pending = np.zeros(len(tables.ARKIT_NAMES))
        self._count = 0
        self._latest = np.zeros(len(tables.ARKIT_NAMES))
        self._lock = threading.Lock()
        self.faces = 0               # Apply messages taken
        self.values = 0              # values taken
        self.ignored = 0             # messages of other addresses, unknown names
        self.malformed = 0           # datagrams or messages that could not be read

    def feed(self, data: bytes) -> None:
        """Takes one datagram; a malformed one is dropped whole and counted."""
        if len(data) > MAX_DATAGRAM or not data:
            self.malformed += 1
            return
        try:
            messages = parse_osc(bytes(data))
        except OscError:
            self.malformed += 1
            return
        for m in messages:
            self._message(m)

    def _message(self, m) -> None:
        address = m.address
        if address == "/VMC/Ext/Blend/Val":
            params = m.params
            if (len(params) != 2 or not isinstance(params[0], str) or isinstance(params[1], bool)
                    or not isinstance(params[1], (int, float))):
                self.malformed += 1
                return
            k = self._index.get(params[0].lower())
            if k is None:
                self.ignored += 1
                return
            v = float(params[1])
            if not math.isfinite(v):
                self.malformed += 1
                return
            if self._count >= MAX_NAMES_PER_FACE:
                self.ignored += 1
                return
            self._pending[k] = min(max(v, 0.0), 1.0)
            self._count += 1
            self.values += 1
        elif address == "/VMC/Ext/Blend/Apply":
            with self._lock:
                self._latest = self._pending.copy()
            self._count = 0
            self.faces += 1
        else:
            self.ignored += 1

    def latest(self) -> np.ndarray:
        """(52,) the last applied face's coefficients (0 before the first)."""
        with self._lock:
            return self._latest.copy()
