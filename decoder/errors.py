"""Error types shared by the decoder, the renderer and the command line.

Every problem caused by the user's input (a file, a command-line value, a network
message) is raised as :class:`InputError`, which names the source and, where it is
known, the position in it.  The command line turns any :class:`Mpeg4FaceError` into a
one-line message and exit status 2.
"""
from __future__ import annotations

import os


class Mpeg4FaceError(Exception):
    """Base class of every error this package raises on purpose."""


class InputError(Mpeg4FaceError, ValueError):
    """Bad input: the message says what is wrong and where.

    ``source`` is a file name (or a description such as ``"--size"``); ``line`` and
    ``column`` are 1-based; ``offset`` is a byte or bit position for binary inputs.
    """

    def __init__(self, message: str, source: str | os.PathLike | None = None,
                 line: int | None = None, column: int | None = None,
                 offset: str | None = None):
        self.message = message
        self.source = None if source is None else os.fspath(source)
        self.line = line
        self.column = column
        self.offset = offset
        super().__init__(str(self))

    def __str__(self) -> str:  # "file:line:col: message"
        where = []
        if self.source is not None:
            where.append(self.source)
        if self.line is not None:
            where.append(str(self.line))
            if self.column is not None:
                where.append(str(self.column))
        prefix = ":".join(where)
        if self.offset is not None:
            prefix = f"{prefix} ({self.offset})" if prefix else f"({self.offset})"
        return f"{prefix}: {self.message}" if prefix else self.message


class OutputError(Mpeg4FaceError, OSError):
    """An output could not be written (missing folder, no permission, disk full)."""
