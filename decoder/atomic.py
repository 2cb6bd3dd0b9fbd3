"""Atomic file output: a file is either completely written or not there at all.

An output path is written the way a careful Unix tool writes it:

* a regular file (new or existing) is written to a temporary file in the same folder,
  then renamed onto it; an existing file keeps its permissions;
* a symbolic link is followed: its target is replaced, the link stays a link;
* a device, FIFO or socket (``/dev/null``, ``/dev/stdout``, a pipe) is written through
  in place: it is never replaced by a regular file.  Such a write is not atomic (a
  device cannot be renamed onto), and an error while writing (``/dev/full``) is an
  :class:`OutputError`;
* a folder, a missing folder or a folder where nothing can be created is an
  :class:`OutputError` naming the path, before any work when :func:`check_writable` is
  called first.
"""
from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from typing import IO, Iterator

from .errors import OutputError

__all__ = ["atomic_output", "check_writable", "check_folder_writable", "output_target"]


def output_target(path: str | os.PathLike) -> tuple[str, bool]:
    """Where writing ``path`` goes: the path itself, or a symbolic link's final target;
    and whether that is a special file (device, FIFO, socket) to write through."""
    path = os.fspath(path)
    target = os.path.realpath(path) if os.path.islink(path) else path
    try:
        info = os.stat(target)
    except FileNotFoundError:
        return target, False
    except OSError as exc:
        raise OutputError(f"{path}: cannot write here ({exc.strerror})") from None
    if stat.S_ISDIR(info.st_mode):
        raise OutputError(f"{path}: is a folder, not a file")
    return target, not stat.S_ISREG(info.st_mode)


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, mode: str = "wb") -> Iterator[IO]:
    """Open ``path`` for writing (see the module docstring); on success the output is
    complete, and if the body raises, ``path`` is untouched (a regular file) or left as
    it was written so far (a device).  Problems with the destination and with writing
    raise :class:`OutputError` naming ``path``."""
    path = os.fspath(path)
    target, special = output_target(path)
    if special:
        try:
            with open(target, mode) as fh:
                yield fh
                fh.flush()
        except OutputError:
            raise
        except OSError as exc:
            raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from None
        return
    folder = os.path.dirname(os.path.abspath(target))
    if not os.path.isdir(folder):
        raise OutputError(f"{path}: folder {folder} does not exist")
    try:
        old_mode = stat.S_IMODE(os.stat(target).st_mode)
    except OSError:
        old_mode = 0o666 & ~_umask()
    try:
        fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix="-" + os.path.basename(target), dir=folder)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write here ({exc.strerror})") from None
    try:
        with os.fdopen(fd, mode) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, old_mode)
        os.replace(tmp, target)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and not isinstance(exc, OutputError):
            raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from None
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def check_writable(path: str | os.PathLike) -> None:
    """Fail early (before expensive work) if ``path`` cannot be written: for a regular
    file, a file is actually created (and removed) in its folder, so a folder where
    nothing can be created (``/proc``, a read-only mount) is found here."""
    path = os.fspath(path)
    target, special = output_target(path)
    if special:
        if not os.access(target, os.W_OK):
            raise OutputError(f"{path}: is not writable")
        return
    folder = os.path.dirname(os.path.abspath(target))
    if not os.path.isdir(folder):
        raise OutputError(f"{path}: folder {folder} does not exist")
    if os.path.exists(target) and not os.access(target, os.W_OK):
        raise OutputError(f"{path}: file is not writable")
    check_folder_writable(folder, path)


def check_folder_writable(folder: str, name: str | None = None) -> None:
    """Fail if no file can be created in ``folder`` (one is created and removed)."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".probe-", dir=folder)
    except OSError as exc:
        raise OutputError(f"{name or folder}: cannot write in {folder} ({exc.strerror})") from None
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(probe)
