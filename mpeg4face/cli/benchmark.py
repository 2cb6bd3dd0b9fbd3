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
    p.add_argument("--rd-plot", default="rd_curves.png", metavar="FILE.png",
                   help="where the bitstream rows draw their rate-distortion curves (default rd_curves.png; "
                   "'' for none)")
    p.add_argument("--only-call", action="store_true", help="run only the live-call rows (latency through serve, "
                   "relay load on NATS, receiver memory)")
    p.add_argument("--only-track", action="store_true", help="run only the camera tracker's rows (needs the "
                   "track extra)")
    p.add_argument("--quick", action="store_true", help="with --only-call / --only-track: shorter runs")
    p.add_argument("--fuzz", type=int, metavar="N", help="instead: fuzz every parser with N hostile inputs each "
                   "(seeded, reproducible); exit status 1 if any input ends in anything but a result or a clean "
                   "error, or takes over a second")
    p.add_argument("--fuzz-seed", type=int, default=0, metavar="S", help="seed of the fuzzing run (default 0)")
    p.add_argument("--fuzz-parsers", metavar="NAME,...", help="only these parsers (default all: "
                   "fap, fba-file, fba-stream, fdp-text, fdp-json, fdp-vrml, fdp-files, obj, vrml-surface)")
    p.add_argument("--fuzz-save", metavar="DIR", help="save every failing input (and why) into DIR")
    p.add_argument("--fuzz-replay", nargs=2, metavar=("PARSER", "FILE"), help="run one saved input again")
    p.set_defaults(func=cmd_bench)


def cmd_bench(args) -> int:
    from ..bench import format_table, run_benchmarks

    if args.fuzz is not None or args.fuzz_replay:
        return _fuzz(args)
    for path in args.bitstream_fap:
        load_fap(path)                      # bad input: a clear error before the long run
    from ..decoder.errors import InputError
    from ..render.offscreen import parse_size

    if args.repeat < 1 or args.frames < 1:
        raise InputError("--repeat and --frames must be at least 1", "bench")
    if args.only_bitstream:
        from ..bench import bitstream_rows

        rows = bitstream_rows(args.repeat, tuple(args.bitstream_fap), rd_plot=args.rd_plot or None)
    elif args.only_track:
        from ..bench_track import track_rows

        rows = track_rows(quick=args.quick)
    elif args.only_call:
        from ..bench_call import call_rows

        rows = call_rows(quick=args.quick)
    else:
        rows = run_benchmarks(size=parse_size(args.size), repeat=args.repeat, frames=args.frames,
                              bitstream_files=tuple(args.bitstream_fap), rd_plot=args.rd_plot or None)
    if args.json:
        json.dump(rows, sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        print(format_table(rows))
    return EXIT_OK


def _fuzz(args) -> int:
    from .. import fuzz
    from ..decoder.errors import InputError

    if args.fuzz_replay:
        parser, path = args.fuzz_replay
        if parser not in fuzz.PARSERS:
            raise InputError(f"unknown parser {parser!r} (choose from {', '.join(fuzz.PARSERS)})", "--fuzz-replay")
        print(f"{parser} {path}: {fuzz.replay(parser, path)}")
        return EXIT_OK
    if not 1 <= args.fuzz <= 10_000_000:
        raise InputError(f"--fuzz {args.fuzz} is out of range 1..10000000", "--fuzz")
    parsers = tuple(p.strip() for p in args.fuzz_parsers.split(",")) if args.fuzz_parsers else fuzz.PARSERS
    unknown = [p for p in parsers if p not in fuzz.PARSERS]
    if unknown:
        raise InputError(f"unknown parser {unknown[0]!r} (choose from {', '.join(fuzz.PARSERS)})", "--fuzz-parsers")
    rows = fuzz.fuzz_rows(args.fuzz, args.fuzz_seed, parsers, save_dir=args.fuzz_save)
    if args.json:
        json.dump(rows, sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        print(fuzz.format_fuzz_table(rows))
    bad = sum(r.get("uncaught", 0) + r.get("slow", 0) for r in rows)
    return EXIT_OK if bad == 0 else 1
