"""Reading input files safely: regular files only, their size checked before reading.

Every reader of the decoder goes through :func:`read_input_file`: an FDP, a ``.fap``
or ``.fba`` stream, a mesh and its material library, an image, a WAV.  A device
(``/dev/zero``), a FIFO or a socket is refused at once (opening does not block on a
FIFO), and so is a file larger than the limit for its kind (:mod:`.limits`); a file
that grows while it is read is cut at the limit and refused.  Problems are
:class:`InputError` naming the file.
"""
from __future__ import annotations

import os
import stat

import numpy as np

from .errors import InputError

__all__ = ["read_input_file", "check_lines"]


def read_input_file(path: str | os.PathLike, what: str, limit: int) -> bytes:
    """The bytes of ``path``, a regular file of at most ``limit`` bytes; ``what`` names
    the kind in messages ("FDP file", "texture image", ...)."""
    path = os.fspath(path)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise InputError(f"{what} not found" if what != "file" else "file not found", path) from None
    except IsADirectoryError:
        raise InputError(f"is a folder, not a {what}", path) from None
    except OSError as exc:
        raise InputError(f"cannot read ({exc.strerror})", path) from None
    try:
        info = os.fstat(fd)
        if stat.S_ISDIR(info.st_mode):
            raise InputError(f"is a folder, not a {what}", path)
        if not stat.S_ISREG(info.st_mode):
            kind = "a FIFO" if stat.S_ISFIFO(info.st_mode) else "a socket" if stat.S_ISSOCK(info.st_mode) \
                else "a device"
            raise InputError(f"is {kind}, not a regular file: a {what} is read from a regular file", path)
        if info.st_size > limit:
            raise InputError(f"the {what} is {info.st_size:,} bytes; at most {limit:,} are accepted", path)
        chunks, size = [], 0
        while True:
            chunk = os.read(fd, min(1 << 20, limit + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
            if size > limit:
                raise InputError(f"the {what} grew past {limit:,} bytes while it was read", path)
    except OSError as exc:
        raise InputError(f"cannot read ({exc.strerror})", path) from None
    finally:
        os.close(fd)
    return b"".join(chunks)


def check_lines(data: bytes, source: str, limit: int) -> None:
    """Refuse a line-based text whose longest line is over ``limit`` bytes, naming the
    line (vectorised: linear in the bytes, whatever the lines)."""
    if len(data) <= limit:
        return
    ends = np.flatnonzero(np.frombuffer(data, np.uint8) == 10)
    bounds = np.r_[-1, ends, len(data)]
    lengths = np.diff(bounds) - 1
    k = int(np.argmax(lengths))
    if lengths[k] > limit:
        raise InputError(f"line of {int(lengths[k]):,} bytes; at most {limit:,} are accepted", source, k + 1)
