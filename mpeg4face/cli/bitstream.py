"""``encode`` and ``decode``: the binary MPEG-4 FBA bitstream to and from ``.fap``."""
from __future__ import annotations

import sys

from .common import EXIT_OK, load_fap, tell


def add_commands(sub) -> None:
    """Add this group's subcommands to the ``mpeg4face`` parser's subparsers."""
    p = sub.add_parser("encode", help="encode a .fap stream as a binary MPEG-4 FBA bitstream",
                       description="Encode a .fap stream as an MPEG-4 FBA object bitstream (predictive coding, "
                       "adaptive arithmetic coder); prints the bitrate and the largest reconstruction error "
                       "per FAP.")
    p.add_argument("input", metavar="IN.fap")
    p.add_argument("output", metavar="OUT.fba")
    p.add_argument("--max-error", type=float, default=None, metavar="E",
                   help="rate-distortion control (the default): the smallest stream whose decoded feature points "
                   "stay within E %% of the head's height of the source's (default 0.1); fap_quant, the "
                   "reconstructed values, masks and twins are chosen per intra period")
    p.add_argument("--max-intra-period", type=float, default=1.0, metavar="S",
                   help="with --max-error: seconds between intra planes at most (default 1: a receiver joins "
                   "within a second)")
    p.add_argument("--send-interpolated", action="store_true",
                   help="with --max-error: send every FAP the source sets, also those the decoder's interpolation "
                   "rebuilds within the budget (outer lips from inner ones, lip midpoints), for players that do "
                   "not interpolate")
    p.add_argument("--quant", type=int, default=None, metavar="Q",
                   help="instead of --max-error: code every value as close as fap_quant Q (1..31) allows")
    p.add_argument("--intra-every", type=int, metavar="N", help="with --quant: frames between intra planes "
                   "(default: one second of frames); an intra plane also starts at every change of the "
                   "transmitted FAPs")
    p.add_argument("--no-lr-interpolation", action="store_true",
                   help="with --quant: send right-side FAPs even where they equal their left twins for a whole intra period "
                   "(by default they are left to the decoder's left/right interpolation, fap_mask_type 2)")
    p.set_defaults(func=cmd_encode)

    p = sub.add_parser("decode", help="decode a binary MPEG-4 FBA bitstream to a .fap stream",
                       description="Decode an MPEG-4 FBA object bitstream to an ASCII .fap stream. Damage stops "
                       "with an error naming the position, unless --resync: then damaged planes are reported "
                       "and skipped up to the next intra plane.")
    p.add_argument("input", metavar="IN.fba")
    p.add_argument("output", metavar="OUT.fap")
    p.add_argument("--resync", action="store_true", help="skip damaged parts instead of stopping")
    p.set_defaults(func=cmd_decode)


def cmd_encode(args) -> int:
    import numpy as np

    from ..decoder.errors import InputError
    from ..decoder.face import tables
    from ..decoder.stream.bitstream import encode_fba, write_fba

    if args.quant is not None and args.max_error is not None:
        raise InputError("--quant and --max-error are two ways of choosing the quality: give one", "--quant")
    if args.quant is None:
        return _encode_rd(args)
    if not 1 <= args.quant <= 31:
        raise InputError(f"--quant {args.quant} is out of range 1..31", "--quant")
    if args.intra_every is not None and not 1 <= args.intra_every <= 100000:
        raise InputError(f"--intra-every {args.intra_every} is out of range 1..100000", "--intra-every")
    seq, res = _encode(args, lambda seq: encode_fba(seq, quant=args.quant, intra_every=args.intra_every,
                                                    lr_interpolation=not args.no_lr_interpolation))
    write_fba(args.output, res.data)
    _wrote(args, seq, res, str(args.quant))
    rec = res.reconstructed
    err = np.where(seq.masks, np.abs(rec.values.astype(np.int64) - seq.values.astype(np.int64)), 0).max(axis=0)
    sent = seq.masks.any(axis=0)
    lines = [f"  {tables.faps()[k].name} ({k + 1}): {int(err[k])} FAPU" for k in np.flatnonzero(sent) if k >= 2]
    for k, field in ((0, "viseme_blend"), (1, "expression_intensity1")):
        if sent[k]:
            e = np.abs(rec.visemes[:, 2].astype(int) - seq.visemes[:, 2]) if k == 0 else \
                np.abs(rec.expressions[:, 1].astype(int) - seq.expressions[:, 1])
            lines.insert(0, f"  {field} ({k + 1}): {int(e[seq.masks[:, k]].max())}")
    print("mpeg4face: largest reconstruction error per FAP:\n" + "\n".join(lines), file=sys.stderr)
    _warn_clipped(res)
    return EXIT_OK


def _encode(args, encode):
    """The stream of ``args.input`` and ``encode(seq)``'s result; the output checked
    first, and every problem an :class:`InputError` naming its file."""
    from ..decoder.atomic import check_writable
    from ..decoder.errors import InputError

    check_writable(args.output)
    seq = load_fap(args.input)
    if len(seq) == 0:
        raise InputError("the FAP stream has no frames", args.input)
    try:
        return seq, encode(seq)
    except ValueError as exc:          # a frame rate or a frame gap the syntax cannot carry
        raise InputError(f"cannot be encoded: {exc}", args.input) from None


def _wrote(args, seq, res, quant: str) -> None:
    kbps = res.bits / max(seq.duration, 1e-9) / 1000.0
    print(f"mpeg4face: wrote {args.output}: {len(res.data)} bytes, {len(seq)} frames, {seq.duration:.2f} s at "
          f"{seq.fps:g} fps: {kbps:.3f} kbit/s ({res.bits / len(seq):.1f} bits/frame), {res.intra_planes} intra "
          f"planes, fap_quant {quant}", file=sys.stderr)


def _warn_clipped(res) -> None:
    if res.clipped:
        print("mpeg4face: warning: values beyond the codable range were clipped: "
              + ", ".join(f"FAP {k} x{n}" for k, n in sorted(res.clipped.items())), file=sys.stderr)


def _encode_rd(args) -> int:
    import math

    from ..decoder.errors import InputError
    from ..decoder.stream.bitstream import decode_fba, write_fba
    from ..decoder.stream.rate import (
        DEFAULT_MAX_ERROR,
        encode_rd,
        head_height,
        stream_error,
    )

    e = DEFAULT_MAX_ERROR if args.max_error is None else args.max_error
    if not (math.isfinite(e) and 0.001 <= e <= 100):
        raise InputError(f"--max-error {e:g} is out of range 0.001..100 (% of the head's height)", "--max-error")
    if args.no_lr_interpolation:
        raise InputError("--no-lr-interpolation goes with --quant (--max-error chooses the twins itself)",
                         "--no-lr-interpolation")
    if args.intra_every is not None:
        raise InputError("--intra-every goes with --quant; with --max-error, say --max-intra-period (seconds)",
                         "--intra-every")
    period = args.max_intra_period
    if not (math.isfinite(period) and 0.04 <= period <= 3600):
        raise InputError(f"--max-intra-period {period:g} is out of range 0.04..3600 s", "--max-intra-period")
    seq, res = _encode(args, lambda seq: encode_rd(seq, e, max_intra_period=max(1, round(period * seq.fps)),
                                                   interpolation=not args.send_interpolated))
    decoded, _ = decode_fba(res.data, args.output)
    err = stream_error(seq, decoded)
    write_fba(args.output, res.data)
    # 1 % of the head's height in mm is its height in decimetres (model units)
    mm = head_height()
    _wrote(args, seq, res, f"{min(res.quants)}..{max(res.quants)}")
    print(f"mpeg4face: feature-point error on the generic head: worst {err.max():.4f} % of the head's height "
          f"({err.max() * mm:.3f} mm), mean {err.mean():.4f} % ({err.mean() * mm:.3f} mm); budget {e:g} %",
          file=sys.stderr)
    if e < res.error_floor:
        print(f"mpeg4face: warning: the budget is below what the syntax can reach for this stream: half the "
              f"finest quantiser step of its FAPs is {res.error_floor:.4f} % of the head's height", file=sys.stderr)
    _warn_clipped(res)
    return EXIT_OK


def cmd_decode(args) -> int:
    from ..decoder.atomic import check_writable
    from ..decoder.stream.bitstream import read_fba
    from ..decoder.stream.fap_file import write_fap

    check_writable(args.output)
    seq, report = read_fba(args.input, resync=args.resync)
    for d in report.damaged:
        tell(f"mpeg4face: warning: damaged: {d}")
    if report.damage_count > len(report.damaged):
        tell(f"mpeg4face: warning: ... and {report.damage_count - len(report.damaged):,} more damaged parts")
    write_fap(args.output, seq)
    print(f"mpeg4face: wrote {args.output}: {len(seq)} frames at {seq.fps:g} fps ({report.planes} planes, "
          f"{report.intra_planes} intra" + (f", {report.damage_count:,} damaged parts skipped" if report.damage_count else "")
          + ")", file=sys.stderr)
    return EXIT_OK
