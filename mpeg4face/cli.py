"""The ``mpeg4face`` command line: a thin layer over the library.

Every subcommand parses its arguments, calls the library and maps problems with the
user's input to a one-line message on stderr and exit status 2 (never a traceback).
"""
from __future__ import annotations

import argparse
import json
import sys
from typing import Sequence

from . import __version__

EXIT_OK = 0
EXIT_USAGE = 2

VIEW_NAMES = ("front", "left", "right", "three-quarter")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # argparse's own errors: usage line + message, status 2
        self.print_usage(sys.stderr)
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def _add_size(p: argparse.ArgumentParser, default: str) -> None:
    p.add_argument("--size", default=default, metavar="WxH",
                   help=f"image size in pixels (default {default})")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="mpeg4face", description="MPEG-4 face decoder and player: personalise a head "
                     "from FDPs, animate it with FAP streams, render it with OpenGL.")
    parser.add_argument("--version", action="version", version=f"mpeg4face {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    p = sub.add_parser("render", help="render the head to a PNG (headless, EGL)",
                       description="Render the neutral head headless (EGL) and write a PNG atomically.")
    p.add_argument("--out", required=True, metavar="FILE.png", help="output PNG file")
    _add_size(p, "512x512")
    p.add_argument("--view", default="front", choices=VIEW_NAMES,
                   help="camera preset: front, left (the face's own left side), right, three-quarter (default front)")
    p.add_argument("--samples", type=int, default=4, choices=(0, 2, 4, 8),
                   help="multisampling (default 4; 0 = off)")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("model", help="describe the generic head; draw its feature points",
                       description="Print facts about the generic head, as text or JSON (--json), "
                       "and/or render a labelled feature-point sheet (--overlay).")
    p.add_argument("--json", action="store_true", help="print one JSON object (vertices, triangles, parts, "
                   "feature_points, fapu0, fapu, units)")
    p.add_argument("--overlay", metavar="FILE.png", help="write a PNG with every feature point drawn and "
                   "labelled: front, left profile, mouth and eye close-ups")
    _add_size(p, "900x900")
    p.set_defaults(func=cmd_model)

    p = sub.add_parser("bench", help="measure speed; print a table of medians",
                       description="Benchmark: model load, first frame, shell-to-PNG, steady headless "
                       "frames per second. Prints medians over repeated runs.")
    p.add_argument("--repeat", type=int, default=5, help="repetitions per measurement (default 5)")
    p.add_argument("--frames", type=int, default=120, help="frames per steady-rate run (default 120)")
    _add_size(p, "512x512")
    p.add_argument("--json", action="store_true", help="print the results as JSON instead of a table")
    p.set_defaults(func=cmd_bench)
    return parser


def _check_png_name(path: str, option: str) -> None:
    from .decoder.errors import InputError

    if not path.lower().endswith(".png"):
        raise InputError(f"{path!r}: only PNG output is supported here (use a .png name)", option)


def cmd_render(args) -> int:
    from .decoder.atomic import check_writable
    from .render.image_io import save_png
    from .render.offscreen import OffscreenRenderer, parse_size

    size = parse_size(args.size)
    _check_png_name(args.out, "--out")
    check_writable(args.out)
    renderer = OffscreenRenderer(size, samples=args.samples)
    save_png(args.out, renderer.render(view=args.view))
    return EXIT_OK


def model_summary() -> dict:
    """The ``model --json`` object."""
    from .decoder.head import PART_NAMES, load_generic_head

    head = load_generic_head()
    fapu = head.fapu
    return {
        "vertices": int(head.n_vertices),
        "triangles": int(len(head.triangles)),
        "parts": {p: int(head.part_ranges[p][1] - head.part_ranges[p][0]) for p in PART_NAMES},
        "feature_points": {k: [round(float(c), 6) for c in v] for k, v in head.feature_point_positions().items()},
        "fapu0": {k: round(v, 6) for k, v in fapu.reference().items()},
        "fapu": {k: (v if k == "AU" else round(v, 9)) for k, v in fapu.units().items()},
        "units": head.units,
    }


def cmd_model(args) -> int:
    if args.overlay:
        from .decoder.atomic import check_writable
        from .render.image_io import save_png
        from .render.offscreen import OffscreenRenderer, parse_size
        from .render.overlay import feature_point_sheet

        size = parse_size(args.size)
        _check_png_name(args.overlay, "--overlay")
        check_writable(args.overlay)
        save_png(args.overlay, feature_point_sheet(OffscreenRenderer(size)))
    summary = model_summary()
    if args.json:
        json.dump(summary, sys.stdout)
        sys.stdout.write("\n")
    elif not args.overlay:
        print(f"generic head: {summary['vertices']} vertices, {summary['triangles']} triangles; units: {summary['units']}")
        for name, count in summary["parts"].items():
            print(f"  {name:12s} {count:6d} vertices")
        print("FAPU reference distances (model units): " +
              ", ".join(f"{k}={v:.4f}" for k, v in summary["fapu0"].items()))
        print(f"{len(summary['feature_points'])} feature points; --json prints them, --overlay FILE.png draws them")
    return EXIT_OK


def cmd_bench(args) -> int:
    from .bench import format_table, run_benchmarks
    from .decoder.errors import InputError
    from .render.offscreen import parse_size

    if args.repeat < 1 or args.frames < 1:
        raise InputError("--repeat and --frames must be at least 1", "bench")
    rows = run_benchmarks(size=parse_size(args.size), repeat=args.repeat, frames=args.frames)
    if args.json:
        json.dump(rows, sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        print(format_table(rows))
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    from .decoder.errors import Mpeg4FaceError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except Mpeg4FaceError as exc:
        print(f"mpeg4face: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("mpeg4face: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
