"""Error types shared by the decoder, the renderer and the command line.

Every problem caused by the user's input (a file, a command-line value, a network
message) is raised as :class:`InputError`, which names the source and, where it is
known, the position in it.  The command line turns any :class:`Mpeg4FaceError` into a
one-line message and exit status 2.
"""
from __future__ import annotations

import os
import re

#: characters of a message part (a file name, a quoted token) kept before "..."
MAX_SHOWN = 300

# control characters, line and paragraph separators, lone surrogates: shown escaped
_UNPRINTABLE = re.compile("[\x00-\x1f\x7f-\x9f\u2028\u2029\ud800-\udfff]")


def printable(text: str, limit: int = MAX_SHOWN) -> str:
    """``text`` safe to print on one line of a terminal: control characters escaped (a
    hostile file name cannot move the cursor or fake a second line) and at most
    ``limit`` characters."""
    text = _UNPRINTABLE.sub(lambda m: f"\\x{ord(m.group()):02x}" if ord(m.group()) < 256
                            else f"\\u{ord(m.group()):04x}", str(text))
    return text if len(text) <= limit else text[: limit - 3] + "..."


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
            where.append(printable(self.source))
        if self.line is not None:
            where.append(str(self.line))
            if self.column is not None:
                where.append(str(self.column))
        prefix = ":".join(where)
        if self.offset is not None:
            prefix = f"{prefix} ({self.offset})" if prefix else f"({self.offset})"
        message = printable(self.message, 4 * MAX_SHOWN)
        return f"{prefix}: {message}" if prefix else message


class OutputError(Mpeg4FaceError, OSError):
    """An output could not be written (missing folder, no permission, disk full)."""
