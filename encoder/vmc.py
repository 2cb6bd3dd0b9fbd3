"""Live ARKit blendshapes over the VMC protocol (OSC over UDP), as face-capture apps send
them (iFacialMocap, Waidayo, VSeeFace's "perfect sync" senders, ...).

The messages this reads::

    /VMC/Ext/Blend/Val   s:name f:value     one blendshape coefficient (ARKit names,
                                            the first letter in either case)
    /VMC/Ext/Blend/Apply                    the values so far make one face

Other addresses are ignored; so are unknown names.  The datagrams come from anywhere on
the port and are hostile until read: each is at most :data:`MAX_DATAGRAM` bytes and is
parsed by ``python-osc`` (a bundle's nesting is bounded), a value must be a finite
number (clipped to 0..1), at most :data:`MAX_NAMES_PER_FACE` values count towards one
face, and everything malformed is counted, never raised.  :class:`VmcFaces` keeps only
the latest applied face: a sender at any rate costs one dictionary update per value.
"""
from __future__ import annotations

import math
import threading

import numpy as np

from ..decoder.face import tables

__all__ = ["MAX_DATAGRAM", "MAX_NAMES_PER_FACE", "VmcFaces"]

#: bytes of one datagram read (a face of 52 values is about 2.5 kB)
MAX_DATAGRAM = 16 * 1024
#: values collected between two Apply messages (more are dropped)
MAX_NAMES_PER_FACE = 256
#: bundles inside bundles (OSC allows any depth)
MAX_BUNDLE_DEPTH = 4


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
        from pythonosc.osc_bundle import OscBundle
        from pythonosc.osc_message import OscMessage

        if len(data) > MAX_DATAGRAM or not data:
            self.malformed += 1
            return
        try:
            if OscBundle.dgram_is_bundle(data):
                messages = list(self._flatten(OscBundle(data), 0))
            else:
                messages = [OscMessage(data)]
        except Exception:  # noqa: BLE001 - a hostile datagram is counted, never raised
            self.malformed += 1
            return
        for m in messages:
            self._message(m)

    def _flatten(self, bundle, depth: int):
        from pythonosc.osc_bundle import OscBundle

        if depth > MAX_BUNDLE_DEPTH:
            raise ValueError("bundles nested too deep")
        for item in bundle:
            if isinstance(item, OscBundle):
                yield from self._flatten(item, depth + 1)
            else:
                yield item

    def _message(self, m) -> None:
        address = m.address
        if address == "/VMC/Ext/Blend/Val":
            params = m.params
            if len(params) != 2 or not isinstance(params[0], str) or not isinstance(params[1], (int, float)):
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
