"""Helpers for the call tests: a room server in this process, senders and receivers
as the CLI builds them, and free ports."""
from __future__ import annotations

import asyncio
import os
import socket
import time

import numpy as np
from mpeg4face.decoder.receiver import Receiver
from mpeg4face.decoder.stream import protocol as proto
from mpeg4face.decoder.stream.fap_file import read_fap
from mpeg4face.decoder.stream.live import LiveEncoder
from mpeg4face.net.client import CallClient, Endpoint, send_stream

SAMPLES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "samples")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def speech():
    return read_fap(os.path.join(SAMPLES, "speech.fap"))


def fdp_blob(name: str | None) -> bytes:
    if not name:
        return b""
    from mpeg4face.decoder.fdp.definition import read_fdp
    from mpeg4face.decoder.fdp.wire import pack_fdp

    return pack_fdp(read_fdp(os.path.join(SAMPLES, name)))


def reconstruction(seq, **kw):
    """What a live encoder's receiver reconstructs, frame by frame: (F, 68) values."""
    enc = LiveEncoder(seq.fps, **kw)
    return np.array([enc.encode(seq.frame_numbers[i], seq.masks[i], seq.values[i], seq.visemes[i],
                                seq.expressions[i])[1].values for i in range(len(seq))])


class Sender:
    def __init__(self, base: str, room: str, name: str, seq=None, fdp: bytes = b"", token=None, fallbacks=(),
                 start_in: float = 0.2):
        self.seq = seq if seq is not None else speech()
        self.encoder = LiveEncoder(self.seq.fps)
        self.meta = proto.SessionMeta(name, self.encoder.fps, 1, self.encoder.intra_every, time.time() + start_in,
                                      "s-" + name)
        self.client = CallClient(Endpoint.parse(f"{base}/{room}/{name}"), fallbacks=tuple(fallbacks), token=token,
                                 send=True, receive=False, header=proto.header(self.meta, fdp))
        self.task = asyncio.ensure_future(self.client.run())
        self.sending = None
        self.frames_sent: list[int] = []

    async def start(self, loop=False, fast=False, stop=None):
        await asyncio.wait_for(self.client.connected.wait(), 10)
        self.sending = asyncio.ensure_future(send_stream(self.client, self.meta, self.seq, encoder=self.encoder,
                                                         loop=loop, fast=fast, stop=stop,
                                                         on_frame=self.frames_sent.append))
        return self

    async def finish(self, bye=True):
        if self.sending is not None:
            rep = await self.sending
        else:
            rep = None
        if bye:
            await self.client.bye("done", self.task)
        else:
            await self.client.aclose(self.task)
        return rep


class Listener:
    """A receiving participant: a Receiver fed by a CallClient."""

    def __init__(self, base: str, room: str, token=None, fallbacks=(), record=True, personalise=False):
        self.rx = Receiver(record=record, personalise=personalise, background=True)
        self.client = CallClient(Endpoint.parse(f"{base}/{room}"), fallbacks=tuple(fallbacks), token=token,
                                 send=False, receive=True, on_message=self.rx.feed)
        self.task = asyncio.ensure_future(self.client.run())

    async def connected(self):
        await asyncio.wait_for(self.client.connected.wait(), 10)
        return self

    async def close(self):
        await self.client.aclose(self.task)
        self.rx.close()


async def until(cond, timeout=10.0, step=0.01):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        await asyncio.sleep(step)
    return False
