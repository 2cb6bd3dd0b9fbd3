"""ASCII ``.fap`` files: reading (with the quirks real files have) and writing.

Grammar (the de-facto exchange format of MPEG-4 face players)::

    { '#' comment }
    VERSION NAME FRAME_RATE NUM_FRAMES          e.g. "2.1 joy 25 108"
    { mask_line value_line }                    one pair per frame
    mask_line  := 68 integers 0/1 (entry k is FAP k)
    value_line := FRAME_NUMBER {values of the masked FAPs, increasing FAP order}

FAP 1 (viseme) takes 4 values ``select1 select2 blend def``; FAP 2 (expression) takes 6
``select1 intensity1 select2 intensity2 init_face def``; FAPs 3..68 one value each, in
FAP units.  Values are kept as integers (decimals are rounded); scaling by the FAPUs
happens at animation time.

Quirks that are accepted (each noted in :attr:`FapSequence.warnings`): CRLF line ends,
tabs, trailing blanks; comment lines anywhere; masks with more than 68 entries (Greta
writes 69) - the first 68 count; FAP 1 or 2 written as a single value (Greta); decimals;
fewer or more frames than the header says; frame numbers that skip.  Anything else
malformed raises :class:`InputError` naming the file and line.

Semantics chosen where the format is silent: frame index ``i`` is the ``i``-th frame in
the file ("frame 0 is the first frame of the file"); its time is ``frame_number / fps``.
A FAP whose mask bit is 0 keeps the value it last received (0, the neutral face, before
any), as in an MPEG-4 FAP stream.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

from ..atomic import atomic_output
from ..errors import InputError
from ..face.tables import FAP_COUNT
from ..limits import MAX_FAP_FILE_BYTES, MAX_FRAME_NUMBER, MAX_LINE_CHARS, MAX_STREAM_FRAMES
from ..reading import read_input_file

__all__ = ["FapSequence", "read_fap", "parse_fap", "parse_fap_bytes", "write_fap", "VISEME_FIELDS",
           "EXPRESSION_FIELDS"]

VISEME_FIELDS = 4
EXPRESSION_FIELDS = 6
MAX_ABS_VALUE = 2**31 - 1
MAX_FPS = 1000.0
MIN_FPS = 0.01             # a frame every 100 s


@dataclass
class FapSequence:
    """A FAP stream: per frame, a mask and the values of FAPs 1..68.

    Arrays have one row per frame, in file order:

    * ``masks``  (F, 68) bool: which FAPs the frame sets (column k-1 is FAP k);
    * ``values`` (F, 68) int32: FAP units for FAPs 3..68 (0 where not set); columns 0
      and 1 hold the viseme blend and expression intensity 1 for convenience;
    * ``visemes`` (F, 4) int16: viseme_select1, viseme_select2, viseme_blend, viseme_def;
    * ``expressions`` (F, 6) int16: select1, intensity1, select2, intensity2, init_face,
      expression_def;
    * ``frame_numbers`` (F,) int64.
    """

    version: str
    name: str
    fps: float
    masks: np.ndarray
    values: np.ndarray
    visemes: np.ndarray
    expressions: np.ndarray
    frame_numbers: np.ndarray
    source: str = "<memory>"
    warnings: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.frame_numbers)

    @property
    def duration(self) -> float:
        """Seconds from the first frame to the end of the last one."""
        if not len(self):
            return 0.0
        return float(self.frame_numbers[-1] - self.frame_numbers[0] + 1) / self.fps

    def time_of(self, index: int) -> float:
        return float(self.frame_numbers[index]) / self.fps

    def held_values(self) -> tuple[np.ndarray, np.ndarray]:
        """Per frame, the value of every FAP after holding unsent FAPs at their last
        value, and whether each FAP has been set yet: ``(values, set_mask)``."""
        masks = self.masks
        idx = np.where(masks, np.arange(len(self))[:, None], -1)
        last = np.maximum.accumulate(idx, axis=0)
        have = last >= 0
        held = np.where(have, self.values[np.clip(last, 0, None), np.arange(FAP_COUNT)], 0)
        return held.astype(np.int32), have

    @classmethod
    def empty(cls, fps: float = 25.0, name: str = "mpeg4face", frames: int = 0) -> "FapSequence":
        return cls("2.1", name, float(fps), np.zeros((frames, FAP_COUNT), bool),
                   np.zeros((frames, FAP_COUNT), np.int32), np.zeros((frames, VISEME_FIELDS), np.int16),
                   np.zeros((frames, EXPRESSION_FIELDS), np.int16), np.arange(frames, dtype=np.int64))


def read_fap(path: str | os.PathLike) -> FapSequence:
    """Read a ``.fap`` file (see the module docstring for the accepted quirks)."""
    path = os.fspath(path)
    return parse_fap_bytes(read_input_file(path, ".fap file", MAX_FAP_FILE_BYTES), path)


def parse_fap_bytes(data: bytes, source: str = "<bytes>") -> FapSequence:
    """Parse the bytes of a ``.fap`` file (any 8-bit text; NUL bytes mean binary)."""
    if b"\x00" in data:
        raise InputError("not a text .fap file (binary data)", source)
    return parse_fap(data.decode("latin-1"), source)       # names may hold any 8-bit characters


def _number(tok: str, what: str) -> float:
    try:
        v = float(tok)
    except ValueError:
        raise ValueError(f"{what} {tok!r} is not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"{what} {tok!r} is not finite")
    return v


def _integer(tok: str, what: str, warn: list[str], lineno: int) -> int:
    v = _number(tok, what)
    if abs(v) > MAX_ABS_VALUE:
        raise ValueError(f"{what} {tok} is out of range")
    r = int(math.floor(v + 0.5)) if v >= 0 else -int(math.floor(-v + 0.5))
    if r != v and not any(w.startswith("decimal") for w in warn):
        warn.append(f"decimal values rounded to integers (first at line {lineno})")
    return r


def split_lines(text: str) -> list[str]:
    """Lines ended by LF, CRLF or CR only (``str.splitlines`` would also break at form
    feeds and at bytes such as 0x85 that a Latin-1 name may hold)."""
    return text.replace("\r\n", "\n").replace("\r", "\n").split("\n")


def parse_fap(text: str, source: str = "<string>") -> FapSequence:
    """Parse ``.fap`` text; ``source`` names it in errors.  Lines are split into tokens
    one at a time (a bad line near the start is found at once, whatever the file's size),
    masks are read in bulk and frames go into arrays sized from the line count."""
    raw = split_lines(text)
    if len(text) > MAX_LINE_CHARS:
        lengths = [len(ln) for ln in raw]
        k = max(range(len(lengths)), key=lengths.__getitem__, default=0)
        if lengths and lengths[k] > MAX_LINE_CHARS:
            raise InputError(f"line of {lengths[k]:,} characters; at most {MAX_LINE_CHARS:,} are accepted", source,
                             k + 1)

    def content():
        for n, ln in enumerate(raw, 1):
            toks = ln.split()
            if toks and not toks[0].startswith("#"):
                yield n, toks

    lines = content()
    warnings: list[str] = []
    first = next(lines, None)
    if first is None:
        raise InputError("empty file: no header 'VERSION NAME FPS FRAMES'", source)
    n0, hdr = first
    if len(hdr) < 4:
        raise InputError(f"header must be 'VERSION NAME FPS FRAMES', got {len(hdr)} fields", source, n0)
    try:
        version_num = _number(hdr[0], "version")
        fps = _number(hdr[-2], "frame rate")
        nframes = _number(hdr[-1], "frame count")
    except ValueError as exc:
        raise InputError(str(exc), source, n0) from None
    name = " ".join(hdr[1:-2])
    if not MIN_FPS <= fps <= MAX_FPS:
        raise InputError(f"frame rate {hdr[-2][:40]} is out of range ({MIN_FPS:g} <= fps <= {MAX_FPS:g})", source, n0)
    if nframes < 0 or nframes != int(nframes):
        raise InputError(f"frame count {hdr[-1][:40]} must be a whole number >= 0", source, n0)
    nframes = int(nframes)
    if version_num < 2.0 or version_num >= 3.0:
        warnings.append(f"version {hdr[0][:40]} is not 2.x; read as 2.1")

    cap = len(raw) // 2 + 1                      # at most one frame per two lines
    masks = np.zeros((cap, FAP_COUNT), bool)
    values = np.zeros((cap, FAP_COUNT), np.int32)
    vis = np.zeros((cap, VISEME_FIELDS), np.int16)
    exp = np.zeros((cap, EXPRESSION_FIELDS), np.int16)
    numbers = np.zeros(cap, np.int64)
    value_lines = np.zeros(cap, np.int64)
    count = 0
    for mline, mtoks in lines:
        got = next(lines, None)
        if got is None:
            raise InputError("mask line without a value line (file truncated?)", source, mline)
        vline, vtoks = got
        if count >= MAX_STREAM_FRAMES:
            raise InputError(f"more than {MAX_STREAM_FRAMES:,} frames", source, mline)
        try:
            if len(mtoks) < FAP_COUNT:
                raise InputError(f"mask has {len(mtoks)} entries, expected {FAP_COUNT}", source, mline)
            if len(mtoks) > FAP_COUNT and not any(w.startswith("masks with") for w in warnings):
                warnings.append(f"masks with {len(mtoks)} entries: the first {FAP_COUNT} are used (line {mline})")
            bits = "".join(mtoks[:FAP_COUNT])
            if len(bits) != FAP_COUNT or bits.strip("01"):
                k = next(k for k, tok in enumerate(mtoks[:FAP_COUNT]) if tok not in ("0", "1"))
                raise InputError(f"mask entry {k + 1} is {mtoks[k][:40]!r}, expected 0 or 1", source, mline)
            mask = np.frombuffer(bits.encode("ascii"), np.uint8) == 49
            frame, row, v, e = _parse_values(vtoks, mask, warnings, vline, source)
        except InputError:
            raise
        except ValueError as exc:
            raise InputError(str(exc), source, vline) from None
        masks[count] = mask
        values[count] = row
        vis[count] = v
        exp[count] = e
        numbers[count] = frame
        value_lines[count] = vline
        count += 1
    masks, values, vis, exp = masks[:count], values[:count], vis[:count], exp[:count]
    numbers, value_lines = numbers[:count], value_lines[:count]
    if count != nframes:
        warnings.append(f"header announces {nframes} frames, the file has {count}")
    nums = numbers
    if len(nums) > 1:
        steps = np.diff(nums)
        if np.any(steps <= 0):
            k = int(np.argmax(steps <= 0)) + 1
            warnings.append(f"frame numbers do not increase (frame {k} has number {nums[k]})")
        elif np.any(steps > 1):
            warnings.append("frame numbers skip: missing frames hold the previous values")
    _warn_high_level_ranges(masks, vis, exp, value_lines, warnings)
    seq = FapSequence(
        version=hdr[0], name=name, fps=float(fps),
        masks=np.asarray(masks, bool).reshape(-1, FAP_COUNT),
        values=np.asarray(values, np.int32).reshape(-1, FAP_COUNT),
        visemes=np.asarray(vis, np.int16).reshape(-1, VISEME_FIELDS),
        expressions=np.asarray(exp, np.int16).reshape(-1, EXPRESSION_FIELDS),
        frame_numbers=nums, source=source, warnings=warnings)
    return seq


def _parse_values(toks, mask, warnings, lineno, source):
    if not toks:
        raise ValueError("empty value line")
    fnum = _number(toks[0], "frame number")
    if fnum < 0 or fnum != int(fnum):
        raise ValueError(f"frame number {toks[0]} must be a whole number >= 0")
    if fnum > MAX_FRAME_NUMBER:
        raise ValueError(f"frame number {toks[0]} is out of range (at most {MAX_FRAME_NUMBER})")
    vals = toks[1:]
    low = int(mask[2:].sum())
    n1 = VISEME_FIELDS if mask[0] else 0
    n2 = EXPRESSION_FIELDS if mask[1] else 0
    layouts = [(n1, n2)]
    # Greta writes FAP 1 (and 2) as a single value
    if mask[0]:
        layouts.append((1, n2))
    if mask[1]:
        layouts.append((n1, 1))
    if mask[0] and mask[1]:
        layouts.append((1, 1))
    for a, b in layouts:
        if a + b + low == len(vals):
            if (a, b) != layouts[0] and not any("single value" in w for w in warnings):
                warnings.append(f"FAP 1/2 written as a single value (line {lineno}); read as viseme/expression "
                                "select1 only")
            break
    else:
        want = n1 + n2 + low
        raise ValueError(f"the mask sets {int(mask.sum())} FAPs, which need {want} values; "
                         f"the line has {len(vals)}")
    pos = 0
    vis = np.zeros(VISEME_FIELDS, np.int16)
    exp = np.zeros(EXPRESSION_FIELDS, np.int16)
    for k, n in ((0, a), (1, b)):
        if not mask[k]:
            continue
        fields = [_integer(t, f"FAP {k + 1} field", warnings, lineno) for t in vals[pos:pos + n]]
        pos += n
        target = vis if k == 0 else exp
        for j, v in enumerate(fields):
            if abs(v) > 32767:
                raise ValueError(f"FAP {k + 1} field {j + 1} value {v} is out of range")
            target[j] = v
    row = np.zeros(FAP_COUNT, np.int32)
    low_idx = np.flatnonzero(mask[2:]) + 2
    if len(low_idx):
        toks = vals[pos:pos + len(low_idx)]
        try:
            got = np.array(toks, dtype=np.float64)           # the usual case, in bulk
        except ValueError:
            got = None
        if got is None or not np.all(np.abs(got) <= MAX_ABS_VALUE):     # NaN fails this too: one by one
            for k, tok in zip(low_idx, toks):
                row[k] = _integer(tok, f"FAP {k + 1} value", warnings, lineno)
        else:
            rounded = np.where(got >= 0, np.floor(got + 0.5), -np.floor(-got + 0.5))
            if np.any(rounded != got) and not any(w.startswith("decimal") for w in warnings):
                warnings.append(f"decimal values rounded to integers (first at line {lineno})")
            row[low_idx] = rounded.astype(np.int64)
        pos += len(low_idx)
    if mask[0]:
        row[0] = vis[2]
    if mask[1]:
        row[1] = exp[1]
    return int(fnum), row, vis, exp


#: FAP 1 / FAP 2 fields: (name, lowest, highest) in the order of the value line
VISEME_RANGES = (("viseme_select1", 0, 14), ("viseme_select2", 0, 14), ("viseme_blend", 0, 63), ("viseme_def", 0, 1))
EXPRESSION_RANGES = (("expression_select1", 0, 6), ("expression_intensity1", 0, 63), ("expression_select2", 0, 6),
                     ("expression_intensity2", 0, 63), ("init_face", 0, 1), ("expression_def", 0, 1))


def _warn_high_level_ranges(masks, vis, exp, value_lines, warnings) -> None:
    """A warning per FAP 1/2 field that leaves its range (the decoder reads an
    out-of-range selection as none and clips intensities and blends)."""
    if len(masks) == 0:
        return
    m = np.asarray(masks, bool)
    lines = np.asarray(value_lines)
    for k, fields, ranges in ((0, np.asarray(vis), VISEME_RANGES), (1, np.asarray(exp), EXPRESSION_RANGES)):
        sent = m[:, k]
        if not sent.any():
            continue
        for j, (name, lo, hi) in enumerate(ranges):
            bad = sent & ((fields[:, j] < lo) | (fields[:, j] > hi))
            if bad.any():
                first = int(np.argmax(bad))
                what = "read as none" if "select" in name else "clipped" if hi == 63 else \
                    ("read as 1" if fields[first, j] > 1 else "read as 0")
                warnings.append(f"FAP {k + 1} {name} = {int(fields[first, j])} at line {int(lines[first])} is outside "
                                f"{lo}..{hi} ({int(bad.sum())} frames): {what}")


def format_fap(seq: FapSequence) -> str:
    """The ``.fap`` text (version 2.1, LF line ends, 4/6 fields for FAPs 1/2)."""
    name = "".join(seq.name.split()) or "mpeg4face"
    fps = f"{seq.fps:g}"
    out = [f"2.1 {name} {fps} {len(seq)}"]
    for i in range(len(seq)):
        m = seq.masks[i]
        out.append(" ".join("1" if b else "0" for b in m))
        parts = [str(int(seq.frame_numbers[i]))]
        if m[0]:
            parts += [str(int(v)) for v in seq.visemes[i]]
        if m[1]:
            parts += [str(int(v)) for v in seq.expressions[i]]
        parts += [str(int(seq.values[i, k])) for k in np.flatnonzero(m[2:]) + 2]
        out.append(" ".join(parts))
    return "\n".join(out) + "\n"


def write_fap(path: str | os.PathLike, seq: FapSequence) -> None:
    """Write ``seq`` as a ``.fap`` file, atomically."""
    text = format_fap(seq)
    with atomic_output(path, "w") as fh:
        fh.write(text)
