"""ARKit blendshape streams in: Live Link Face CSV recordings to FAP streams.

Apple ARKit describes a face by 52 blendshape coefficients (0..1, names in
:data:`~..decoder.face.tables.ARKIT_NAMES`); face-capture apps record them, with the head
and eye rotations.  Each coefficient becomes FAPs through the table derived from the ICT
Face Model (:func:`~..decoder.face.tables.arkit_faps`, ``docs/arkit.md``): a frame's FAP
values are ``sum_j c_j * A[j]``.

The Live Link Face CSV layout (Epic's iPhone app), one header line then one line a frame::

    Timecode,BlendShapeCount,EyeBlinkLeft,...,TongueOut,HeadYaw,HeadPitch,HeadRoll,
        LeftEyeYaw,LeftEyePitch,LeftEyeRoll,RightEyeYaw,RightEyePitch,RightEyeRoll
    19:33:34:07.396,61,0.0521,...

* ``Timecode`` is ``HH:MM:SS:FF.fff`` (frame ``FF`` and its fraction at ``fps``, the app
  records at 60) or a plain frame number; it must increase.
* The blendshape columns are named as ARKit names them with a capital first letter
  (``EyeBlinkLeft``); all 52 must be there, in any order.  Values are clipped to 0..1.
* The rotations are radians (or degrees, ``rotation_units``), the head's and each eye's,
  as MPEG-4 turns them: yaw positive to the face's left, pitch positive down, roll
  positive to the face's right (``head_yaw`` / ``head_pitch`` / ``head_roll`` and
  ``yaw_l_eyeball`` ... in AU).  Missing rotation columns mean no rotation.

Every problem is an :class:`InputError` naming the file, the line and the column.
"""
from __future__ import annotations

import math
import re

import numpy as np

from ..decoder.errors import InputError
from ..decoder.face import tables
from ..decoder.limits import MAX_FAP_FILE_BYTES, MAX_LINE_CHARS, MAX_STREAM_FRAMES
from ..decoder.reading import read_input_file
from ..decoder.stream.fap_file import FapSequence

__all__ = ["ROTATIONS", "arkit_to_faps", "parse_arkit_csv", "read_arkit_csv"]

#: rotation columns -> FAP number
ROTATIONS = {"HeadYaw": 49, "HeadPitch": 48, "HeadRoll": 50, "LeftEyeYaw": 23, "LeftEyePitch": 25,
             "RightEyeYaw": 24, "RightEyePitch": 26}
_TIMECODE = re.compile(r"^(\d{1,3}):(\d{2}):(\d{2})[:;](\d{1,3})(?:\.(\d+))?$")


def _column(name: str) -> str:
    return name[:1].upper() + name[1:]


def arkit_to_faps(coefficients: np.ndarray) -> np.ndarray:
    """``(F, 52)`` ARKit coefficients -> ``(F, 68)`` FAP values (FAP units)."""
    return np.asarray(coefficients, float) @ tables.arkit_faps()


def _time(text: str, fps: float, source: str, line: int) -> float:
    m = _TIMECODE.match(text)
    if m:
        h, mi, s, f, frac = m.groups()
        if int(mi) > 59 or int(s) > 59:
            raise InputError(f"timecode {text!r} has minutes or seconds beyond 59", source, line)
        frame = int(f) + (float("0." + frac) if frac else 0.0)
        return (int(h) * 60 + int(mi)) * 60 + int(s) + frame / fps
    try:
        k = float(text)
    except ValueError:
        raise InputError(f"timecode {text[:40]!r} is neither HH:MM:SS:FF.fff nor a frame number", source, line) \
            from None
    if not math.isfinite(k) or abs(k) > 1e9:
        raise InputError(f"frame number {text[:40]!r} is out of range", source, line)
    return k / fps


def parse_arkit_csv(text: str, source: str = "<csv>", fps: float = 60.0,
                    rotation_units: str = "radians") -> FapSequence:
    """A Live Link Face CSV recording as a FAP stream at ``fps`` (see the module docstring)."""
    if not (math.isfinite(fps) and 1 <= fps <= 1000):
        raise InputError(f"--fps {fps:g}: give 1 .. 1000 frames a second", source)
    if rotation_units not in ("radians", "degrees"):
        raise InputError(f"rotation units {rotation_units!r}: radians or degrees", source)
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        raise InputError("empty: a Live Link Face CSV starts with its header line", source, 1)
    for k, ln in enumerate(lines, 1):
        if len(ln) > MAX_LINE_CHARS:
            raise InputError(f"a line of {len(ln):,} characters (at most {MAX_LINE_CHARS:,})", source, k)
    header = [h.strip() for h in lines[0].lstrip("\ufeff").split(",")]
    if len(set(header)) != len(header):
        raise InputError("the header names a column twice", source, 1)
    col = {h: k for k, h in enumerate(header)}
    if "Timecode" not in col:
        raise InputError("the header has no Timecode column", source, 1)
    missing = [n for n in tables.ARKIT_NAMES if _column(n) not in col]
    if missing:
        raise InputError(f"the header lacks {len(missing)} of the 52 blendshape columns, e.g. {_column(missing[0])}",
                         source, 1)
    shape_cols = [col[_column(n)] for n in tables.ARKIT_NAMES]
    rot_cols = {fap: col[name] for name, fap in ROTATIONS.items() if name in col}
    rows = [(k, ln) for k, ln in enumerate(lines[1:], 2) if ln.strip()]
    if not rows:
        raise InputError("no frames after the header", source, 2)
    if len(rows) > MAX_STREAM_FRAMES:
        raise InputError(f"{len(rows):,} frames (at most {MAX_STREAM_FRAMES:,})", source)
    times = np.zeros(len(rows))
    coeffs = np.zeros((len(rows), len(tables.ARKIT_NAMES)))
    rots = np.zeros((len(rows), tables.FAP_COUNT))
    scale = 1.0 if rotation_units == "radians" else math.pi / 180.0
    clipped = 0
    for i, (k, ln) in enumerate(rows):
        cells = [c.strip() for c in ln.split(",")]
        if len(cells) != len(header):
            raise InputError(f"{len(cells)} columns; the header has {len(header)}", source, k)
        times[i] = _time(cells[col["Timecode"]], fps, source, k)
        if i and times[i] <= times[i - 1]:
            raise InputError(f"timecode {cells[col['Timecode']]!r} does not come after the frame before", source, k)
        try:                                    # the row's numbers in one conversion ...
            row = np.array([cells[c] for c in shape_cols], dtype=np.float64)
        except ValueError:                      # ... or cell by cell, to blame the one that is not
            row = np.empty(len(shape_cols))
            for j, c in enumerate(shape_cols):
                try:
                    row[j] = float(cells[c])
                except ValueError:
                    raise InputError(f"column {header[c]}: {cells[c][:40]!r} is not a number", source, k) from None
        if not np.all(np.isfinite(row)):
            bad = shape_cols[int(np.flatnonzero(~np.isfinite(row))[0])]
            raise InputError(f"column {header[bad]}: {cells[bad][:40]!r} is not finite", source, k)
        clipped += int(np.count_nonzero((row < 0) | (row > 1)))
        coeffs[i] = np.clip(row, 0.0, 1.0)
        for fap, c in rot_cols.items():
            try:
                v = float(cells[c]) * scale
            except ValueError:
                raise InputError(f"column {header[c]}: {cells[c][:40]!r} is not a number", source, k) from None
            if not math.isfinite(v) or abs(v) > math.pi:
                raise InputError(f"column {header[c]}: {cells[c][:40]!r} is not an angle within +-180 degrees",
                                 source, k)
            rots[i, fap - 1] = v / tables.AU
    values = arkit_to_faps(coeffs) + rots
    frames = np.round((times - times[0]) * fps).astype(np.int64)
    if np.any(np.diff(frames) <= 0):
        k = rows[int(np.flatnonzero(np.diff(frames) <= 0)[0]) + 1][0]
        raise InputError(f"two frames fall on one frame of {fps:g} fps (timecodes closer than a frame)", source, k)
    seq = FapSequence.empty(fps, "arkit", len(rows))
    seq.frame_numbers = frames
    used = np.any(np.abs(values) >= 0.5, axis=0)
    for fap in rot_cols:
        used[fap - 1] = True
    used[:2] = False
    seq.masks[:] = used
    seq.values[:] = np.round(np.where(used, values, 0)).astype(np.int32)
    if clipped:
        seq.warnings.append(f"{clipped} blendshape values outside 0..1 were clipped")
    return seq


def read_arkit_csv(path: str, fps: float = 60.0, rotation_units: str = "radians") -> FapSequence:
    data = read_input_file(path, "ARKit CSV recording", MAX_FAP_FILE_BYTES)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"not UTF-8 text (byte {exc.start})", path) from None
    return parse_arkit_csv(text, path, fps, rotation_units)
