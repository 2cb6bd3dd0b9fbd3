"""The ``mpeg4face`` command line: a thin layer over the library.

One module per command group: :mod:`.view` (render, play, export, model, gallery),
:mod:`.speech` (say), :mod:`.track` (track), :mod:`.bitstream` (encode, decode), :mod:`.call` (serve, send,
receive, room), :mod:`.benchmark` (bench);
:mod:`.common` holds the options and loaders they share.

Every subcommand parses its arguments, calls the library and maps problems with the
user's input to a one-line message on stderr and exit status 2 (never a traceback).
"""
from __future__ import annotations

import argparse
import os
import sys
from typing import Sequence

# One BLAS thread unless the user asks for more (set before numpy loads).  The decoder's
# dense linear algebra is small (thousands of rows at most), and threaded OpenBLAS spins
# when a core is busy: texture fitting took 7.7 s instead of 0.1 s with one of two cores
# loaded.
for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from .. import __version__  # noqa: E402
from . import benchmark, bitstream, call, convert, speech, track, view  # noqa: E402
from .common import EXIT_INTERNAL, EXIT_OK, EXIT_USAGE  # noqa: E402

__all__ = ["main", "build_parser", "EXIT_OK", "EXIT_INTERNAL", "EXIT_USAGE"]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # argparse's own errors: usage line + message, status 2
        self.print_usage(sys.stderr)
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="mpeg4face", description="MPEG-4 face decoder and player: personalise a head "
                     "from FDPs, animate it with FAP streams, render it with OpenGL.")
    parser.add_argument("--version", action="version", version=f"mpeg4face {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for group in (view, speech, bitstream, call, track, convert, benchmark):
        group.add_commands(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    import warnings

    import numpy as np

    from ..decoder.errors import Mpeg4FaceError, printable

    # every result is checked for finiteness where it matters; numpy's own warnings
    # about overflow in hostile input would only put extra lines before the error
    np.seterr(all="ignore")
    warnings.simplefilter("ignore", RuntimeWarning)

    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "_needs_fap", False) and not args.fap:
        parser.error("play needs --fap FILE.fap (or --fba FILE.fba)")
    try:
        return args.func(args)
    except Mpeg4FaceError as exc:
        print(f"mpeg4face: error: {printable(str(exc), 2000)}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("mpeg4face: interrupted", file=sys.stderr)
        return 130
    except MemoryError:
        print("mpeg4face: error: out of memory", file=sys.stderr)
        return EXIT_INTERNAL
    except Exception as exc:           # a bug, not the user's input: one line, traceback on request
        if os.environ.get("MPEG4FACE_DEBUG"):
            raise
        print(f"mpeg4face: internal error: {type(exc).__name__}: {printable(str(exc), 500)} "
              "(this is a bug; set MPEG4FACE_DEBUG=1 "
              "for the traceback)", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
