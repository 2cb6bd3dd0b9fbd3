"""Wavefront OBJ reading (positions, texture coordinates, polygons, groups).

Only what meshes for faces need: ``v``, ``vt``, ``vn``, ``f`` (with ``v``, ``v/vt``,
``v//vn``, ``v/vt/vn`` and negative indices), ``g``/``o`` groups, and the ``mtllib``
names.  Other statements (``usemtl``, ``s``, ``l``, ...) are ignored.  Errors name the
file and line; files, lines, vertices and faces are bounded (:mod:`..limits`).
"""
from __future__ import annotations

import gc
import math
import os
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..limits import MAX_LINE_CHARS, MAX_MESH_FILE_BYTES, MAX_MESH_TRIANGLES, MAX_MESH_VERTICES
from ..reading import read_input_file


@dataclass
class ObjMesh:
    positions: np.ndarray                    # (N, 3) float64
    texcoords: np.ndarray                    # (M, 2) float64, may be empty
    #: group name -> list of polygons, each a list of position indices (0-based)
    groups: dict[str, list[list[int]]] = field(default_factory=dict)
    #: group name -> list of polygons of texture-coordinate indices (or None per corner)
    group_texcoords: dict[str, list[list[int | None]]] = field(default_factory=dict)
    #: the material libraries named by ``mtllib``, as written
    mtllibs: list[str] = field(default_factory=list)
    #: the faces laid end to end in group order (corners, their counts per face, and
    #: texture-coordinate corners with -1 for none), when :func:`parse_obj` made them
    flat_faces: tuple | None = field(default=None, repr=False, compare=False)


def read_obj(path: str | os.PathLike) -> ObjMesh:
    path = os.fspath(path)
    return parse_obj(read_input_file(path, "OBJ file", MAX_MESH_FILE_BYTES), path)


def parse_obj(data: bytes, path: str = "<bytes>", polygons: bool = True) -> ObjMesh:
    """An OBJ from its bytes (UTF-8 text); ``path`` names it in errors.

    Read in bulk, in numpy: each line's first word is found over the bytes' classes, and
    only the ``v``, ``vt``, ``f``, ``g``/``o`` and ``mtllib`` lines are read, each kind at
    once (blank, comment and other lines cost no step of Python).  Vertices and texture
    coordinates are counted before any is converted, so a file of more than
    MAX_MESH_VERTICES is refused at once.  Numbers of the usual decimal forms are
    converted in numpy, exactly (Clinger's fast path: at most :data:`FAST_DIGITS`
    digits and a power of ten up to 1e22); any other token by Python's ``float`` or
    ``int``.  The result, and the first error in line order with its message, are
    those of the line-by-line reading, :func:`_parse_obj_lines`.  With ``polygons``
    False, each group's lists are left empty (a reader of the faces in bulk takes them
    from ``flat_faces``: millions of Python lists cost a second).  A file of fewer than
    :data:`BULK_FROM_BYTES` is read line by line (numpy's fixed cost is more there)."""
    if len(data) < BULK_FROM_BYTES:
        return _parse_obj_lines(data, path)
    return _parse_obj_bulk(data, path, polygons)


def _parse_obj_bulk(data: bytes, path: str = "<bytes>", polygons: bool = True) -> ObjMesh:
    """:func:`parse_obj` in bulk, whatever the size."""
    if not data.isascii():
        try:
            data.decode("utf-8", errors="strict")
        except UnicodeDecodeError as exc:
            raise InputError(f"not a text OBJ file ({exc.reason} at byte {exc.start})", path) from None
    return _BulkReader(data, path, polygons).read()


#: bytes of an OBJ from which it is read in bulk (below, line by line: the same result)
BULK_FROM_BYTES = 16 * 1024
#: decimal digits of a number (mantissa) that numpy converts; longer ones go to Python
FAST_DIGITS = 18
#: ASCII line breaks of ``str.splitlines`` besides ``\n`` (``\r\n`` is one break)
_BREAKS = bytes.maketrans(b"\r\x0b\x0c\x1c\x1d\x1e", b"\n" * 6)
#: the other breaks (U+0085, U+2028, U+2029) and the whitespace of ``str.split``, in UTF-8
_UNICODE_BREAKS = (b"\xc2\x85", b"\xe2\x80\xa8", b"\xe2\x80\xa9")
_UNICODE_SPACES = ((b"\xc2\xa0", b"\xe1\x9a\x80", b"\xe2\x80\xaf", b"\xe2\x81\x9f", b"\xe3\x80\x80")
                   + tuple(b"\xe2\x80" + bytes([c]) for c in range(0x80, 0x8B)))
# byte classes: 0 a word character, 1 whitespace, 2 a line end, 3 '#'
_CLASSES = np.zeros(256, np.uint8)
_CLASSES[list(b"\t\x1f ")] = 1
_CLASSES[10] = 2
_CLASSES[35] = 3
_POW10 = 10.0 ** np.arange(23)
_IPOW10 = 10 ** np.arange(19, dtype=np.int64)
#: bytes that may begin a word that is read
_FIRST_LETTERS = np.zeros(256, bool)
_FIRST_LETTERS[list(b"vfm")] = True
_GROUP_LETTERS = np.zeros(256, bool)
_GROUP_LETTERS[list(b"go")] = True


def _ints(gb: np.ndarray, s: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The integers ``gb[s:e]`` (bytes) of the form ``[+-]digits`` (up to FAST_DIGITS),
    and a mask of the others (to be read by ``int``).  In blocks, each digit place of
    a block at once."""
    values = np.zeros(len(s), np.int64)
    odd = np.ones(len(s), bool)
    for a in range(0, len(s), 1 << 20):
        ss, ee = s[a:a + (1 << 20)], e[a:a + (1 << 20)]
        first = gb[ss]
        sign = (first == 45) | (first == 43)
        nd = ee - ss - sign
        ok = (nd >= 1) & (nd <= FAST_DIGITS)
        width = int(nd[ok].max()) if ok.any() else 0
        if width:
            place = np.arange(width)
            inside = place < nd[:, None]
            digits = gb[np.maximum(ee[:, None] - 1 - place, 0)] - np.uint8(48)     # (not a digit: above 9)
            ok &= np.all((digits <= 9) | ~inside, axis=1)
            v = (np.where(inside, digits, 0).astype(np.int64) * _IPOW10[:width]).sum(axis=1)
            values[a:a + len(ss)] = np.where(first == 45, -v, v)
        odd[a:a + len(ss)] = ~ok
    return values, odd


def decimal_floats(gb: np.ndarray, s: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The numbers ``gb[s:e]`` of the form ``[+-](digits[.digits]|.digits)[(e|E)[+-]digits]``
    that a double represents as Python's ``float`` does (at most FAST_DIGITS digits,
    a power of ten up to 22: one exact product or quotient, correctly rounded), and a
    mask of the others (to be read by ``float``).  In blocks, a column of the tokens'
    bytes at a time (a small state machine run over all tokens at once)."""
    values = np.zeros(len(s))
    odd = np.ones(len(s), bool)
    size = len(gb)
    for a in range(0, len(s), 1 << 19):
        ss, ee = s[a:a + (1 << 19)], e[a:a + (1 << 19)]
        first = gb[ss]
        neg = first == 45
        ms = ss + (neg | (first == 43))
        length = ee - ms
        ok = (length >= 1) & (length <= 32)
        if not ok.any():
            continue
        count = len(ss)
        m = np.zeros(count, np.int64)
        md = np.zeros(count, np.int64)          # mantissa digits
        frac = np.zeros(count, np.int64)        # of them after the dot
        x = np.zeros(count, np.int64)
        xd = np.zeros(count, np.int64)
        state = np.zeros(count, np.int8)        # 0 mantissa, 1 after the dot, 2 after e, 3 after e's sign or digit
        xneg = np.zeros(count, bool)
        for c in range(int(length[ok].max())):
            live = ok & (c < length)
            ch = gb[np.minimum(ms + c, size - 1)]
            dig = (ch - np.uint8(48)) <= 9
            d = (ch - np.uint8(48)).astype(np.int64)
            mant = live & dig & (state <= 1)
            m = np.where(mant, m * 10 + d, m)
            md += mant
            frac += mant & (state == 1)
            dot = live & (ch == 46)
            ok &= ~dot | (state == 0)
            is_e = live & ((ch | 0x20) == 101)
            ok &= ~is_e | ((state <= 1) & (md > 0))
            sign = live & ((ch == 45) | (ch == 43))
            ok &= ~sign | (state == 2)
            xneg |= sign & (ch == 45)
            xdig = live & dig & (state >= 2)
            x = np.where(xdig, x * 10 + d, x)
            xd += xdig
            ok &= ~live | dig | dot | is_e | sign
            state = np.where(dot, 1, np.where(is_e, 2, np.where(sign | xdig, 3, state))).astype(np.int8)
            ok &= md <= FAST_DIGITS
            ok &= xd <= 4
        ok &= (md >= 1) & ((state <= 1) | (xd >= 1))
        e10 = np.where(xneg, -x, x) - frac
        ok &= (m <= 2 ** 53) & (np.abs(e10) <= 22)
        mf = m.astype(np.float64)
        v = np.where(e10 >= 0, mf * _POW10[np.clip(e10, 0, 22)], mf / _POW10[np.clip(-e10, 0, 22)])
        values[a:a + count] = np.where(neg, -v, v)
        odd[a:a + count] = ~ok
    return values, odd


class _BulkReader:
    """:func:`parse_obj`'s state: the text's bytes (line breaks made ``\\n``), their
    classes, and the errors found so far as ``(line index, rank in the line, message)``:
    the first in line order is the one the line-by-line reading meets first."""

    def __init__(self, data: bytes, path: str, polygons: bool = True):
        self.path = path
        self.polygons = polygons
        if b"\r" in data:
            data = data.replace(b"\r\n", b"\n")
        data = data.translate(_BREAKS)
        ascii_only = data.isascii()
        if not ascii_only:
            for br in _UNICODE_BREAKS:              # (one character for one: lengths are kept)
                if br in data:
                    data = data.replace(br, b"\n")
        self.data = data + b"\n"
        self.n = len(self.data)
        u8 = np.frombuffer(self.data, np.uint8)
        self.u8 = np.concatenate([u8, np.full(8, 10, np.uint8)])     # (looking past the end)
        self.cls = _CLASSES[self.u8]
        if not ascii_only:
            for sp in _UNICODE_SPACES:
                if sp in data:
                    k, size = len(sp), len(self.u8)
                    m = np.ones(size - k + 1, bool)
                    for j, c in enumerate(sp):
                        m &= self.u8[j:size - k + 1 + j] == c
                    at = np.flatnonzero(m)
                    for j in range(k):
                        self.cls[at + j] = 1
        self.errors: list[tuple[int, int, str]] = []
        self._stops = None

    def fail(self, line, rank, message: str) -> None:
        self.errors.append((int(line), int(rank), message))

    def read(self) -> ObjMesh:
        u8, cls, n, data = self.u8, self.cls, self.n, self.data
        cutoff = n                                       # offsets from here on are not read
        long = self._long_line()
        if long is not None:
            start, chars = long
            self.fail(start, 0, f"line of {chars:,} characters; at most {MAX_LINE_CHARS:,} are accepted")
            cutoff = start
        # the lines whose first word is read (v, vt, f, g, o, mtllib), by where that word
        # begins: found from the bytes that may begin one, with no step per line
        self._after = np.r_[True, (cls[:n - 1] - np.uint8(1)) <= 1]       # after a space or a line end
        p = self._first_words(_FIRST_LETTERS, cutoff)
        c0 = u8[p]
        lines = {}
        for name, letter in (("v", 118), ("f", 102), ("lib", 109)):
            lines[name] = p[c0 == letter]
        del p, c0
        v = lines["v"]
        lines["vt"] = v[(u8[v + 1] == 116) & (cls[v + 2] != 0)]
        lines["v"] = v[cls[v + 1] != 0]
        for name in ("f",):
            lines[name] = lines[name][cls[lines[name] + 1] != 0]
        lib = lines["lib"]
        keep = cls[lib + 6] != 0
        for j, ch in enumerate(b"tllib", 1):
            keep &= u8[lib + j] == ch
        lines["lib"] = lib[keep]
        # counted first: more vertices (or texture coordinates) than the bound is refused
        # at the first one beyond it, none converted
        for k, what in (("v", "vertices"), ("vt", "texture coordinates")):
            if len(lines[k]) > MAX_MESH_VERTICES:
                at = int(lines[k][MAX_MESH_VERTICES])
                if at < cutoff:
                    self.errors = [(at, 0, f"more than {MAX_MESH_VERTICES:,} {what}")]
                    cutoff = at
        if self.errors and self.errors[-1][0] == cutoff:
            at, _, message = self.errors[-1]
            raise InputError(message, self.path, data.count(b"\n", 0, at) + 1)
        # a first pass over the beginning: an error there is the first of the file
        for bound in ((1 << 20, cutoff) if cutoff > 2 << 20 else (cutoff,)):
            part = {k: at[at < bound] for k, at in lines.items()}
            pos = self._vertices(part["v"], 3)
            uv = self._vertices(part["vt"], 2)
            faces = self._faces(part["f"], part["v"], part["vt"])
            if self.errors:
                at, _, message = min(self.errors)
                raise InputError(message, self.path, data.count(b"\n", 0, at) + 1)
        if not len(pos):
            raise InputError("no vertices", self.path)
        if faces is None:
            raise InputError("no faces", self.path)
        groups = self._first_words(_GROUP_LETTERS, cutoff)          # (only now: files of groups alone)
        groups = groups[(cls[groups + 1] != 0) & (groups < bound)]
        groups, guv, flat = self._groups(part["f"], groups, *faces)
        mesh = ObjMesh(pos, uv, groups, guv, self._libs(part["lib"]))
        mesh.flat_faces = flat
        return mesh

    def _first_words(self, letters: np.ndarray, cutoff: int) -> np.ndarray:
        """Where the lines before ``cutoff`` whose first word begins with one of
        ``letters`` (a table of bytes) begin that word."""
        u8, cls, n = self.u8, self.cls, self.n
        may = letters[u8[:cutoff]]
        may &= self._after[:cutoff]
        p = np.flatnonzero(may)
        del may
        lead = np.flatnonzero(cls[np.maximum(p - 1, 0)] == 1)
        if len(lead):                                    # spaces before it: what precedes them?
            q = p[lead] - 1
            for _ in range(16):
                more = (q > 0) & (cls[np.maximum(q - 1, 0)] == 1)
                if not more.any():
                    break
                q[more] -= 1
            else:
                solid = np.flatnonzero(cls[:n] != 1)
                k = np.searchsorted(solid, q) - 1
                q = np.where(k >= 0, solid[np.maximum(k, 0)] + 1, 0)
            inside = (q > 0) & (cls[np.maximum(q - 1, 0)] != 2)       # after a word or a '#'
            p = np.delete(p, lead[inside])
        return p

    def _long_line(self):
        """(where it begins, its characters) of the first line longer than
        MAX_LINE_CHARS, or None: a search in C per MAX_LINE_CHARS bytes or so."""
        data, n, p = self.data, self.n, 0
        while n - p > MAX_LINE_CHARS:
            r = data.rfind(b"\n", p, p + MAX_LINE_CHARS + 1)
            if r >= 0:
                p = r + 1
                continue
            e = data.find(b"\n", p)
            chars = len(data[p:e].decode("utf-8"))
            if chars > MAX_LINE_CHARS:
                return p, chars
            p = e + 1
        return None

    def _span(self, at: np.ndarray, skip: int):
        """Lines ``at`` (offsets of their first word) after ``skip`` bytes, up to their
        end or a '#': their bytes and classes laid end to end, each line ended by a line
        end, and where those ends were put."""
        if self._stops is None:                           # (once)
            self._stops = np.flatnonzero(self.cls[:self.n] >= 2)
        cs = at + skip
        ce = self._stops[np.searchsorted(self._stops, cs)]
        lens = ce - cs + 1
        ends = np.cumsum(lens) - 1
        pos = np.arange(int(lens.sum()), dtype=np.int64) + np.repeat(cs - (ends + 1 - lens), lens)
        gb, gc = self.u8[pos], self.cls[pos]
        gb[ends] = 10
        gc[ends] = 2
        return gb, gc, ends

    def _content(self, at: np.ndarray, skip: int):
        """:meth:`_span`'s bytes and words (start, end, and the line of each, as an
        index into ``at``)."""
        gb, gc, ends = self._span(at, skip)
        word = np.r_[False, gc == 0, False]
        edge = np.flatnonzero(word[1:] != word[:-1])
        ws, we = edge[0::2], edge[1::2]
        starts = np.zeros(len(gb), np.uint8)
        starts[ws] = 1
        count = np.add.reduceat(starts, np.r_[0, ends[:-1] + 1], dtype=np.int64) if len(ends) else np.zeros(0, int)
        return gb, ws, we, np.repeat(np.arange(len(ends)), count)

    @staticmethod
    def _text(gb: np.ndarray, s, e) -> str:
        return gb[int(s):int(e)].tobytes().decode("utf-8")

    def _vertices(self, at: np.ndarray, width: int) -> np.ndarray:
        """``v`` (x y z) or ``vt`` (u [v]) lines."""
        if not len(at):
            return np.zeros((0, width))
        if width == 3:
            need, short, nonfinite, many = 3, "a vertex needs x y z", "vertex coordinate is not finite", "vertices"
        else:
            need, short, nonfinite, many = (1, "a texture coordinate needs u [v]", "texture coordinate is not finite",
                                            "texture coordinates")
        gb, ws, we, line_of = self._content(at, 1 if width == 3 else 2)
        count = np.bincount(line_of, minlength=len(at))
        live = count >= need
        if not live.all():
            self.fail(at[np.argmin(live)], 0, short)
        firsts = np.cumsum(count) - count
        out = np.zeros((len(at), width))
        for j in range(width):
            has = np.flatnonzero(live & (count > j))
            sel = firsts[has] + j
            values, odd = decimal_floats(gb, ws[sel], we[sel])
            for k in np.flatnonzero(odd).tolist():       # other forms: Python's float, until one fails
                try:
                    values[k] = float(self._text(gb, ws[sel[k]], we[sel[k]]))
                except ValueError as exc:
                    self.fail(at[has[k]], 1 + j, str(exc))
                    live[has[k:]] = False                # (later lines cannot be the first error)
                    break
            out[has, j] = values
        bad = live & ~np.all(np.isfinite(out), axis=1)
        if bad.any():
            self.fail(at[np.argmax(bad)], 1 + width, nonfinite)
        if len(at) > MAX_MESH_VERTICES:
            self.fail(at[MAX_MESH_VERTICES], 2 + width, f"more than {MAX_MESH_VERTICES:,} {many}")
        return out

    def _faces(self, at: np.ndarray, vlines: np.ndarray, tlines: np.ndarray):
        """``f`` lines: (the faces, as indices into ``at``; their corner counts; their
        corners' vertex and texture-coordinate indices, -1 for none), or None."""
        if not len(at):
            return None
        gb, ws, we, line_of = self._content(at, 1)
        count = np.bincount(line_of, minlength=len(at))
        few = count < 3
        tri = np.cumsum(np.where(few, 0, count - 2))
        over = np.flatnonzero(tri > MAX_MESH_TRIANGLES)
        if len(over):                                    # no face after the bound is read
            stop = int(over[0]) + 1
            keep = line_of < stop
            ws, we, line_of = ws[keep], we[keep], line_of[keep]
            count, few, at = count[:stop], few[:stop], at[:stop]
        if few.any():
            self.fail(at[np.argmax(few)], 0, "a face needs at least 3 corners")
        live = ~few[line_of]
        rank = np.arange(len(ws)) - (np.cumsum(count) - count)[line_of]      # the corner's place in its face
        if (gb == 47).any():                              # the next '/' at or after each byte
            nxt = np.where(np.r_[gb, 47] == 47, np.arange(len(gb) + 1), len(gb))
            nxt = np.minimum.accumulate(nxt[::-1])[::-1]
            s1 = nxt[ws]
            e1 = np.minimum(nxt[np.minimum(s1 + 1, len(gb))], we)
        else:
            s1 = e1 = we
        e0 = np.minimum(s1, we)
        vi = self._indices(gb, ws, e0, np.searchsorted(vlines, at)[line_of], "vertex", at, line_of, 1 + 2 * rank,
                           live)
        ti = np.full(len(ws), -1, np.int64)
        sel = np.flatnonzero(live & (s1 < we) & (e1 > s1 + 1))
        ti[sel] = self._indices(gb, s1[sel] + 1, e1[sel], np.searchsorted(tlines, at)[line_of[sel]],
                                "texture coordinate", at, line_of[sel], 2 + 2 * rank[sel], np.ones(len(sel), bool))
        faces = np.flatnonzero(~few)
        lengths = count[faces]
        corners, tcorners = vi[live], ti[live]
        starts = np.cumsum(lengths) - lengths
        degenerate = np.zeros(len(faces), bool)
        for k in np.unique(lengths).tolist():            # fewer than 3 distinct vertices
            which = np.flatnonzero(lengths == k)
            block = np.sort(corners[starts[which][:, None] + np.arange(k)], axis=1)
            degenerate[which] = (block[:, 1:] != block[:, :-1]).sum(axis=1) < 2
        last = 2 * int(count.max()) + 1
        if degenerate.any():
            self.fail(at[faces[np.argmax(degenerate)]], last, "degenerate face (fewer than 3 distinct vertices)")
        if len(over):
            self.fail(at[over[0]], last + 1, f"more than {MAX_MESH_TRIANGLES:,} triangles")
        return faces, lengths, corners, tcorners

    def _indices(self, gb, s, e, count, what, at, line_of, rank, live) -> np.ndarray:
        """The OBJ indices ``gb[s:e]`` (1-based, or negative from the end of the
        ``count`` defined so far) 0-based; the first error is recorded."""
        values, odd = _ints(gb, s, e)
        bad = ~live
        first_bad = None
        for k in np.flatnonzero(odd & live).tolist():    # other forms: Python's int, until one fails
            try:
                values[k] = max(-2 ** 62, min(2 ** 62, int(self._text(gb, s[k], e[k]))))
            except ValueError:
                first_bad = k
                break
        i = np.where(values > 0, values - 1, values + count)
        wrong = live & ((values == 0) | (i < 0) | (i >= count))
        if first_bad is not None:
            wrong[first_bad:] = False
            wrong[first_bad] = True
        found = np.flatnonzero(wrong)
        if len(found):
            k = int(found[0])
            text = self._text(gb, s[k], e[k])
            if k == first_bad:
                message = f"bad {what} index {text!r}"
            elif values[k] == 0:
                message = f"{what} index 0 (OBJ indices start at 1)"
            else:
                message = f"{what} index {text} refers to a {what} not yet defined"
            self.fail(at[line_of[k]], rank[k], message)
        del bad
        return i

    def _groups(self, flines, glines, faces, lengths, corners, tcorners):
        """The faces by ``g``/``o`` group (in order of their first face), as
        :class:`ObjMesh` holds them, and laid end to end in that order."""
        face_line = flines[faces]
        g = np.searchsorted(glines, face_line) - 1        # the group line in force, -1: none
        used = np.unique(g[g >= 0])
        names = []
        if len(used):
            gb, ws, we, line_of = self._content(glines[used], 1)
            count = np.bincount(line_of, minlength=len(used))
            firsts = (np.cumsum(count) - count).tolist()
            wsl, wel = ws.tolist(), we.tolist()
            names = ["default" if c == 0 else self._text(gb, wsl[f], wel[f]) for c, f in zip(count.tolist(), firsts)]
        ids: dict[str, int] = {}
        codes = np.array([ids.setdefault(name, len(ids)) for name in names] + [ids.setdefault("default", len(ids))],
                         np.int64)
        gid = codes[np.where(g >= 0, np.searchsorted(used, g), len(used))]
        uniq, first_at = np.unique(gid, return_index=True)
        order = uniq[np.argsort(first_at)]
        place = np.zeros(len(codes) + 1, np.int64)
        place[order] = np.arange(len(order))
        perm = np.argsort(place[gid], kind="stable")
        starts = np.cumsum(lengths) - lengths
        lengths = lengths[perm]
        take = np.repeat(starts[perm] - (np.cumsum(lengths) - lengths), lengths) + np.arange(int(lengths.sum()))
        corners, tcorners = corners[take], tcorners[take]
        name_of = {v: k for k, v in ids.items()}
        sizes = np.bincount(place[gid], minlength=len(order)).tolist()
        if not self.polygons:
            return {name_of[c]: [] for c in order.tolist()}, {name_of[c]: [] for c in order.tolist()}, \
                (corners, lengths, tcorners)
        bounds = np.r_[0, np.cumsum(lengths)].tolist()
        collecting = gc.isenabled()
        if collecting:                    # (millions of lists: no cycles to look for)
            gc.disable()
        try:
            cuts = list(map(slice, bounds[:-1], bounds[1:]))
            polys = list(map(corners.tolist().__getitem__, cuts))
            t = tcorners.astype(object)
            t[tcorners < 0] = None
            tpolys = list(map(t.tolist().__getitem__, cuts))
        finally:
            if collecting:
                gc.enable()
        groups, guv, a = {}, {}, 0
        for code, size in zip(order.tolist(), sizes):
            groups[name_of[code]] = polys[a:a + size]
            guv[name_of[code]] = tpolys[a:a + size]
            a += size
        return groups, guv, (corners, lengths, tcorners)

    def _libs(self, at: np.ndarray) -> list[str]:
        """The names of ``mtllib`` lines, as written (the rest of the line, stripped)."""
        if not len(at):
            return []
        gb = self._span(at, 6)[0]
        return list(filter(None, map(str.strip, gb[:-1].tobytes().decode("utf-8").split("\n"))))


def _parse_obj_lines(data: bytes, path: str = "<bytes>") -> ObjMesh:
    """The line-by-line reading that :func:`parse_obj` reproduces in bulk (kept as its
    reference: the tests compare the two on generated and mutated files)."""
    try:
        lines = data.decode("utf-8", errors="strict").splitlines()
    except UnicodeDecodeError as exc:
        raise InputError(f"not a text OBJ file ({exc.reason} at byte {exc.start})", path) from None
    pos: list[tuple[float, float, float]] = []
    uv: list[tuple[float, float]] = []
    groups: dict[str, list[list[int]]] = {}
    guv: dict[str, list[list[int | None]]] = {}
    current = "default"
    libs: list[str] = []
    faces = 0
    for lineno, raw in enumerate(lines, 1):
        if len(raw) > MAX_LINE_CHARS:
            raise InputError(f"line of {len(raw):,} characters; at most {MAX_LINE_CHARS:,} are accepted", path, lineno)
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        tag = parts[0]
        try:
            if tag == "v":
                if len(parts) < 4:
                    raise ValueError("a vertex needs x y z")
                xyz = tuple(float(t) for t in parts[1:4])
                if not all(math.isfinite(c) for c in xyz):
                    raise ValueError("vertex coordinate is not finite")
                pos.append(xyz)  # type: ignore[arg-type]
                if len(pos) > MAX_MESH_VERTICES:
                    raise ValueError(f"more than {MAX_MESH_VERTICES:,} vertices")
            elif tag == "vt":
                if len(parts) < 2:
                    raise ValueError("a texture coordinate needs u [v]")
                u = float(parts[1])
                v = float(parts[2]) if len(parts) > 2 else 0.0
                if not (math.isfinite(u) and math.isfinite(v)):
                    raise ValueError("texture coordinate is not finite")
                uv.append((u, v))
                if len(uv) > MAX_MESH_VERTICES:
                    raise ValueError(f"more than {MAX_MESH_VERTICES:,} texture coordinates")
            elif tag in ("g", "o"):
                current = parts[1] if len(parts) > 1 else "default"
            elif tag == "mtllib" and len(parts) > 1:
                libs.append(line.split(None, 1)[1].strip())
            elif tag == "f":
                if len(parts) < 4:
                    raise ValueError("a face needs at least 3 corners")
                poly, tpoly = [], []
                for corner in parts[1:]:
                    fields = corner.split("/")
                    vi = _index(fields[0], len(pos), "vertex")
                    ti = _index(fields[1], len(uv), "texture coordinate") if len(fields) > 1 and fields[1] else None
                    poly.append(vi)
                    tpoly.append(ti)
                if len(set(poly)) < 3:
                    raise ValueError("degenerate face (fewer than 3 distinct vertices)")
                groups.setdefault(current, []).append(poly)
                guv.setdefault(current, []).append(tpoly)
                faces += len(poly) - 2
                if faces > MAX_MESH_TRIANGLES:
                    raise ValueError(f"more than {MAX_MESH_TRIANGLES:,} triangles")
        except ValueError as exc:
            raise InputError(str(exc), path, lineno) from None
    if not pos:
        raise InputError("no vertices", path)
    if not groups:
        raise InputError("no faces", path)
    return ObjMesh(np.asarray(pos, dtype=np.float64), np.asarray(uv, dtype=np.float64).reshape(-1, 2),
                   groups, guv, libs)


def _index(text: str, count: int, what: str) -> int:
    try:
        i = int(text)
    except ValueError:
        raise ValueError(f"bad {what} index {text!r}") from None
    if i > 0:
        i -= 1
    elif i < 0:
        i += count
    else:
        raise ValueError(f"{what} index 0 (OBJ indices start at 1)")
    if not 0 <= i < count:
        raise ValueError(f"{what} index {text} refers to a {what} not yet defined")
    return i


@dataclass
class ObjTexture:
    """Texture coordinates for :func:`format_obj`: ``uv`` (M, 2) in OBJ's convention
    (origin bottom-left, v up) and, per triangle corner, which of them it uses."""

    uv: np.ndarray                 # (M, 2)
    triangles: np.ndarray          # (T, 3) indices into uv, parallel to the mesh triangles
    mtllib: str                    # file name of the material library
    material: str = "face"


def format_obj(positions: np.ndarray, triangles: np.ndarray, groups: dict[str, tuple[int, int]],
               comment: str = "", texture: ObjTexture | None = None) -> str:
    """OBJ text: all vertices (and texture coordinates), then one ``g`` group of
    triangles per vertex range."""
    lines = []
    if comment:
        lines += [f"# {line}" for line in comment.splitlines()]
    if texture is not None:
        lines += [f"mtllib {texture.mtllib}"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in np.asarray(positions, float)]
    tri = np.asarray(triangles, np.int64)
    if texture is not None:
        lines += [f"vt {u:.6f} {v:.6f}" for u, v in np.asarray(texture.uv, float)]
        tuv = np.asarray(texture.triangles, np.int64)
    for name, (a, b) in groups.items():
        lines.append(f"g {name}")
        mask = (tri[:, 0] >= a) & (tri[:, 0] < b)
        sel = tri[mask] + 1
        if texture is None:
            lines += [f"f {i} {j} {k}" for i, j, k in sel]
        else:
            lines.append(f"usemtl {texture.material}")
            lines += [f"f {i}/{p} {j}/{q} {k}/{r}" for (i, j, k), (p, q, r) in zip(sel, tuv[mask] + 1)]
    return "\n".join(lines) + "\n"


def format_mtl(material: str, image_name: str) -> str:
    return (f"# mpeg4face material\nnewmtl {material}\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nd 1\nillum 1\n"
            f"map_Kd {image_name}\n")


def write_obj(path, positions, triangles, groups, comment: str = "", texture: ObjTexture | None = None) -> None:
    """Write an OBJ file atomically (see :func:`format_obj`)."""
    from ..atomic import atomic_output

    text = format_obj(positions, triangles, groups, comment, texture)
    with atomic_output(path, "w") as fh:
        fh.write(text)
