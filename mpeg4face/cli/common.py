"""What the commands share: the exit statuses, the common options (``--fdp``,
``--size``, the stream options) and loading the head and the FAP stream they name."""
from __future__ import annotations

import argparse
import os
import sys


def tell(text: str) -> None:
    """One line on stderr, control characters escaped (file names and messages may come
    from a hostile input)."""
    from ..decoder.errors import printable

    print(printable(text, 2000), file=sys.stderr)


EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_USAGE = 2

VIEW_NAMES = ("front", "left", "right", "three-quarter")

#: id(stream) -> (stream, options, values): each stream is resolved once per process
_RESOLVED: dict[int, tuple] = {}


def add_fdp(p: argparse.ArgumentParser) -> None:
    p.add_argument("--fdp", metavar="FILE", help="facial definition parameters (FDP node .wrl/.txt, "
                   "feature-point text, or .json) that personalise the head first")
    p.add_argument("--no-prior", dest="prior", action="store_false",
                   help="with --fdp: personalise without the statistical shape prior (the missing feature points "
                   "interpolated cylindrically, then the DFFD alone; docs/personalisation.md)")


def add_look(p: argparse.ArgumentParser) -> None:
    from ..decoder.face.proxies import DEFAULT_HAIR, HAIR

    p.add_argument("--hair", metavar="NAME", choices=(*HAIR, "none"),
                   help=f"hair cut: {', '.join(HAIR)} or none (default {DEFAULT_HAIR}, or the FDP's \"look\")")
    p.add_argument("--hair-color", metavar="#RRGGBB", help="hair colour, sRGB (default a dark brown, or the FDP's); "
                   "the brows take it a little darker")
    p.add_argument("--bald", action="store_true", help="no hair, eyebrow or eyelash meshes (the painted brows only)")


def look_for(args, head=None):
    """The look (hair, brows, lashes) this command draws: the FDP's (JSON "look", which
    the personalised ``head`` wears), overridden by ``--hair``, ``--hair-color``,
    ``--bald``."""
    from ..decoder.errors import InputError
    from ..decoder.face.proxies import BARE, look_from_spec

    if getattr(args, "bald", False):
        return BARE
    spec = {}
    if getattr(args, "hair", None):
        spec["hair"] = args.hair
    if getattr(args, "hair_color", None):
        spec["hair_color"] = args.hair_color
    try:
        return look_from_spec(spec, getattr(head, "look", None))      # the FDP's look, else the default
    except ValueError as exc:
        raise InputError(str(exc), "--hair-color") from None


def check_look(args) -> None:
    """``--hair``, ``--hair-color`` checked before any work (:func:`look_for` without the
    FDP's look)."""
    look_for(args)


def check_output_name(path: str, option: str, why: str) -> None:
    """An :class:`InputError` unless ``path`` is a name that can be written into another
    file (as an OBJ's ``mtllib``, an MTL's ``map_Kd``, an FDP's ``url``): no control
    characters (a line break would start a line of its own)."""
    from ..decoder.errors import InputError

    name = os.path.basename(path)
    if any(ord(c) < 0x20 or ord(c) == 0x7f for c in name):
        raise InputError(f"{path!r}: {why}, and the name has a control character (a line break would start a "
                         "line of its own there): choose another name", option)


def check_utf8_name(path: str, option: str, why: str) -> None:
    """An :class:`InputError` unless ``path``'s name is valid UTF-8 (``why``: where it
    is written)."""
    from ..decoder.errors import InputError

    check_output_name(path, option, why)
    try:
        os.path.basename(path).encode("utf-8")
    except UnicodeEncodeError:
        raise InputError(f"{path!r}: {why} (UTF-8 text), and the name is not valid UTF-8: choose another name",
                         option) from None


def name_bytes(text: str) -> bytes:
    """``text`` as UTF-8, the bytes of file names that are not valid UTF-8 kept as they
    are (so that an OBJ's ``mtllib`` and an MTL's ``map_Kd`` name the very files)."""
    return text.encode("utf-8", "surrogateescape")


def head_and_rig(args, need_rig: bool = True):
    """The head for this command: the generic one, or personalised by ``--fdp``; and its
    FAP rig when ``need_rig``."""
    from ..decoder.face.head import load_generic_head
    from ..decoder.face.rig import FaceRig, generic_rig

    head = load_generic_head()
    if not getattr(args, "fdp", None):
        return head, (generic_rig() if need_rig else None)
    from ..decoder.fdp.definition import read_fdp
    from ..decoder.personalise.pipeline import personalise

    fdp = read_fdp(args.fdp)
    for w in fdp.warnings:
        tell(f"mpeg4face: warning: {args.fdp}: {w}")
    if fdp.fit is not None:
        tell(f"mpeg4face: {args.fdp}: FAPs the stream does not send are derived by its Face Interpolation "
             f"Table ({len(fdp.fit.rules)} rules for {len(fdp.fit.targets)} FAPs), not the built-in rules")
    if fdp.is_substitute:
        from ..decoder.personalise.substitute import substitute_model

        own, rig = substitute_model(fdp, head)
        tell(f"mpeg4face: {args.fdp}: a substitute model ({own.n_vertices:,} vertices, "
             f"{len(fdp.face_tables)} Face Animation Tables) animated by its own tables")
        from ..decoder.face.proxies import Look

        if not Look.fits(own):
            tell(f"mpeg4face: {args.fdp}: its mesh is not the generic head's, so it wears no hair, brow or lash "
                 "meshes (they are bound to the generic head's vertices)")
        return own, (rig if need_rig else None)
    result = personalise(head, fdp, prior=getattr(args, "prior", True))
    if result.interpolated:
        how = "taken from the fitted shape prior" if result.prior is not None else "interpolated"
        print(f"mpeg4face: {args.fdp}: {len(result.interpolated)} feature points were missing and {how}",
              file=sys.stderr)
    for note in result.notes:
        tell(f"mpeg4face: {args.fdp}: {note}")
    rig = None
    if need_rig:
        rig = FaceRig(result.head, template=generic_rig(), source=args.fdp)
        rig.interpolation = fdp.fit
    return result.head, rig


def add_stream_options(p: argparse.ArgumentParser, idle: bool | None = False) -> None:
    p.add_argument("--no-interpolation", action="store_true",
                   help="do not derive the FAPs a partial stream never sets (left/right symmetry, inner/outer "
                   "lips, lip midpoints, jaw and lower lip) from those it sets")
    if idle is True:
        p.add_argument("--no-idle", dest="idle", action="store_false",
                       help="no idle life (by default the player adds natural blinks and small gaze shifts when "
                       "the stream does not drive the eyelids or the eyeballs)")
    elif idle is False:
        p.add_argument("--idle", action="store_true",
                       help="add idle life: natural blinks and small gaze shifts when the stream does not drive "
                       "the eyelids or the eyeballs")


def add_size(p: argparse.ArgumentParser, default: str) -> None:
    p.add_argument("--size", default=default, metavar="WxH",
                   help=f"image size in pixels (default {default})")


def check_png_name(path: str, option: str) -> None:
    from ..decoder.errors import InputError

    if not path.lower().endswith(".png"):
        raise InputError(f"{path!r}: only PNG output is supported here (use a .png name)", option)


def check_output(path: str, suffix: str, what: str, option: str) -> None:
    """An output file's name ends with ``suffix`` and it can be written (checked before
    any long work): "``path``: ``what`` is written as ``suffix``" otherwise."""
    from ..decoder.atomic import check_writable
    from ..decoder.errors import InputError

    if not path.lower().endswith(suffix):
        raise InputError(f"{path!r}: {what} is written as {suffix}", option)
    check_writable(path)


def load_fap(path: str):
    """A FAP stream from an ASCII .fap file or a binary FBA stream (recognised by its
    fba_object_start_code)."""
    from ..decoder.stream.bitstream import read_stream

    seq = read_stream(path)
    for w in seq.warnings:
        tell(f"mpeg4face: warning: {path}: {w}")
    return seq


def stream_values(seq, args, rig=None):
    """The stream's frames as ``rig.pose`` takes them: low-level FAP values (held,
    visemes/expressions applied, interpolated unless --no-interpolation), with a
    substitute model's own viseme / expression weights after them; computed once per
    stream."""
    from ..decoder.stream.high_level import resolve_for_rig

    tabled = tuple(getattr(rig, "high_channels", ()))
    options = (not getattr(args, "no_interpolation", False), bool(getattr(args, "idle", False)), tabled,
               id(getattr(rig, "interpolation", None)))
    hit = _RESOLVED.get(id(seq))
    if hit is not None and hit[0] is seq and hit[1] == options:
        return hit[2]
    values = resolve_for_rig(seq, rig, interpolate=options[0])
    if options[1]:
        import numpy as np

        from ..decoder.face.idle import apply_idle

        low, _ = apply_idle(values[:, :68], seq.fps)
        values = np.hstack([low, values[:, 68:]]).astype("float32")
    _RESOLVED[id(seq)] = (seq, options, values)
    return values


def check_frame(seq, frame: int, source: str) -> None:
    """A clear error unless ``frame`` is a frame of ``seq``."""
    from ..decoder.errors import InputError

    if len(seq) == 0:
        raise InputError("the FAP stream has no frames", source)
    if not 0 <= frame < len(seq):
        raise InputError(f"frame {frame} is out of range: the stream has frames 0..{len(seq) - 1}", "--frame")


def frame_values(seq, frame: int, source: str, args=None, rig=None):
    check_frame(seq, frame, source)
    return stream_values(seq, args, rig)[frame]
