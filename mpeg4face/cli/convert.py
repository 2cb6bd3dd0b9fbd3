"""``convert``: FAP streams from other tools' formats (Apple ARKit blendshapes, as Live
Link Face records them)."""
from __future__ import annotations

from .common import EXIT_OK, check_output, tell


def add_commands(sub) -> None:
    p = sub.add_parser("convert", help="convert a face-capture recording (ARKit blendshapes, Live Link Face CSV) "
                       "to a .fap stream",
                       description="Convert a recording of Apple ARKit's 52 blendshape coefficients, with the head "
                       "and eye rotations, as Epic's Live Link Face app writes it (CSV), into an MPEG-4 .fap stream. "
                       "Each blendshape becomes FAPs through the table derived from the ICT Face Model "
                       "(docs/arkit.md).")
    p.add_argument("--from", dest="source_format", choices=("arkit",), required=True,
                   help="the input's format: arkit (Live Link Face CSV)")
    p.add_argument("input", metavar="RECORDING.csv")
    p.add_argument("--out", required=True, metavar="FACE.fap", help="the .fap stream to write")
    p.add_argument("--fps", type=float, default=60.0, help="frames a second of the timecodes' frame field, and of "
                   "the stream written (default 60, Live Link Face's rate)")
    p.add_argument("--rotation-units", choices=("radians", "degrees"), default="radians",
                   help="units of the head and eye rotation columns (default radians)")
    p.set_defaults(func=cmd_convert)


def cmd_convert(args) -> int:
    from ..decoder.stream.fap_file import write_fap
    from ..encoder.arkit import read_arkit_csv

    check_output(args.out, ".fap", "a FAP stream", "--out")
    seq = read_arkit_csv(args.input, args.fps, args.rotation_units)
    for w in seq.warnings:
        tell(f"mpeg4face: warning: {args.input}: {w}")
    write_fap(args.out, seq)
    tell(f"mpeg4face: wrote {args.out}: {len(seq)} frames at {seq.fps:g} fps, {int(seq.masks[0].sum())} FAPs a frame, "
         f"from {args.input}")
    return EXIT_OK
