"""``bench``: the project's benchmark (:mod:`mpeg4face.bench`), printed as a table or JSON."""
from __future__ import annotations

import json
import sys

from .common import EXIT_OK, add_size, load_fap


def add_commands(sub) -> None:
    """Add this group's subcommands to the ``mpeg4face`` parser's subparsers."""
    p = sub.add_parser("bench", help="measure speed; print a table of medians",
                       description="Benchmark: model load, first frame, shell-to-PNG, steady headless "
                       "frames per second. Prints medians over repeated runs.")
    p.add_argument("--repeat", type=int, default=5, help="repetitions per measurement (default 5)")
    p.add_argument("--frames", type=int, default=120, help="frames per steady-rate run (default 120)")
    add_size(p, "512x512")
    p.add_argument("--json", action="store_true", help="print the results as JSON instead of a table")
    p.add_argument("--bitstream-fap", nargs="*", default=[], metavar="FILE.fap",
                   help="more .fap files for the bitstream rate/distortion rows")
    p.add_argument("--only-bitstream", action="store_true", help="run only the bitstream rows")
    p.set_defaults(func=cmd_bench)


def cmd_bench(args) -> int:
    from ..bench import format_table, run_benchmarks

    for path in args.bitstream_fap:
        load_fap(path)                      # bad input: a clear error before the long run
    from ..decoder.errors import InputError
    from ..render.offscreen import parse_size

    if args.repeat < 1 or args.frames < 1:
        raise InputError("--repeat and --frames must be at least 1", "bench")
    if args.only_bitstream:
        from ..bench import bitstream_rows

        rows = bitstream_rows(args.repeat, tuple(args.bitstream_fap))
    else:
        rows = run_benchmarks(size=parse_size(args.size), repeat=args.repeat, frames=args.frames,
                              bitstream_files=tuple(args.bitstream_fap))
    if args.json:
        json.dump(rows, sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        print(format_table(rows))
    return EXIT_OK
