"""Atomic file output: a file is either completely written or not there at all.

An output path is written the way a careful Unix tool writes it:

* a regular file (new or existing) is written to a temporary file in the same folder,
  then renamed onto it; an existing file keeps its permissions;
* a symbolic link is followed: its target is replaced, the link stays a link;
* a device, FIFO or socket (``/dev/null``, a named pipe) is written through in place:
  it is never replaced by a regular file.  A FIFO waits for a reader, up to
  :data:`FIFO_WAIT_S`.  ``/dev/stdout``, ``/dev/stderr``, ``/dev/fd/N`` and
  ``/proc/self/fd/N`` are written to the process's own descriptor, whatever it is
  (a pipe, or a file opened for appending by the shell, which is appended to, not
  replaced).  Such a write is not atomic (a device cannot be renamed onto), and an
  error while writing (``/dev/full``) is an :class:`OutputError`;
* a folder, a missing folder or a folder where nothing can be created is an
  :class:`OutputError` naming the path, before any work when :func:`check_writable` is
  called first.
"""
from __future__ import annotations

import contextlib
import errno
import os
import re
import stat
import tempfile
import time
from typing import IO, Iterator

from .errors import OutputError

__all__ = ["OutputSet", "atomic_output", "check_writable", "check_folder_writable", "output_target", "own_descriptor"]


#: how long a FIFO output waits for a reader (seconds) before it is an error
FIFO_WAIT_S = 30.0

_FD_PATH = re.compile(r"/(?:proc/(self|thread-self|\d+)/fd|dev/fd)/(\d+)")
_STD = {"/dev/stdin": 0, "/dev/stdout": 1, "/dev/stderr": 2}


def own_descriptor(path: str | os.PathLike) -> int | None:
    """The file descriptor of this process that ``path`` names (``/dev/stdout``,
    ``/dev/fd/N``, ``/proc/self/fd/N``, or a link to one), or None."""
    p = os.path.abspath(os.fspath(path))
    for _ in range(40):                      # symbolic links, one at a time
        if p in _STD:
            return _STD[p]
        m = _FD_PATH.fullmatch(p)
        if m and (m[1] in (None, "self", "thread-self") or int(m[1]) == os.getpid()):
            return int(m[2])
        try:
            if not os.path.islink(p):
                return None
            p = os.path.normpath(os.path.join(os.path.dirname(p), os.readlink(p)))
        except (OSError, ValueError):
            return None
    return None


def output_target(path: str | os.PathLike) -> tuple[str, bool]:
    """Where writing ``path`` goes: the path itself, or a symbolic link's final target;
    and whether that is a special file (device, FIFO, socket, or one of this process's
    open descriptors such as ``/dev/stdout``) to write through."""
    path = os.fspath(path)
    try:
        if own_descriptor(path) is not None:
            return path, True
        info = os.stat(path)                 # follows links
    except FileNotFoundError:
        return (os.path.realpath(path) if os.path.islink(path) else path), False
    except (ValueError, UnicodeError):
        raise OutputError(f"{path}: is not a valid file name") from None
    except OSError as exc:
        raise OutputError(f"{path}: cannot write here ({exc.strerror})") from None
    if stat.S_ISDIR(info.st_mode):
        raise OutputError(f"{path}: is a folder, not a file")
    if not stat.S_ISREG(info.st_mode):
        return path, True                    # written through as named: never replaced
    return (os.path.realpath(path) if os.path.islink(path) else path), False


def _open_special(path: str, mode: str) -> IO:
    """Open a device, FIFO or own descriptor for writing, without truncating or
    replacing it; a FIFO waits up to FIFO_WAIT_S for a reader."""
    fd = own_descriptor(path)
    if fd is not None:
        return os.fdopen(os.dup(fd), mode)   # /dev/stdout: the descriptor itself (a ">> log" appends)
    if stat.S_ISFIFO(os.stat(path).st_mode):
        waited = 0.0
        while True:
            try:
                raw = os.open(path, os.O_WRONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
                break
            except OSError as exc:
                if exc.errno != errno.ENXIO or waited >= FIFO_WAIT_S:
                    if exc.errno == errno.ENXIO:
                        raise OutputError(f"{path}: a FIFO that nothing reads from (waited {FIFO_WAIT_S:g} s)") \
                            from None
                    raise
                time.sleep(0.05)
                waited += 0.05
        os.set_blocking(raw, True)
        return os.fdopen(raw, mode)
    return open(path, mode)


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
            with _open_special(target, mode) as fh:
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
        if own_descriptor(path) is None and not os.access(target, os.W_OK):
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


class OutputSet:
    """The outputs of one command, written all together or not at all.

    Every output is written first to a temporary file beside its target (any writer can
    write it: :meth:`path` gives its name, :meth:`open` opens it); nothing appears under
    the targets' names until :meth:`commit`, which renames them into place one after the
    other.  :meth:`discard` (or leaving the ``with`` block by an exception) removes every
    temporary file, and the folders :meth:`folder` created, so that a command that fails
    leaves nothing behind.  A special target (``/dev/null``, ``/dev/stdout``, a FIFO) is
    staged in a private temporary folder and written through at commit, before the
    renames (it cannot be taken back).

    >>> with OutputSet() as out:
    ...     save_png(out.path("a.png"), image)    # a.png appears at the end of the block
    """

    def __init__(self) -> None:
        self._staged: list[tuple[str, str, str, bool]] = []    # (name given, temporary, target, special)
        self._folders: list[str] = []                          # created here, removed on discard
        self._private: str | None = None
        self._done = False

    def __enter__(self) -> "OutputSet":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.discard()

    def folder(self, path: str | os.PathLike) -> None:
        """Make sure folder ``path`` exists (its parent must): it is created now if it is
        missing, and removed again on :meth:`discard` (if nothing else was put there)."""
        path = os.fspath(path)
        if os.path.isdir(path):
            check_folder_writable(path)
            return
        parent = os.path.dirname(os.path.abspath(path))
        if os.path.lexists(path):
            raise OutputError(f"{path}: exists and is not a folder")
        if not os.path.isdir(parent):
            raise OutputError(f"{path}: folder {parent} does not exist")
        try:
            os.mkdir(path)
        except OSError as exc:
            raise OutputError(f"{path}: cannot create the folder ({exc.strerror})") from None
        self._folders.append(os.path.abspath(path))
        check_folder_writable(path)

    def path(self, path: str | os.PathLike) -> str:
        """The temporary file to write ``path``'s content to (created, empty); it becomes
        ``path`` at :meth:`commit`.  The destination is checked here
        (:func:`check_writable`)."""
        if self._done:
            raise RuntimeError("this OutputSet has been committed or discarded")
        path = os.fspath(path)
        check_writable(path)
        target, special = output_target(path)
        if special:
            if self._private is None:
                self._private = tempfile.mkdtemp(prefix="mpeg4face-")
            folder = self._private
        else:
            folder = os.path.dirname(os.path.abspath(target))
        # the extension is kept (writers may look at it); the rest of the name is not needed
        ext = os.path.splitext(os.path.basename(target))[1]
        ext = ext if ext.isascii() and ext[1:].isalnum() else ""
        try:
            fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=ext, dir=folder)
        except OSError as exc:
            raise OutputError(f"{path}: cannot write here ({exc.strerror})") from None
        os.close(fd)
        self._staged.append((path, tmp, target, special))
        return tmp

    @contextlib.contextmanager
    def open(self, path: str | os.PathLike, mode: str = "wb") -> Iterator[IO]:
        """Open the temporary file of ``path`` for writing (see :meth:`path`)."""
        tmp = self.path(path)
        try:
            with open(tmp, mode) as fh:
                yield fh
        except OSError as exc:
            raise OutputError(f"{os.fspath(path)}: cannot write ({exc.strerror or exc})") from None

    @property
    def names(self) -> list[str]:
        """The outputs staged so far, as named."""
        return [s[0] for s in self._staged]

    def commit(self) -> None:
        """Put every output in place: special targets written through first, then the
        temporary files renamed onto their targets (an existing file keeps its
        permissions)."""
        if self._done:
            return
        try:
            for name, tmp, target, special in self._staged:
                if special:
                    with open(tmp, "rb") as src, atomic_output(name, "wb") as dst:
                        while True:
                            block = src.read(1 << 20)
                            if not block:
                                break
                            dst.write(block)
            for name, tmp, target, special in self._staged:
                if special:
                    continue
                try:
                    try:
                        mode = stat.S_IMODE(os.stat(target).st_mode)
                    except OSError:
                        mode = 0o666 & ~_umask()
                    os.chmod(tmp, mode)
                    os.replace(tmp, target)
                except OSError as exc:
                    raise OutputError(f"{name}: cannot write ({exc.strerror or exc})") from None
        except BaseException:
            self.discard()
            raise
        self._done = True
        self._cleanup_private()

    def discard(self) -> None:
        """Remove every temporary file and the folders created here (if empty)."""
        for _name, tmp, _target, _special in self._staged:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        for folder in reversed(self._folders):
            with contextlib.suppress(OSError):
                os.rmdir(folder)
        self._folders = []
        self._cleanup_private()
        self._done = True

    def _cleanup_private(self) -> None:
        if self._private is not None:
            import shutil

            shutil.rmtree(self._private, ignore_errors=True)
            self._private = None
