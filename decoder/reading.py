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

from .errors import InputError

__all__ = ["read_input_file"]


def read_input_file(path: str | os.PathLike, what: str, limit: int) -> bytes:
    """The bytes of ``path``, a regular file of at most ``limit`` bytes; ``what`` names
    the kind in messages ("FDP file", "texture image", ...)."""
    path = os.fspath(path)

    def refuse(info) -> None:
        if stat.S_ISDIR(info.st_mode):
            raise InputError(f"is a folder, not a {what}", path)
        if not stat.S_ISREG(info.st_mode):
            kind = "a FIFO" if stat.S_ISFIFO(info.st_mode) else "a socket" if stat.S_ISSOCK(info.st_mode) \
                else "a device"
            raise InputError(f"is {kind}, not a regular file: a {what} is read from a regular file", path)
        if info.st_size > limit:
            raise InputError(f"the {what} is {info.st_size:,} bytes; at most {limit:,} are accepted", path)

    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0)
    try:
        refuse(os.stat(path))                 # before opening: opening a device may do something
        fd = os.open(path, flags)
    except InputError:
        raise
    except FileNotFoundError:
        raise InputError(f"{what} not found" if what != "file" else "file not found", path) from None
    except IsADirectoryError:
        raise InputError(f"is a folder, not a {what}", path) from None
    except (ValueError, UnicodeError):        # a NUL byte or a lone surrogate in the name
        raise InputError(f"the {what}'s name is not a valid file name", path) from None
    except OSError as exc:
        raise InputError(f"cannot read ({exc.strerror})", path) from None
    try:
        refuse(os.fstat(fd))                  # the file opened is the one checked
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
