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

    p = sub.add_parser("render", help="render the head (neutral or a FAP frame) to PNG (headless, EGL)",
                       description="Render the head headless (EGL) and write PNGs atomically: the neutral "
                       "face, one frame of a .fap stream (--fap F --frame N), or every frame "
                       "(--fap F --all-frames --out-dir DIR, numbered frame_00000.png ...).")
    p.add_argument("--out", metavar="FILE.png", help="output PNG file (one frame)")
    p.add_argument("--fap", metavar="FILE.fap", help="FAP stream to animate the head with")
    p.add_argument("--frame", type=int, default=0, metavar="N",
                   help="frame of the FAP stream to render (0 = the first frame of the file; default 0)")
    p.add_argument("--all-frames", action="store_true", help="render every frame of --fap into --out-dir")
    p.add_argument("--out-dir", metavar="DIR", help="folder for --all-frames (created if missing)")
    _add_size(p, "512x512")
    p.add_argument("--view", default="front", choices=VIEW_NAMES,
                   help="camera preset: front, left (the face's own left side), right, three-quarter (default front)")
    p.add_argument("--samples", type=int, default=4, choices=(0, 2, 4, 8),
                   help="multisampling (default 4; 0 = off)")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("export", help="write the (deformed) head as OBJ, and its feature points as JSON",
                       description="Write the head mesh, neutral or deformed by one FAP frame, as a Wavefront "
                       "OBJ with one group per part (skin, eye_l, eye_r, teeth_upper, teeth_lower, tongue), "
                       "and optionally the feature points after deformation and the FAPUs as JSON.")
    p.add_argument("--fap", metavar="FILE.fap", help="FAP stream to deform the head with")
    p.add_argument("--frame", type=int, default=0, metavar="N", help="frame of --fap (0 = the first; default 0)")
    p.add_argument("--out", required=True, metavar="MESH.obj", help="output OBJ file")
    p.add_argument("--fp-json", metavar="FP.json", help='also write {"feature_points": {...}, "fapu": {...}}')
    p.set_defaults(func=cmd_export)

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


def _load_fap(path: str):
    from .decoder.fap_file import read_fap

    seq = read_fap(path)
    for w in seq.warnings:
        print(f"mpeg4face: warning: {path}: {w}", file=sys.stderr)
    if seq.masks[:, :2].any():
        print(f"mpeg4face: warning: {path}: visemes and expressions (FAPs 1 and 2) are not applied yet",
              file=sys.stderr)
    return seq


def _frame_values(seq, frame: int, source: str):
    from .decoder.errors import InputError

    if len(seq) == 0:
        raise InputError("the FAP stream has no frames", source)
    if not 0 <= frame < len(seq):
        raise InputError(f"frame {frame} is out of range: the stream has frames 0..{len(seq) - 1}", "--frame")
    return seq.held_values()[0][frame]


def cmd_render(args) -> int:
    import os

    from .decoder.atomic import check_writable
    from .decoder.errors import InputError, OutputError
    from .render.image_io import save_png
    from .render.offscreen import OffscreenRenderer, parse_size
    from .render.scene import EyeState

    size = parse_size(args.size)
    if args.all_frames:
        if not args.fap:
            raise InputError("--all-frames needs --fap", "render")
        if not args.out_dir or args.out:
            raise InputError("--all-frames writes into --out-dir (and takes no --out)", "render")
        parent = os.path.dirname(os.path.abspath(args.out_dir))
        if not os.path.isdir(parent):
            raise OutputError(f"{args.out_dir}: folder {parent} does not exist")
        if os.path.exists(args.out_dir) and not os.path.isdir(args.out_dir):
            raise OutputError(f"{args.out_dir}: exists and is not a folder")
    else:
        if not args.out:
            raise InputError("give --out FILE.png (or --all-frames --out-dir DIR)", "render")
        if args.out_dir:
            raise InputError("--out-dir goes with --all-frames", "render")
        _check_png_name(args.out, "--out")
        check_writable(args.out)
    rig = None
    if args.fap:
        from .decoder.animation import generic_rig

        seq = _load_fap(args.fap)
        if args.all_frames:
            if len(seq) == 0:
                raise InputError("the FAP stream has no frames", args.fap)
            values = seq.held_values()[0]
        else:
            values = _frame_values(seq, args.frame, args.fap)[None]
        rig = generic_rig()
    renderer = OffscreenRenderer(size, samples=args.samples)
    camera = renderer.camera(args.view)
    if rig is None:
        save_png(args.out, renderer.render(camera=camera))
        return EXIT_OK
    if args.all_frames:
        os.makedirs(args.out_dir, exist_ok=True)
    for i, v in enumerate(values):
        pose = rig.pose(v)
        img = renderer.render(positions=pose.positions, camera=camera, eyes=EyeState(*pose.pupil_scale))
        save_png(os.path.join(args.out_dir, f"frame_{i:05d}.png") if args.all_frames else args.out, img)
    if args.all_frames:
        print(f"mpeg4face: wrote {len(values)} frames to {args.out_dir}", file=sys.stderr)
    return EXIT_OK


def cmd_export(args) -> int:
    from .decoder.atomic import atomic_output, check_writable
    from .decoder.errors import InputError
    from .decoder.head import PART_NAMES, load_generic_head
    from .decoder.obj import write_obj

    if not args.out.lower().endswith(".obj"):
        raise InputError(f"{args.out!r}: the mesh is written as OBJ (use a .obj name)", "--out")
    check_writable(args.out)
    if args.fp_json:
        check_writable(args.fp_json)
    head = load_generic_head()
    positions = head.positions
    note = "mpeg4face generic head (CC0 MakeHuman), neutral"
    if args.fap:
        from .decoder.animation import generic_rig

        seq = _load_fap(args.fap)
        positions = generic_rig().pose(_frame_values(seq, args.frame, args.fap)).positions
        note = f"mpeg4face generic head, frame {args.frame} of {args.fap}"
    note += "\nunits: " + head.units + "; axes: +y up, +z out of the face, +x the face's left"
    write_obj(args.out, positions, head.triangles, {p: head.part_ranges[p] for p in PART_NAMES}, note)
    if args.fp_json:
        fp = head.feature_points.as_dict(positions)
        doc = {"feature_points": {k: [round(float(c), 6) for c in v] for k, v in fp.items()},
               "fapu": {k: (v if k == "AU" else round(v, 9)) for k, v in head.fapu.units().items()}}
        with atomic_output(args.fp_json, "w") as fh:
            json.dump(doc, fh, indent=1)
            fh.write("\n")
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
