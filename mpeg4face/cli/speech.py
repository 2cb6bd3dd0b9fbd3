"""``say``: speak text with eSpeak NG into a lip-synchronised FAP stream and a WAV."""
from __future__ import annotations

import sys

from .common import EXIT_OK, check_output


def add_commands(sub) -> None:
    """Add this group's subcommands to the ``mpeg4face`` parser's subparsers."""
    p = sub.add_parser("say", help="speak text: a FAP stream of visemes (and a WAV) from eSpeak NG",
                       description="Speak TEXT with eSpeak NG and write the lip-synchronised FAP stream (FAP 1 "
                       "visemes with coarticulation; FAP 2 when --expression is given) and the speech audio. "
                       "Then: mpeg4face play --fap OUT.fap --audio OUT.wav")
    p.add_argument("text", metavar="TEXT", help='what to say ("-" reads it from standard input)')
    p.add_argument("--out", required=True, metavar="OUT.fap", help="FAP stream to write")
    p.add_argument("--wav", metavar="OUT.wav", help="also write the speech as a WAV file")
    p.add_argument("--voice", default="en", metavar="V", help="eSpeak NG voice (default en; espeak-ng --voices)")
    p.add_argument("--rate", type=int, default=160, metavar="WPM", help="speaking rate, words per minute "
                   "(80..450, default 160)")
    p.add_argument("--fps", type=float, default=25.0, help="frame rate of the FAP stream (default 25)")
    p.add_argument("--expression", metavar="NAME:I[,NAME:I]", help="expression(s) to wear while speaking, "
                   "intensity 0..63, e.g. joy:40 or joy:40,surprise:20")
    p.add_argument("--visemes-only", action="store_true", help="send FAP 1 alone, without the low-level mouth "
                   "FAPs (a tenth of the bitrate; mouth shapes limited to two visemes a frame)")
    p.set_defaults(func=cmd_say)


def _parse_expressions(text: str | None) -> list[tuple[int, int]]:
    from ..decoder.errors import InputError
    from ..decoder.face import tables

    if not text:
        return []
    out = []
    for part in text.split(","):
        name, _, level = part.strip().partition(":")
        try:
            number = tables.expression(name.strip()).number
        except KeyError:
            names = ", ".join(e.name for e in tables.expressions())
            raise InputError(f"unknown expression {name.strip()!r} (choose from {names})", "--expression") from None
        try:
            intensity = int(level) if level.strip() else 63
        except ValueError:
            raise InputError(f"intensity {level!r} is not an integer 0..63", "--expression") from None
        if not 0 <= intensity <= 63:
            raise InputError(f"intensity {intensity} is out of range 0..63", "--expression")
        out.append((number, intensity))
    if len(out) > 2:
        raise InputError("at most two expressions (FAP 2 blends two)", "--expression")
    return out


def cmd_say(args) -> int:
    import time

    from ..audio import write_wav
    from ..decoder.atomic import OutputSet
    from ..decoder.errors import InputError
    from ..decoder.stream.fap_file import format_fap
    from ..encoder.espeak import MAX_TEXT, synthesize
    from ..encoder.lipsync import lipsync_sequence

    # standard input may be endless (a pipe from /dev/zero): read one character past the limit
    try:
        text = sys.stdin.read(MAX_TEXT + 1) if args.text == "-" else args.text
        text.encode("utf-8")
    except UnicodeError:
        raise InputError("the text is not valid UTF-8", "say") from None
    check_output(args.out, ".fap", "the FAP stream", "--out")
    if args.wav:
        check_output(args.wav, ".wav", "the audio", "--wav")
    if not (1.0 <= args.fps <= 120.0):
        raise InputError(f"frame rate {args.fps:g} is out of range 1..120", "--fps")
    expressions = _parse_expressions(args.expression)
    speech = synthesize(text, voice=args.voice, rate=args.rate)
    started = time.perf_counter()
    seq, report = lipsync_sequence(speech.phonemes, speech.duration, args.fps, expressions,
                                   low_level=not args.visemes_only)
    # both outputs are written beside their names and put in place together: a WAV that
    # cannot be written (a full disk) leaves no FAP stream either
    with OutputSet() as out:
        with out.open(args.out, "w") as fh:            # (an error names the output, not its stand-in)
            fh.write(format_fap(seq))
        if args.wav:
            write_wav(out.path(args.wav), speech.samples, speech.rate)
    ours = time.perf_counter() - started
    if report["unknown_phonemes"]:
        print(f"mpeg4face: warning: phonemes not in the viseme table (mapped to the nearest): "
              f"{' '.join(report['unknown_phonemes'])}", file=sys.stderr)
    print(f"mpeg4face: wrote {args.out}: {report['frames']} frames at {args.fps:g} fps ({speech.duration:.2f} s, "
          f"{len(speech.phonemes)} phonemes, {report['closures']} lip closures)"
          + (f" and {args.wav}" if args.wav else "")
          + f"; eSpeak {speech.seconds['espeak']:.2f} s, lip sync {ours * 1000:.0f} ms", file=sys.stderr)
    return EXIT_OK
