"""A small VRML97 / BIFS-text reader: enough of the node syntax for face scene graphs.

It reads any node tree without knowing the node types: ``[DEF name] Type { field value
... }``, ``USE name``, ``[ ... ]`` lists of nodes or values, and single-field values (a
run of numbers, one ``TRUE``/``FALSE``/word, or one string).  :func:`triangle_meshes`
then walks the tree the way a browser would - ``Transform`` (translation, rotation,
scale, scaleOrientation, center), ``Group``/``Shape``/``Anchor``/``Collision``/``LOD``
children - and returns every ``IndexedFaceSet`` as triangles in the root frame, with
its texture coordinates and ``ImageTexture`` URL when it has them.

Errors are :class:`InputError` with the file and line.
"""
from __future__ import annotations

import gc
import itertools
import math
import operator
import re
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..face.mesh import fan_triangles
from ..limits import (
    MAX_COORDINATE,
    MAX_MESH_TRIANGLES,
    MAX_MESH_VERTICES,
    MAX_NESTING,
    MAX_VRML_INSTANCES,
    MAX_VRML_TOKENS,
)

__all__ = [
    "FaceSetInstance",
    "Node",
    "TriangleMesh",
    "compose_transform",
    "face_set_instances",
    "find_tokens",
    "first_image_url",
    "has_face_set",
    "image_urls",
    "node_starts",
    "parse_nodes",
    "rotation_matrix",
    "shown",
    "tokenize",
    "transform_fields",
    "transform_matrix",
    "triangle_meshes",
    "walk_nodes",
]

# A string: the loop unrolled and possessive (one way to match, no backtracking state per
# character), and one that is never closed runs to the end of the text: linear time on
# any text.
_STR = r'"[^"\\]*+(?:\\[\s\S][^"\\]*+)*+(?:"|\\?\Z)'
_STR_BYTES = re.compile(_STR.encode())
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_\-]*$")
# unambiguous (one way to match a run of digits): linear time on any token
_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?|0[xX][0-9a-fA-F]+")

#: strings of one document, with the comments that hold a quote (a face scene graph has a
#: few texture URLs and names); each costs a step (a microsecond) of the tokenizer's only
#: Python loop
MAX_VRML_STRINGS = 20_000
#: the magnitude of a Transform's scale factor (a millionfold: micrometres to metres);
#: with coordinates and translations bounded by MAX_COORDINATE, every vertex of the
#: scene graph is then checked in its root frame too (at most MAX_COORDINATE, far from
#: float32's 3.4e38, which a pose is drawn in)
MAX_TRANSFORM_SCALE = 1e6
#: '#' characters of one document (comment marks: a scene graph has a few comments; each
#: costs numpy work in proportion)
MAX_VRML_HASHES = 1_000_000

# byte classes (bytes.translate): 0 a token character, 1 a separator (ASCII whitespace,
# comma), 2 a bracket (a token by itself).  Bytes >= 0x80 (UTF-8) are token characters
_CLASSES = bytes(1 if c in b" \t\n\r\f\v," else 2 if c in b"{}[]" else 0 for c in range(256))


def _strip(data: bytes, source: str) -> tuple[bytes, list[tuple[int, int]]]:
    """VRML text (its UTF-8 bytes) without its comments (line ends kept), and where its
    strings are in it.  Linear time: one step in Python per string (at most
    :data:`MAX_VRML_STRINGS`), the rest in C (``bytes.find``, regular expressions)."""
    spans: list[tuple[int, int]] = []
    p = 0
    steps = 0
    find, rfind = data.find, data.rfind
    while True:
        q = find(b'"', p)
        if q < 0:
            break
        steps += 1
        if steps > MAX_VRML_STRINGS:
            raise InputError(f"more than {MAX_VRML_STRINGS:,} strings (and comments holding a quote)", source,
                             data.count(b"\n", 0, q) + 1)
        line_start = max(p, rfind(b"\n", p, q) + 1)
        if find(b"#", line_start, q) >= 0:          # the quote is inside a comment: skip the line
            e = find(b"\n", q)
            if e < 0:
                break
            p = e
            continue
        e = _STR_BYTES.match(data, q).end()
        spans.append((q, e))
        p = e
    if b"#" not in data:
        return data, spans
    # comments in numpy: from the first hash outside the strings on a line to its end
    # (after a comment's hash no string begins on its line)
    hashes = data.count(b"#")
    if hashes > MAX_VRML_HASHES:
        raise InputError(f"more than {MAX_VRML_HASHES:,} '#' characters (comment marks)", source)
    u8 = np.frombuffer(data, np.uint8)
    n = len(u8)
    hp = np.flatnonzero(u8 == 35)
    if spans:
        bounds = np.fromiter((x for span in spans for x in span), np.int64, 2 * len(spans))
        k = np.searchsorted(bounds, hp, side="right")
        hp = hp[k % 2 == 0]                          # an odd count of bounds before it: inside a string
    if not len(hp):
        return data, spans
    if len(hp) <= 10_000:                            # a few: each comment's end found in C
        cs, ce, end = [], [], -1
        for h in hp.tolist():
            if h >= end:
                end = find(b"\n", h)
                end = n if end < 0 else end
                cs.append(h)
                ce.append(end)
        cs, ce = np.asarray(cs, np.int64), np.asarray(ce, np.int64)
    else:
        newlines = np.flatnonzero(u8 == 10)
        line = np.searchsorted(newlines, hp)
        first = np.r_[True, line[1:] != line[:-1]]
        cs = hp[first]
        ce = np.r_[newlines, n][line[first]]
    cuts = np.empty(2 * len(cs) + 2, np.int64)
    cuts[0], cuts[-1] = 0, n
    cuts[1:-1:2], cuts[2:-1:2] = cs, ce
    keep = np.repeat(np.arange(len(cuts) - 1) % 2 == 0, np.diff(cuts))
    if spans:
        removed = np.r_[0, np.cumsum(ce - cs)]
        starts = bounds[0::2]
        shift = removed[np.searchsorted(ce, starts, side="right")]
        spans = list(zip((starts - shift).tolist(), (bounds[1::2] - shift).tolist()))
    return u8[keep].tobytes(), spans


def strip_comments(text: str) -> str:
    """Remove ``#`` comments (outside strings); keeps the line structure.  Linear time."""
    if "#" not in text:
        return text
    return _strip(text.encode("utf-8", "surrogatepass"), "<string>")[0].decode("utf-8", "surrogatepass")


def tokenize(text: str, source: str = "<string>", runs: bool = False) -> list[tuple[str, int]]:
    """``(token, line)`` pairs of VRML text (comments and commas dropped); linear time.
    More than :data:`~..limits.MAX_VRML_TOKENS` tokens is an error, found before any
    token is made: where tokens begin and end is found in numpy (a string, whose end
    :func:`_strip` found, is one token), then each is one slice.  Line numbers are
    exact, including strings that span lines.

    With ``runs``, a run of at least :data:`MIN_NUMBER_RUN` decimal numbers (of the
    forms numpy converts exactly, see :func:`..obj.decimal_floats`) is one :class:`NumberRun`
    token: no string is made for its numbers, and :func:`parse_nodes` converts them
    in bulk when a field takes them (or quotes the first when the grammar allows no
    number there)."""
    data = text.encode("utf-8", "surrogatepass")
    clean, spans = _strip(data, source)
    cls = np.frombuffer(clean.translate(_CLASSES), np.uint8)     # 0 token character, 1 separator, 2 bracket
    if spans:
        cls = cls.copy()
        for q, e in spans:                   # a string is one token: a bracket-like byte, then blanks
            cls[q] = 2
            cls[q + 1:e] = 1
    word = cls == 0
    first = word.copy()
    first[1:] &= ~word[:-1]
    first |= cls == 2
    at = np.flatnonzero(first)
    if len(at) > MAX_VRML_TOKENS:
        k = int(at[MAX_VRML_TOKENS])
        raise InputError(f"more than {MAX_VRML_TOKENS:,} tokens", source, clean.count(b"\n", 0, k) + 1)
    if not len(at):
        return []
    # nesting, over the brackets only (a run of a million "[" is refused before its tokens
    # are made; the parser bounds it again, through USE too)
    kinds = np.frombuffer(clean, np.uint8)[at]
    step = (kinds == 91).astype(np.int32) + (kinds == 123) - (kinds == 93) - (kinds == 125)
    if spans:
        step[np.searchsorted(at, [q for q, _ in spans])] = 0
    depth = np.cumsum(step)
    if len(depth) and depth.max() > MAX_NESTING:
        k = int(at[int(np.argmax(depth > MAX_NESTING))])
        raise InputError(f"nodes and lists are nested more than {MAX_NESTING} deep", source,
                         clean.count(b"\n", 0, k) + 1)
    # where each token ends: a run of token characters at its last, a bracket after itself
    ends = at + 1
    last = word.copy()
    last[:-1] &= ~word[1:]
    ends[word[at]] = np.flatnonzero(last) + 1
    if spans:
        ends[np.searchsorted(at, [q for q, _ in spans])] = [e for _, e in spans]
    runs_at: list = []
    if runs and len(at) >= MIN_NUMBER_RUN:
        at, ends, runs_at = _number_runs(clean, at, ends)
    lines = _token_lines(clean, at)
    same = _repeats(clean, at, ends, np.asarray(lines)) if len(at) > 10_000 else None
    # (a million tuples would wake the cyclic garbage collector again and again: a third of
    # the time; they hold no cycles)
    collecting = gc.isenabled() and len(at) > 10_000
    if collecting:
        gc.disable()
    try:
        # each token one slice, made in C (map and zip: no step of Python per token)
        if same is not None:                 # runs of one token repeated on a line: one tuple each
            heads, counts = same
            at, ends, lines = at[heads], ends[heads], [lines[k] for k in heads.tolist()]
        cuts = map(slice, at.tolist(), ends.tolist())
        if clean.isascii():
            out = list(zip(map(clean.decode("ascii").__getitem__, cuts), lines))
        else:                  # (tokens begin and end at ASCII bytes: whole characters)
            out = list(zip(map(_utf8, map(clean.__getitem__, cuts)), lines))
        if same is not None:
            out = list(itertools.chain.from_iterable(map(itertools.repeat, out, counts.tolist())))
        for k, run in runs_at:
            out[k] = (run, out[k][1])
        return out
    finally:
        if collecting:
            gc.enable()


def _repeats(clean: bytes, at: np.ndarray, ends: np.ndarray, lines: list):
    """Where runs of one token repeated on one line begin, and their lengths, when they
    make the tokens fewer than a quarter (a megabyte line of ``1 ``): then each run is
    one tuple, repeated in C (tuples are immutable: sharing one is invisible).  None
    otherwise.  Tokens of up to 8 bytes are compared, packed into one integer."""
    n = len(at)
    length = ends - at
    u8 = np.frombuffer(clean, np.uint8)
    key = np.zeros(n, np.uint64)
    for j in range(8):
        byte = u8[np.minimum(at + j, len(u8) - 1)].astype(np.uint64) << np.uint64(8 * j)
        key |= np.where(length > j, byte, np.uint64(0))
    line = lines
    same = (length[1:] <= 8) & (length[1:] == length[:-1]) & (key[1:] == key[:-1]) & (line[1:] == line[:-1])
    heads = np.flatnonzero(np.r_[True, ~same])
    if len(heads) * 4 > n:
        return None
    return heads, np.diff(np.r_[heads, n])


#: numbers in a row that :func:`tokenize` (``runs``) makes one token
MIN_NUMBER_RUN = 16


class NumberRun:
    """A run of decimal numbers in the text, as one token: where its numbers are
    (``clean[starts[k]:ends[k]]``), and their values, converted in bulk when asked."""

    __slots__ = ("clean", "starts", "ends", "_values")

    def __init__(self, clean: bytes, starts: np.ndarray, ends: np.ndarray, values=None):
        self.clean, self.starts, self.ends, self._values = clean, starts, ends, values

    def __len__(self) -> int:
        return len(self.starts)

    def text(self, k: int = 0) -> str:
        return self.clean[int(self.starts[k]):int(self.ends[k])].decode("ascii")

    def __str__(self) -> str:                  # (as an error message quotes it: the first number)
        return self.text(0)

    def values(self) -> np.ndarray:
        if self._values is None:
            from .obj import decimal_floats

            u8 = np.frombuffer(self.clean, np.uint8)
            self._values = decimal_floats(u8, self.starts, self.ends)[0]
        return self._values

    def rest(self) -> "NumberRun | str":
        """The run without its first number (a string when one is left)."""
        if len(self) == 2:
            return self.text(1)
        v = None if self._values is None else self._values[1:]
        return NumberRun(self.clean, self.starts[1:], self.ends[1:], v)


def _number_runs(clean: bytes, at: np.ndarray, ends: np.ndarray):
    """Tokens ``at``/``ends`` with each run of MIN_NUMBER_RUN or more decimal numbers
    (of the exact fast forms) left as its first token only, and ``(index, NumberRun)``
    for those: found in numpy, no string made."""
    from .obj import decimal_floats

    u8 = np.frombuffer(clean, np.uint8)
    lead = u8[at]
    maybe = ((lead >= 48) & (lead <= 57)) | (lead == 43) | (lead == 45) | (lead == 46)
    cand = np.flatnonzero(maybe)
    if len(cand) < MIN_NUMBER_RUN:
        return at, ends, []
    ok = np.zeros(len(at), bool)
    values = np.zeros(len(at))
    values[cand], odd = decimal_floats(u8, at[cand], ends[cand])
    ok[cand] = ~odd
    edge = np.flatnonzero(np.diff(np.r_[0, ok.astype(np.int8), 0]))
    rs, re_ = edge[0::2], edge[1::2]
    long = re_ - rs >= MIN_NUMBER_RUN
    rs, re_ = rs[long], re_[long]
    if not len(rs):
        return at, ends, []
    member = np.zeros(len(at) + 1, np.int32)
    np.add.at(member, rs + 1, 1)
    np.add.at(member, re_, -1)
    keep = np.cumsum(member[:-1]) == 0                 # not inside a run (its first token stays)
    index = np.cumsum(keep) - 1
    out = [(int(index[a]), NumberRun(clean, at[a:b], ends[a:b], values[a:b])) for a, b in zip(rs.tolist(), re_.tolist())]
    return at[keep], ends[keep], out


def _utf8(b: bytes) -> str:
    return b.decode("utf-8", "surrogatepass")


def _token_lines(clean: bytes, at: np.ndarray) -> list[int]:
    """The line of each token that starts at ``at`` (sorted byte offsets of ``clean``)."""
    if len(at) <= 10_000:                    # a few tokens: count the line ends between them (in C)
        out, line, prev = [], 1, 0
        count = clean.count
        for a in at.tolist():
            line += count(b"\n", prev, a)
            out.append(line)
            prev = a
        return out
    # many: the line ends before each token, counted over tokens and line ends only
    newline = np.frombuffer(clean, np.uint8) == 10
    starts = np.zeros(len(clean), bool)
    starts[at] = True
    ev = np.flatnonzero(starts | newline)
    return (np.cumsum(newline[ev]) + 1)[~newline[ev]].tolist()


def shown(tok) -> str:
    """A token as an error message quotes it: ``repr``, cut to 60 characters (a token may
    be megabytes long; the message is cut before it is escaped)."""
    tok = str(tok)
    return repr(tok if len(tok) <= 60 else tok[:57] + "...")


def find_tokens(tokens: list[tuple[str, int]], word: str) -> list[int]:
    """The indices of the tokens equal to ``word`` (in C: a scan of millions of tokens
    costs milliseconds)."""
    return list(itertools.compress(itertools.count(), map(word.__eq__, map(operator.itemgetter(0), tokens))))


def node_starts(tokens: list[tuple[str, int]], word: str, first: bool = False) -> list[int]:
    """The indices of the tokens ``word`` that a ``{`` follows (nodes of type ``word``);
    with ``first``, the first one only (the scan stops there)."""
    n = len(tokens)
    if first:
        for i, (t, _) in enumerate(tokens):
            if t == word and i + 1 < n and tokens[i + 1][0] == "{":
                return [i]
        return []
    return [i for i in find_tokens(tokens, word) if i + 1 < n and tokens[i + 1][0] == "{"]


def is_number(tok: str) -> bool:
    """A VRML number (decimal, exponent, hexadecimal)."""
    return _NUMBER.fullmatch(tok) is not None


#: a character that no decimal number has
_NOT_DECIMAL_CHAR = re.compile(r"[^0-9+\-.eE ]")


def decimal_run(tokens: list, i: int, n: int | None = None) -> tuple[int, np.ndarray]:
    """The run of decimal numbers at ``tokens[i:]`` (up to ``n``): the index after it
    and its values.  Found in C on growing chunks: a character no number has ends a
    run, numpy converts the rest (a token such as ``e5`` or ``1.2.3`` falls back to
    checking one token at a time), so a run of a million numbers costs a few passes."""
    n = len(tokens) if n is None else n
    parts: list[np.ndarray] = []
    j, step = i, 64
    while j < n:
        k = min(n, j + step)
        chunk = tokens[j:k]
        try:
            joined = " ".join(chunk)
        except TypeError:                  # a NumberRun (or the end): the run stops before it
            k = j + next(q for q, t in enumerate(chunk) if type(t) is not str)
            chunk = tokens[j:k]
            joined = " ".join(chunk)
            n = k
        bad = _NOT_DECIMAL_CHAR.search(joined)
        stop = k if bad is None else j + joined[:bad.start()].count(" ")
        try:
            values = np.array(tokens[j:stop], dtype=np.float64)
        except ValueError:                 # not numbers after all ("e5", "+", "1.2.3")
            stop = j
            while stop < k and _NUMBER.fullmatch(tokens[stop]) and not tokens[stop][:2].lower() == "0x":
                stop += 1
            values = np.array(tokens[j:stop], dtype=np.float64)
        parts.append(values)
        if stop < k:
            return stop, np.concatenate(parts)
        j, step = k, 2 * step
    return max(j, i), (np.concatenate(parts) if parts else np.zeros(0))


@dataclass
class Node:
    type: str
    fields: dict = field(default_factory=dict)
    line: int = 0
    name: str | None = None                     # DEF name

    def get(self, key, default=None):
        return self.fields.get(key, default)


class _Parser:
    """Recursive descent over the tokens, with the nesting bounded (MAX_NESTING) and long
    runs of numbers read in bulk."""

    #: numbers read one by one before a run is read in bulk
    BULK_AFTER = 16

    def __init__(self, tokens, source):
        self.t = tokens
        self.s = list(map(operator.itemgetter(0), tokens))   # the token strings
        self.n = len(self.s)
        self.s.append(None)                    # peek() past the end gives None
        self.i = 0
        self.source = source
        self.defs: dict[str, Node] = {}
        self._open: set[str] = set()          # DEFs whose node is still being read
        self.depth = 0                        # nodes and lists open around the position
        self.nodes = 0                        # nodes read (each one instances at least once)

    def enter(self, line):
        self.depth += 1
        if self.depth > MAX_NESTING:
            self.error(f"nodes and lists are nested more than {MAX_NESTING} deep", line)

    def peek(self, k=0):
        j = self.i + k
        return self.s[j] if j < self.n else None

    def line(self):
        if not self.t:
            return 1
        return self.t[min(self.i, self.n - 1)][1]

    def next(self):
        if self.i >= self.n:
            raise InputError("unexpected end of the scene text", self.source, self.line())
        tok = self.s[self.i]
        if type(tok) is NumberRun:             # one number of a run (a DEF or USE name)
            self.s[self.i] = tok.rest()
            return tok.text(0)
        self.i += 1
        return tok

    def error(self, msg, line=None):
        raise InputError(msg, self.source, self.line() if line is None else line)

    def node(self) -> Node | None:
        s = self.s
        tok = s[self.i]
        line = self.line()
        if tok == "NULL":
            self.i += 1
            return None
        if tok == "USE":
            self.i += 1
            name = self.next()
            if name not in self.defs:
                self.error(f"USE {shown(name)} before its DEF", line)
            if name in self._open:
                self.error(f"USE {shown(name)} inside its own DEF (a cycle)", line)
            return self.defs[name]
        name = None
        if tok == "DEF":
            self.i += 1
            name = self.next()
            tok = self.peek()
        if type(tok) is not str or not _NAME.match(tok):
            self.error(f"expected a node, got {shown(tok)}")
        self.i += 1
        if self.peek() != "{":
            self.error(f"expected '{{' after {shown(tok)}, got {shown(self.peek())}")
        self.i += 1
        self.enter(line)
        self.nodes += 1
        if self.nodes > MAX_VRML_INSTANCES:
            self.error(f"more than {MAX_VRML_INSTANCES:,} nodes", line)
        node = Node(tok, {}, line, name)
        fields = node.fields
        if name:
            self.defs[name] = node
            self._open.add(name)
        while True:
            f = s[self.i]
            if f == "}":
                self.i += 1
                break
            if f is None:
                self.error(f"the {shown(tok)} node that starts at line {line} is not closed")
            if f in ("ROUTE", "PROTO", "EXTERNPROTO"):
                self.error(f"{f} is not supported in a face scene graph")
            if type(f) is not str or not _NAME.match(f):
                self.error(f"expected a field name in {shown(tok)}, got {shown(f)}")
            self.i += 1
            fields[f] = self.value()
        self._open.discard(name)
        self.depth -= 1
        return node

    def value(self):
        s = self.s
        tok = s[self.i]
        if tok is None:
            self.error("a field has no value")
        if tok == "[":
            self.enter(self.line())
            self.i += 1
            items = []
            run = 0                            # numbers in a row so far
            while True:
                tok = s[self.i]
                if tok == "]":
                    break
                if tok is None:
                    self.error("a [ list is not closed")
                if type(tok) is NumberRun:
                    self.i += 1
                    items.extend(tok.values().tolist())
                    run += len(tok)
                    continue
                if run >= self.BULK_AFTER and self._numbers(items):
                    run = 0
                    continue
                if _NUMBER.fullmatch(tok):
                    self.i += 1
                    items.append(self._number(tok))
                    run += 1
                else:
                    items.append(self.item())
                    run = 0
            self.i += 1
            self.depth -= 1
            return items
        if tok in ("DEF", "USE", "NULL") or (type(tok) is str and _NAME.match(tok) and s[self.i + 1] == "{"):
            return self.node()
        if type(tok) is NumberRun or _NUMBER.fullmatch(tok):
            nums = []
            while True:
                tok = s[self.i]
                if type(tok) is NumberRun:
                    self.i += 1
                    nums.extend(tok.values().tolist())
                    continue
                if tok is None or not _NUMBER.fullmatch(tok):
                    break
                if len(nums) >= self.BULK_AFTER and self._numbers(nums):
                    continue
                self.i += 1
                nums.append(self._number(tok))
            return nums[0] if len(nums) == 1 else nums
        self.i += 1
        return _scalar(tok)

    def item(self):
        tok = self.s[self.i]
        if tok in ("DEF", "USE", "NULL") or (type(tok) is str and _NAME.match(tok) and self.s[self.i + 1] == "{"):
            return self.node()
        self.i += 1
        if _NUMBER.fullmatch(tok):
            return self._number(tok)
        if tok in ("{", "}", "["):
            self.error(f"unexpected {shown(tok)} in a list")
        return _scalar(tok)

    def _numbers(self, out: list) -> bool:
        """Take a run of at least two decimal numbers from here into ``out`` at once
        (point and index lists are most of a mesh); False if there is none."""
        j, values = decimal_run(self.s, self.i, self.n)
        if j - self.i < 2:
            return False
        bad = ~np.isfinite(values)
        if bad.any():
            k = self.i + int(np.argmax(bad))
            self.error(f"number {self.s[k][:40]!r} is not finite", self.t[k][1])
        out.extend(values.tolist())
        self.i = j
        return True

    def _number(self, tok):
        try:
            v = float(int(tok, 16)) if tok[:2].lower() == "0x" else float(tok)
        except OverflowError:                   # a hexadecimal number of hundreds of digits
            v = math.inf
        if not math.isfinite(v):
            self.error(f"number {shown(tok)} is not finite")
        return v


def _scalar(tok: str):
    if tok.startswith('"'):
        return tok[1:-1].replace('\\"', '"').replace("\\\\", "\\")
    if tok in ("TRUE", "FALSE"):
        return tok == "TRUE"
    if tok.lower() in ("nan", "inf", "-inf", "+inf", "infinity", "-infinity"):
        raise ValueError(tok)
    return tok


def parse_nodes(tokens: list[tuple[str, int]], source: str, defs: dict | None = None) -> list[Node]:
    """Every top-level node of ``tokens`` (a ``#VRML`` header is a comment): a sequence
    of nodes, or one bare MFNode list of them (``[ ... ]``, as a ``faceSceneGraph`` or
    ``faceDefTables`` value is written).  A bracket elsewhere between nodes (a stray
    ``]``, a second list) is an error naming its line: the scene text of a file and of
    the network is one grammar.  ``defs``: the DEF names seen so far (shared between
    calls: a later part of a document may ``USE`` a node of an earlier one), filled in."""
    p = _Parser(tokens, source)
    if defs is not None:
        p.defs = defs
    nodes = []
    listed = p.peek() == "["                    # a bare MFNode list (faceSceneGraph [ ... ])
    if listed:
        p.next()
    while p.peek() is not None:
        tok = p.peek()
        if tok == "]" and listed:
            p.next()
            if p.peek() is not None:
                p.error(f"unexpected {shown(p.peek())} after the list of nodes that ends at line {p.t[p.i - 1][1]}")
            return nodes
        if tok in ("[", "]"):
            p.error(f"unexpected {shown(tok)} between nodes" + (" (no '[' opens it)" if tok == "]" else
                                                            " (one list of nodes at most)"))
        try:
            n = p.node()
        except InputError:
            raise
        except ValueError as exc:
            p.error(f"value {exc} is not finite")
        if n is not None:
            nodes.append(n)
    if listed:
        p.error("the list of nodes ('[') is not closed")
    return nodes


# --------------------------------------------------------------------------- meshes

def walk_nodes(nodes: list):
    """Every node of a tree, depth first in document order, each once however often
    ``USE`` shares it (a generator: a search that finds what it wants stops there)."""
    stack = list(reversed(nodes))
    seen = set()
    while stack:
        n = stack.pop()
        if isinstance(n, list):
            stack.extend(reversed(n))
            continue
        if not isinstance(n, Node) or id(n) in seen:
            continue
        seen.add(id(n))
        yield n
        stack.extend(reversed([v for v in n.fields.values() if isinstance(v, (Node, list))]))


def has_face_set(nodes: list[Node]) -> bool:
    """Whether a node tree holds an ``IndexedFaceSet`` (a calibration mesh)."""
    return any(n.type == "IndexedFaceSet" for n in walk_nodes(nodes))


def _image_urls(nodes: list[Node]):
    for n in walk_nodes(nodes):
        if n.type == "ImageTexture":
            url = n.get("url")
            url = url[0] if isinstance(url, list) and url else url
            if isinstance(url, str):
                yield url


def first_image_url(nodes: list[Node]) -> str | None:
    """The first ``ImageTexture`` url in a node tree (depth first)."""
    return next(_image_urls(nodes), None)


def image_urls(nodes: list[Node]) -> list[str]:
    """Every ``ImageTexture`` url (first entry) of a node tree, once each, in order."""
    return list(dict.fromkeys(_image_urls(nodes)))


@dataclass
class TriangleMesh:
    """Triangles of one ``IndexedFaceSet`` in the root frame."""

    positions: np.ndarray                  # (N, 3)
    triangles: np.ndarray                  # (T, 3) into positions
    corner_uv: np.ndarray | None = None    # (T, 3, 2) texture coordinates per triangle corner
    image: str | None = None               # ImageTexture url (first entry), as written
    line: int = 0
    colors: np.ndarray | None = None       # (N, 3) sRGB 0..1 per point (a Color node, colorPerVertex)


_GROUPS = ("Group", "Transform", "Anchor", "Collision", "Billboard", "Switch", "LOD", "Inline")


def triangle_meshes(nodes: list[Node], source: str) -> list[TriangleMesh]:
    """Every ``IndexedFaceSet`` instance of the tree, in the root frame."""
    out = []
    for inst in face_set_instances(nodes, source):
        m = inst.mesh
        M = np.eye(4)
        for t in inst.transforms:
            M = M @ transform_matrix(t, source)
        p = m.positions @ M[:3, :3].T + M[:3, 3] if len(m.positions) else m.positions
        out.append(TriangleMesh(p, m.triangles, m.corner_uv, m.image, m.line))
    return out


@dataclass
class FaceSetInstance:
    """One place where an ``IndexedFaceSet`` is drawn: the face set, the Transforms
    above it (outermost first), its triangles in its own coordinates, and its
    appearance (``ImageTexture`` url, ``Material.diffuseColor``, sRGB 0..1)."""

    node: Node
    transforms: tuple[Node, ...]
    mesh: TriangleMesh
    color: tuple[float, float, float] | None = None


def face_set_instances(nodes: list[Node], source: str) -> list[FaceSetInstance]:
    """Walk the tree as a browser would (``Transform``, ``Group``, ``Shape``, ...) and
    return every ``IndexedFaceSet`` instance, its triangles read once per face set
    however often ``USE`` shares it."""
    _check_instancing(nodes, source)
    out: list[FaceSetInstance] = []
    meshes: dict[int, TriangleMesh] = {}

    def local(geo, image):
        key = (id(geo), image)
        if key not in meshes:
            meshes[key] = _face_set(geo, np.eye(4), image, source)
        return meshes[key]

    def walk(node, chain, image, color):
        if node is None or not isinstance(node, Node):
            return
        t = node.type
        if t == "Transform":
            transform_matrix(node, source)           # its fields are checked here
            chain = chain + (node,)
        if t == "Shape":
            app = node.get("appearance")
            img, col = image, color
            if isinstance(app, Node):
                tex = app.get("texture")
                if isinstance(tex, Node) and tex.type == "ImageTexture":
                    url = tex.get("url")
                    url = url[0] if isinstance(url, list) and url else url
                    if isinstance(url, str):
                        img = url
                mat = app.get("material")
                if isinstance(mat, Node) and mat.get("diffuseColor") is not None:
                    c = _vec(mat, "diffuseColor", 3, [0.8, 0.8, 0.8], source)
                    col = tuple(float(x) for x in np.clip(c, 0.0, 1.0))
            geo = node.get("geometry")
            if isinstance(geo, Node) and geo.type == "IndexedFaceSet":
                out.append(FaceSetInstance(geo, chain, local(geo, img), col))
            return
        if t == "IndexedFaceSet":
            out.append(FaceSetInstance(node, chain, local(node, image), color))
            return
        kids = []
        for key in ("children", "choice", "level"):
            v = node.get(key)
            if isinstance(v, list):
                kids += v
            elif isinstance(v, Node):
                kids.append(v)
        for k in kids:
            walk(k, chain, image, color)

    for n in nodes:
        walk(n, (), None, None)
    for inst in out:
        if inst.transforms and len(inst.mesh.positions):
            M = np.eye(4)
            for t in inst.transforms:
                M = M @ transform_matrix(t, source)
            world = np.abs(inst.mesh.positions @ M[:3, :3].T + M[:3, 3]).max(axis=1)
            if not np.all(world <= MAX_COORDINATE):     # (NaN too)
                k = int(np.argmax(~(world <= MAX_COORDINATE)))
                raise InputError(f"point {k} of the IndexedFaceSet{f' {inst.node.name}' if inst.node.name else ''} "
                                 f"is beyond +-{MAX_COORDINATE:g} after its Transforms (lines "
                                 f"{', '.join(str(t.line) for t in inst.transforms)})", source, inst.node.line)
    return out


def _check_instancing(nodes: list[Node], source: str) -> None:
    """Refuse a tree whose walk would instance too many nodes, triangles or vertices,
    or nest too deep (counted once per node, however often it is used: a graph of
    shared nodes can instance exponentially many nodes and shapes)."""
    memo: dict[int, tuple[int, int, int, int]] = {}

    def children(node: Node) -> list:
        if node.type == "IndexedFaceSet":
            return []
        if node.type == "Shape":
            return [node.get("geometry")]
        return [k for key in ("children", "choice", "level")
                for k in (node.get(key) if isinstance(node.get(key), list) else [node.get(key)])]

    def count(root) -> tuple[int, int, int, int]:
        """(node instances, triangles, depth, vertices) that walking ``root`` visits and
        makes; iterative, memoised per node."""
        if not isinstance(root, Node):
            return 0, 0, 0, 0
        stack = [(root, False)]
        while stack:
            node, ready = stack.pop()
            if id(node) in memo:
                continue
            kids = [k for k in children(node) if isinstance(k, Node)]
            if not ready:
                stack.append((node, True))
                stack.extend((k, False) for k in kids if id(k) not in memo)
                continue
            if node.type == "IndexedFaceSet":
                v = node.get("coordIndex")
                try:
                    index = np.asarray(v if isinstance(v, list) else [], dtype=np.float64)
                except (TypeError, ValueError):   # not numbers: the face set reports it
                    index = np.zeros(0)
                lengths = _polygon_runs(index)[1]
                coord = node.get("coord")
                points = coord.get("point") if isinstance(coord, Node) else None
                vertices = len(points) // 3 if isinstance(points, list) else 0
                memo[id(node)] = 1, int(np.maximum(lengths - 2, 0).sum()), 1, vertices        # a fan per polygon
            else:
                sub = [memo[id(k)] for k in kids]
                memo[id(node)] = (1 + sum(k[0] for k in sub), sum(k[1] for k in sub),
                                  1 + max((k[2] for k in sub), default=0), sum(k[3] for k in sub))
        return memo[id(root)]

    totals = [count(n) for n in nodes]
    first = next((n for n in nodes if isinstance(n, Node)), None)
    where = first.line if first is not None else None
    if max((t[2] for t in totals), default=0) > MAX_NESTING:
        raise InputError(f"the scene graph is nested more than {MAX_NESTING} deep (through USE)", source, where)
    if sum(t[0] for t in totals) > MAX_VRML_INSTANCES:
        raise InputError(f"the scene graph instances more than {MAX_VRML_INSTANCES:,} nodes "
                         "(shared USE nodes)", source, where)
    if sum(t[1] for t in totals) > MAX_MESH_TRIANGLES:
        raise InputError(f"the scene graph instances more than {MAX_MESH_TRIANGLES:,} triangles "
                         "(shared USE nodes)", source, where)
    if sum(t[3] for t in totals) > MAX_MESH_VERTICES:
        raise InputError(f"the scene graph instances more than {MAX_MESH_VERTICES:,} vertices "
                         "(shared USE nodes)", source, where)


def _vec(node: Node, key: str, n: int, default, source):
    v = node.get(key, default)
    arr = np.atleast_1d(np.asarray(v, dtype=object))
    try:
        arr = arr.astype(float)
    except (TypeError, ValueError):
        raise InputError(f"{node.type}.{key} must be {n} numbers", source, node.line) from None
    if arr.shape != (n,):
        raise InputError(f"{node.type}.{key} must be {n} numbers", source, node.line)
    return arr


def _rotation(axis_angle) -> np.ndarray:
    x, y, z, a = axis_angle
    n = math.sqrt(x * x + y * y + z * z)
    R = np.eye(4)
    if n < 1e-12 or a == 0:
        return R
    x, y, z = x / n, y / n, z / n
    c, s, C = math.cos(a), math.sin(a), 1 - math.cos(a)
    R[:3, :3] = [[c + x * x * C, x * y * C - z * s, x * z * C + y * s],
                 [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
                 [z * x * C - y * s, z * y * C + x * s, c + z * z * C]]
    return R


def transform_fields(node: Node, source) -> dict[str, np.ndarray]:
    """A ``Transform``'s fields (defaults filled in): ``translation``, ``center``,
    ``scale`` (3,), ``rotation``, ``scaleOrientation`` (4,: axis, angle in radians).
    Translations and centres are at most MAX_COORDINATE in magnitude, scale factors at
    most :data:`MAX_TRANSFORM_SCALE`."""
    f = {"translation": _vec(node, "translation", 3, [0, 0, 0], source),
         "center": _vec(node, "center", 3, [0, 0, 0], source),
         "rotation": _vec(node, "rotation", 4, [0, 0, 1, 0], source),
         "scaleOrientation": _vec(node, "scaleOrientation", 4, [0, 0, 1, 0], source),
         "scale": _vec(node, "scale", 3, [1, 1, 1], source)}
    for key, bound in (("translation", MAX_COORDINATE), ("center", MAX_COORDINATE), ("scale", MAX_TRANSFORM_SCALE),
                       ("rotation", MAX_COORDINATE), ("scaleOrientation", MAX_COORDINATE)):
        if np.abs(f[key]).max() > bound:
            raise InputError(f"{node.type}.{key} {' '.join(f'{v:g}' for v in f[key])} is beyond +-{bound:g}",
                             source, node.line)
    return f


def compose_transform(translation, center, rotation, scale_orientation, scale, rotation_matrix=None) -> np.ndarray:
    """VRML97's ``T * C * R * SR * S * -SR * -C`` (4, 4); ``rotation_matrix`` (3, 3)
    replaces ``R`` when given."""
    T = np.eye(4)
    T[:3, 3] = translation
    C = np.eye(4)
    C[:3, 3] = center
    R = _rotation(rotation)
    if rotation_matrix is not None:
        R[:3, :3] = rotation_matrix
    SR = _rotation(scale_orientation)
    S = np.diag([*np.asarray(scale, float), 1.0])
    Ci = np.eye(4)
    Ci[:3, 3] = -np.asarray(center, float)
    return T @ C @ R @ SR @ S @ SR.T @ Ci


def rotation_matrix(axis_angle) -> np.ndarray:
    """(3, 3) rotation of an SFRotation (axis x y z, angle in radians)."""
    return _rotation(axis_angle)[:3, :3]


def transform_matrix(node: Node, source) -> np.ndarray:
    """A ``Transform``'s (4, 4) matrix (VRML97)."""
    f = transform_fields(node, source)
    return compose_transform(f["translation"], f["center"], f["rotation"], f["scaleOrientation"], f["scale"])



def _points(node, key, n, owner, source) -> np.ndarray:
    sub = owner.get(key)
    if sub is None:
        return np.zeros((0, n))
    if not isinstance(sub, Node):
        raise InputError(f"IndexedFaceSet.{key} must be a node", source, owner.line)
    pts = sub.get("point", [])
    pts = [pts] if isinstance(pts, float) else pts
    if not isinstance(pts, list) or not all(isinstance(v, float) for v in pts):
        raise InputError(f"{sub.type}.point must hold numbers", source, sub.line)
    if len(pts) % n:
        raise InputError(f"{sub.type}.point holds {len(pts)} numbers, not a multiple of {n}", source, sub.line)
    out = np.asarray(pts, float).reshape(-1, n)
    if len(out) and np.abs(out).max() > MAX_COORDINATE:
        k = int(np.argmax(np.abs(out).max(axis=1)))
        raise InputError(f"{sub.type}.point {k} ({' '.join(f'{v:g}' for v in out[k])}) has a coordinate beyond "
                         f"+-{MAX_COORDINATE:g}", source, sub.line)
    return out


def _index_list(owner, key, source) -> np.ndarray | None:
    v = owner.get(key)
    if v is None:
        return None
    v = [v] if isinstance(v, float) else v
    if not isinstance(v, list) or not all(isinstance(i, float) for i in v):
        raise InputError(f"IndexedFaceSet.{key} must hold integers", source, owner.line)
    a = np.asarray(v, np.float64)
    if not np.all(a == np.round(a)) or (len(a) and np.abs(a).max() > 2**53):
        raise InputError(f"IndexedFaceSet.{key} must hold integers", source, owner.line)
    return a.astype(np.int64)


def _polygon_runs(index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and length of each polygon of an index list (``-1`` ends a polygon; empty
    polygons are dropped)."""
    ends = np.flatnonzero(index < 0)
    bounds = np.r_[-1, ends, len(index)]
    starts, lengths = bounds[:-1] + 1, np.diff(bounds) - 1
    keep = lengths > 0
    return starts[keep], lengths[keep]


def _fans(index: np.ndarray, starts: np.ndarray, lengths: np.ndarray, reverse: bool) -> np.ndarray:
    """``(T, 3)`` fan triangles of the polygons ``index[starts[k]:starts[k] + lengths[k]]``,
    each one reversed first when ``reverse`` (``ccw FALSE``)."""
    if len(starts) == 0:
        return np.zeros((0, 3), np.int64)
    offset = np.arange(int(lengths.sum())) - np.repeat(np.cumsum(lengths) - lengths, lengths)
    if reverse:
        offset = np.repeat(lengths, lengths) - 1 - offset
    return fan_triangles(index[np.repeat(starts, lengths) + offset], lengths)


def _face_set(node: Node, M: np.ndarray, image, source) -> TriangleMesh:
    pos = _points(node, "coord", 3, node, source)
    uv = _points(node, "texCoord", 2, node, source)
    ci = _index_list(node, "coordIndex", source)
    ci = np.zeros(0, np.int64) if ci is None else ci
    ti = _index_list(node, "texCoordIndex", source)
    for key, index in (("coordIndex", ci), ("texCoordIndex", ti)):
        if index is not None and len(index) and index.min() < -1:
            raise InputError(f"{key} holds {int(index.min())}: an index is 0 or more, and -1 ends a polygon",
                             source, node.line)
    starts, lengths = _polygon_runs(ci)
    if ti is not None:
        tstarts, tlengths = _polygon_runs(ti)
        if not np.array_equal(lengths, tlengths):
            raise InputError("texCoordIndex does not match coordIndex polygon by polygon", source, node.line)
    over = np.flatnonzero(ci >= len(pos))
    if len(over):
        k = int(np.searchsorted(starts, over[0], side="right")) - 1
        raise InputError(f"coordIndex refers to point {int(ci[starts[k]:starts[k] + lengths[k]].max())} of "
                         f"{len(pos)}", source, node.line)
    tindex = ti if ti is not None else ci
    if len(uv):
        tover = np.flatnonzero(tindex >= len(uv))
        if len(tover):
            raise InputError(f"texture index {int(tindex.max())} is out of range ({len(uv)} coordinates)", source,
                             node.line)
    reverse = not node.get("ccw", True)
    tri = _fans(ci, starts, lengths, reverse)
    tuv = _fans(tindex, tstarts if ti is not None else starts, lengths, reverse)
    p = pos @ M[:3, :3].T + M[:3, 3] if len(pos) else pos
    corner_uv = uv[tuv] if len(uv) and len(tri) else None
    return TriangleMesh(p, tri, corner_uv, image, node.line, _vertex_colors(node, len(pos), source))


def _vertex_colors(node: Node, n: int, source) -> np.ndarray | None:
    """A face set's ``Color`` per point (``colorPerVertex`` TRUE and no ``colorIndex``:
    one colour per coordinate), or None.  Colours per face or by ``colorIndex`` are not
    read: the face set then takes its ``Material``'s colour."""
    if not isinstance(node.get("color"), Node) or not node.get("colorPerVertex", True) \
            or node.get("colorIndex") not in (None, []):
        return None
    sub = node.get("color")
    c = sub.get("color", [])
    c = [c] if isinstance(c, float) else c
    if not isinstance(c, list) or not all(isinstance(v, float) for v in c) or len(c) % 3:
        raise InputError("Color.color must hold r g b triples", source, sub.line)
    colors = np.asarray(c, float).reshape(-1, 3)
    if len(colors) < n:
        raise InputError(f"Color.color holds {len(colors)} colours for {n} points", source, sub.line)
    return np.clip(np.nan_to_num(colors[:n]), 0.0, 1.0)
