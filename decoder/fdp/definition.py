"""Facial Definition Parameters: reading the three accepted forms into one model.

A :class:`FaceDefinition` holds the sender's feature points (any subset of the 84, in
the sender's own units, position and orientation), and - for the texture and calibration
modes of a later stage - texture coordinates, a texture image and a calibration mesh.

Accepted forms (:func:`read_fdp` tells them apart by their content):

1. **The MPEG-4 FDP node** in scene text (VRML97 / BIFS-text)::

       FDP {
         featurePointsCoord Coordinate { point [ x y z, x y z, ... ] }
         textureCoord TextureCoordinate { point [ u v, ... ] }
         faceSceneGraph [ ... ]
         useOrthoTexture FALSE
       }

   ``point`` lists the feature points in the standard's order (2.1, 2.2, ... 11.6).  An
   absent point is written with a coordinate below -9999 (for example
   ``-10000 -10000 -10000``); a list shorter than 84 leaves the rest absent.
   ``#VRML`` headers, comments, commas, ``DEF`` names and other nodes around the FDP are
   allowed; ``faceSceneGraph`` is kept as text for the texture/calibration stage.
2. **The feature-point text form**: one point per line, ``label x y z`` (more fields are
   ignored); ``#`` starts a comment; an optional first line that is not a point (the
   Visage header ``1.0 name 0 0 0 0 0 0``) is skipped, as are Visage's group 12 points
   and its ``NUL n`` / ``NLL n`` lip-contour sections.  An absent point is either left
   out or written with a coordinate below -9999.
3. **JSON**: ``{"feature_points": {"2.1": [x, y, z], ...}, "texture": {...},
   "calibration_mesh": "..."}``.  An absent point is left out or given as ``null``.

Errors (unknown or repeated labels, non-numbers, NaN, fewer than 4 usable points, all
points in one spot, malformed nodes) raise :class:`InputError` with the file and line.
"""
from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..face import tables
from ..limits import (MAX_COORDINATE, MAX_FDP_FILE_BYTES, MAX_LINE_CHARS, MAX_NESTING, MAX_TEXT_FDP_LINES,
                      MAX_XML_PROLOG_ITEMS)
from ..reading import read_input_file
from . import fat, vrml

__all__ = ["ABSENT_BELOW", "MAX_TEXT_FDP_LINES", "MAX_XML_PROLOG_ITEMS", "MIN_POINTS", "FaceDefinition",
           "decode_fdp_text", "load_references", "parse_fdp", "read_fdp"]

#: A coordinate below this marks an absent point (the Visage convention).
ABSENT_BELOW = -9999.0
#: Fewer usable points than this cannot define a similarity transform and a shape.
MIN_POINTS = 4


@dataclass
class FaceDefinition:
    """The sender's face: feature points (label -> xyz, sender's units), optionally
    texture coordinates (label -> uv), and what the FDP names, read by
    :func:`read_fdp` (or :func:`load_references`): the texture image's pixels and the
    calibration mesh (with its own texture's pixels when it is textured).  Labels are
    kept in the standard's spelling (``" 2.1"`` becomes ``"2.1"``)."""

    points: dict[str, np.ndarray]
    source: str = "<memory>"
    texture_coords: dict[str, np.ndarray] = field(default_factory=dict)
    texture_image: str | None = None         # the texture image's name (a path once read)
    calibration_mesh: str | None = None      # the calibration mesh's file name (JSON form)
    use_ortho_texture: bool = False
    scene_graph: str | None = None           # the faceSceneGraph text of an FDP node
    scene_nodes: list = field(default_factory=list)   # ... and its parsed nodes (vrml.Node)
    base_dir: str | None = None              # folder that relative file names refer to
    warnings: list[str] = field(default_factory=list)
    texture: np.ndarray | None = None        # (H, W, 3) uint8 pixels of texture_image, once read
    calibration: object = None               # the calibration Surface, once read
    calibration_texture: np.ndarray | None = None   # (H, W, 3) uint8 pixels of its texture, once read
    face_tables: tuple = ()                  # fat.AnimationTable s: a substitute model's Face Animation Tables
    tables_text: str | None = None           # the faceDefTables field as scene text
    look: object = None                      # face.proxies.Look: hair, brows, lashes (JSON "look"), or None
    scene_defs: dict = field(default_factory=dict)  # DEF name -> vrml.Node of faceSceneGraph
    scene_images: dict = field(default_factory=dict)  # ImageTexture url -> (H, W, 3) uint8 pixels, once read
    fit: object = None                       # fat.InterpolationTable: the Face Interpolation Table
    scene_graph_file: str | None = None      # JSON form: the face scene graph's file name
    tables_json: list | None = None          # JSON form: "face_def_tables", read with the scene graph

    def __post_init__(self):
        for name in ("points", "texture_coords"):
            canonical: dict[str, np.ndarray] = {}
            for label, value in getattr(self, name).items():
                try:
                    key = tables.feature_point(str(label)).label
                except KeyError:
                    raise InputError(f"unknown feature point {str(label)[:40]!r}", self.source) from None
                if key in canonical:
                    raise InputError(f"feature point {key} is given twice", self.source)
                canonical[key] = value
            setattr(self, name, canonical)

    @property
    def is_substitute(self) -> bool:
        """The FDP brings its own face (a scene graph with Face Animation Tables) to
        animate instead of the generic head."""
        return bool(self.face_tables)

    def has_calibration_mesh(self) -> bool:
        if self.is_substitute:
            return False                         # its scene graph is the face itself
        return self.calibration is not None or bool(self.calibration_mesh) or vrml.has_face_set(self.scene_nodes)

    def calibration_surface(self):
        """The calibration mesh (a :class:`~.surface.Surface` in the FDP's frame): the one
        read from the file it names, or the ``faceSceneGraph``'s; None without one.  No
        file is opened here: :func:`read_fdp` has read it."""
        from .surface import surface_from_vrml

        if self.calibration is not None:
            return self.calibration
        if self.is_substitute:
            return None
        if self.calibration_mesh:
            raise InputError(f"the calibration mesh {self.calibration_mesh} has not been read "
                             "(read_fdp or load_references reads it)", self.source)
        if vrml.has_face_set(self.scene_nodes):
            self.calibration = surface_from_vrml(self.scene_nodes, self.source, self.base_dir)
            return self.calibration
        return None

    def texture_pixels(self) -> np.ndarray:
        """The texture image's pixels (read with the FDP)."""
        if self.texture is None:
            if not self.texture_image:
                raise InputError("the FDP has texture coordinates but no texture image "
                                 "(an ImageTexture in faceSceneGraph, or \"texture\": {\"image\": ...})", self.source)
            raise InputError(f"the texture image {self.texture_image} has not been read "
                             "(read_fdp or load_references reads it)", self.source)
        return self.texture

    def labels(self) -> list[str]:
        order = tables.feature_point_labels()
        return sorted(self.points, key=order.index)

    def array(self) -> tuple[list[str], np.ndarray]:
        labels = self.labels()
        return labels, np.asarray([self.points[k] for k in labels], np.float64).reshape(-1, 3)


def read_fdp(path: str | os.PathLike) -> FaceDefinition:
    """Read an FDP file and everything it names (texture image, calibration mesh), so
    that the result is complete: personalisation opens no file."""
    path = os.fspath(path)
    data = read_input_file(path, "FDP file", MAX_FDP_FILE_BYTES)
    fdp = parse_fdp(decode_fdp_text(data, path), path)
    base = os.path.dirname(os.path.abspath(path))
    fdp.base_dir = base
    for attr in ("texture_image", "calibration_mesh"):
        ref = getattr(fdp, attr)
        if ref and not os.path.isabs(ref):
            setattr(fdp, attr, os.path.join(base, ref))
    load_references(fdp)
    return fdp


def load_references(fdp: FaceDefinition) -> FaceDefinition:
    """Read the files ``fdp`` names (relative names are relative to ``fdp.base_dir``, or
    the working folder): its calibration mesh, and the texture that will be used (the
    calibration mesh's own when it is textured, else the texture image, when there are
    texture coordinates).  Returns ``fdp``."""
    from .image_file import read_image
    from .surface import read_surface

    def where(name: str) -> str:
        return name if os.path.isabs(name) or not fdp.base_dir else os.path.join(fdp.base_dir, name)

    if fdp.scene_graph_file and not fdp.scene_nodes:
        _read_scene_graph(fdp, where(fdp.scene_graph_file))
    if fdp.is_substitute:
        for url in vrml.image_urls(fdp.scene_nodes):
            if url not in fdp.scene_images:
                fdp.scene_images[url] = read_image(where(url), "substitute model texture")
        return fdp
    if fdp.calibration is None and fdp.calibration_mesh:
        fdp.calibration = read_surface(where(fdp.calibration_mesh))
    surface = fdp.calibration_surface()
    if surface is not None and surface.textured:
        if fdp.calibration_texture is None:
            fdp.calibration_texture = read_image(surface.image, "calibration mesh texture")
    elif fdp.texture_coords and fdp.texture_image and fdp.texture is None:
        fdp.texture = read_image(where(fdp.texture_image))
    return fdp


def _read_scene_graph(fdp: FaceDefinition, path: str) -> None:
    """A JSON FDP's ``"face_scene_graph"`` file (VRML nodes with DEF names), and the
    tables of ``"face_def_tables"`` that refer to them."""
    data = read_input_file(path, "face scene graph", MAX_FDP_FILE_BYTES)
    try:
        text = data.decode("utf-8", errors="strict")
    except UnicodeDecodeError:
        raise InputError("not a text VRML file", path) from None
    tokens = vrml.tokenize(text, path)
    defs: dict = {}
    fdp.scene_nodes = vrml.parse_nodes(tokens, path, defs)
    fdp.scene_graph = " ".join(t for t, _ in tokens)
    fdp.scene_defs = defs
    if fdp.tables_json is not None:
        fdp.face_tables = fat.tables_from_json(fdp.tables_json, defs, fdp.scene_nodes, fdp.source)
        fdp.tables_text = fat.format_tables(fdp.face_tables)
        _check_scene(fdp)


#: byte-order marks (UTF-32 before UTF-16: FF FE 00 00 begins with FF FE), and the first
#: bytes of an XML document in UTF-16 without one (``<?`` or ``<x``)
_BOMS = ((b"\xff\xfe\x00\x00", "utf-32-le"), (b"\x00\x00\xfe\xff", "utf-32-be"), (b"\xff\xfe", "utf-16-le"),
         (b"\xfe\xff", "utf-16-be"), (b"\xef\xbb\xbf", "utf-8"))


def decode_fdp_text(data: bytes, source: str) -> str:
    """An FDP file's text: UTF-8 (invalid bytes replaced), or UTF-16 / UTF-32 when a
    byte-order mark says so (or, for UTF-16, an XML document's first ``<`` does).  NUL
    characters are refused: the file is binary."""
    encoding, skip = "utf-8", 0
    for bom, name in _BOMS:
        if data.startswith(bom):
            encoding, skip = name, len(bom)
            break
    else:
        if data[:2] == b"<\x00" and data[3:4] == b"\x00":
            encoding = "utf-16-le"
        elif data[:2] == b"\x00<" and data[2:3] == b"\x00":
            encoding = "utf-16-be"
    if encoding == "utf-8":
        if b"\x00" in data:
            raise InputError("not a text FDP file (binary data)", source)
        return data[skip:].decode("utf-8", errors="replace")
    try:
        text = data[skip:].decode(encoding)
    except UnicodeDecodeError as exc:
        raise InputError(f"not valid {encoding.upper()} text (byte {exc.start + skip})", source) from None
    if "\x00" in text:
        raise InputError("not a text FDP file (binary data)", source)
    return text


_XFDP = re.compile(r"<xfdp[\s/>]")
_XML_SPACE = re.compile(r"[ \t\r\n\ufeff]*")
_XML_NAME = re.compile(r"<([A-Za-z_:][\w.:-]*)")


def _xml_root(text: str) -> str | None:
    """The name of an XML document's root element, after its prolog (XML declaration,
    comments, processing instructions, a DOCTYPE with its internal subset, whitespace);
    None when it cannot be told within :data:`MAX_XML_PROLOG_ITEMS` items.  Linear: each
    item is skipped by one search in C."""
    i, n = 0, len(text)
    for _ in range(MAX_XML_PROLOG_ITEMS):
        i = _XML_SPACE.match(text, i).end()
        if not text.startswith("<", i):
            return None
        if text.startswith("<!--", i):
            j = text.find("-->", i + 4)
            i = -1 if j < 0 else j + 3
        elif text.startswith("<?", i):
            j = text.find("?>", i + 2)
            i = -1 if j < 0 else j + 2
        elif text.startswith("<!", i):
            gt = text.find(">", i)
            sq = text.find("[", i, gt if gt >= 0 else n)
            if sq >= 0:                              # a DOCTYPE's internal subset: [ ... ]>
                j = text.find("]", sq)
                gt = -1 if j < 0 else text.find(">", j)
            i = -1 if gt < 0 else gt + 1
        else:
            m = _XML_NAME.match(text, i)
            return m.group(1) if m else None
        if i < 0:
            return None
    return None


def _check_scene(fdp: FaceDefinition) -> None:
    """A substitute model's meshes are read once here, so that a bad one is refused when
    the FDP is read (file or network), not when it is first posed: every face set, its
    indices, and every vertex within MAX_COORDINATE in its own frame and after its
    Transforms (whose translations and scales are bounded too)."""
    if fdp.is_substitute:
        vrml.face_set_instances(fdp.scene_nodes, fdp.source)


def parse_fdp(text: str, source: str = "<string>") -> FaceDefinition:
    """An FDP in any of the three forms, from its text (no file is read: the texture
    image and calibration mesh it names are left to :func:`load_references`)."""
    text = text.removeprefix("\ufeff")          # a byte-order mark
    stripped = text.lstrip()
    if stripped.startswith("<"):
        root = _xml_root(stripped)
        if root == "xfdp" or (root is None and _XFDP.search(stripped)):
            raise InputError("this is Xface's XML FDP (<xfdp>), whose feature points are vertex indices into "
                             "Xface's own mesh: not supported; give the points as an MPEG-4 FDP node, as "
                             "feature-point text (label x y z) or as JSON", source, 1)
        raise InputError("an XML file is not one of the FDP forms (the MPEG-4 FDP node, feature-point text, "
                         "JSON)", source, 1)
    tokens = None
    if not stripped.startswith("{") and "FDP" in text:
        tokens = vrml.tokenize(text, source)        # the FDP node form: an FDP node in the scene text?
        if not vrml.node_starts(tokens, "FDP", first=True):
            tokens = None
    if stripped.startswith("{"):
        fdp = _parse_json(text, source)
    elif tokens is not None:
        fdp = _parse_vrml(tokens, source, "FIT" in text)
    else:
        fdp = _parse_text(text, source)
    _validate(fdp)
    return fdp


# --------------------------------------------------------------------------- checks

def _number(tok: str, what: str) -> float:
    try:
        v = float(tok)
    except ValueError:
        raise ValueError(f"{what} {vrml.shown(tok)} is not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"{what} {vrml.shown(tok)} is not finite")
    return v


def _check_label(label: str, seen: dict, source: str, line: int | None) -> str:
    """The standard spelling of ``label`` (``" 2.1"`` is ``"2.1"``); unknown and
    repeated labels are errors (a repeat in another spelling too)."""
    try:
        label = tables.feature_point(str(label)).label
    except KeyError:
        raise InputError(f"unknown feature point {str(label)[:40]!r}", source, line) from None
    if label in seen:
        first = f" (first at line {seen[label]})" if seen[label] is not None else ""
        raise InputError(f"feature point {label} is given twice{first}", source, line)
    seen[label] = line
    return label


def _validate(fdp: FaceDefinition) -> None:
    labels, pts = fdp.array()
    if len(pts) and np.abs(pts).max() > MAX_COORDINATE:
        k = int(np.argmax(np.abs(pts).max(axis=1)))
        raise InputError(f"feature point {labels[k]} has a coordinate beyond +-{MAX_COORDINATE:g}", fdp.source)
    if len(labels) < MIN_POINTS:
        raise InputError(f"only {len(labels)} usable feature points; at least {MIN_POINTS} are needed", fdp.source)
    spread = np.linalg.norm(pts - pts.mean(0), axis=1).max()
    if not spread > 1e-9 * max(1.0, np.abs(pts).max()):
        raise InputError("all feature points are in one place", fdp.source)
    # points must not all lie on one line (no orientation can be found)
    sv = np.linalg.svd(pts - pts.mean(0), compute_uv=False)
    if sv[1] <= 1e-9 * sv[0]:
        raise InputError("the feature points lie on one line", fdp.source)


# --------------------------------------------------------------------------- JSON

def _json_depth(text: str) -> tuple[int, int]:
    """The deepest nesting of arrays and objects outside strings, and the line where it
    is first reached (vectorised: linear in the text)."""
    data = np.frombuffer(text.encode("utf-8", "surrogatepass"), np.uint8)
    if len(data) == 0:
        return 0, 1
    # characters inside strings do not count: a quote that is not escaped toggles
    quote = data == ord('"')
    backslash = data == ord("\\")
    if backslash.any():
        # a quote is escaped by an odd run of backslashes right before it
        idx = np.flatnonzero(backslash)
        run_start = np.r_[True, np.diff(idx) > 1]
        starts = idx[run_start]
        lengths = np.diff(np.r_[np.flatnonzero(run_start), len(idx)])
        escaped = np.zeros(len(data), bool)
        odd = lengths % 2 == 1
        after = starts[odd] + lengths[odd]
        escaped[after[after < len(data)]] = True
        quote &= ~escaped
    inside = (np.cumsum(quote) - quote) % 2 == 1
    step = np.where(~inside & ((data == ord("[")) | (data == ord("{"))), 1, 0) - \
        np.where(~inside & ((data == ord("]")) | (data == ord("}"))), 1, 0)
    depth = np.cumsum(step)
    k = int(np.argmax(depth))
    return int(depth[k]), int(np.count_nonzero(data[:k] == 10)) + 1


def _unique_keys(pairs: list) -> dict:
    """A JSON object whose keys are all different (a key given twice is an error, not the
    last one silently winning)."""
    out: dict = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"the key {key[:40]!r} is given twice in one object")
        out[key] = value
    return out


def _reject_constant(name: str):
    raise ValueError(f"{name} is not a number JSON allows")


def _parse_json(text: str, source: str) -> FaceDefinition:
    depth, line = _json_depth(text)
    if depth > MAX_NESTING:
        raise InputError(f"arrays and objects are nested more than {MAX_NESTING} deep", source, line)
    try:
        # integers as floats: a number of thousands of digits is "not finite", not a
        # Python integer-conversion error
        doc = json.loads(text, parse_int=float, parse_constant=_reject_constant, object_pairs_hook=_unique_keys)
    except json.JSONDecodeError as exc:
        raise InputError(f"invalid JSON ({exc.msg})", source, exc.lineno, exc.colno) from None
    except (ValueError, RecursionError) as exc:
        raise InputError(f"invalid JSON ({exc})", source) from None
    if not isinstance(doc, dict) or not isinstance(doc.get("feature_points"), dict):
        raise InputError('JSON FDP must be an object with "feature_points": {"2.1": [x, y, z], ...}', source)
    points: dict[str, np.ndarray] = {}
    seen: dict = {}
    for label, value in doc["feature_points"].items():
        label = _check_label(label, seen, source, None)
        if value is None:
            continue
        if not (isinstance(value, (list, tuple)) and len(value) == 3):
            raise InputError(f"feature point {label} must be [x, y, z]", source)
        try:
            xyz = np.array([_number(str(c), f"feature point {label} coordinate") for c in value])
        except ValueError as exc:
            raise InputError(str(exc), source) from None
        if np.any(xyz < ABSENT_BELOW):
            continue
        points[label] = xyz
    fdp = FaceDefinition(points, source)
    tex = doc.get("texture")
    if tex is not None:
        if not isinstance(tex, dict):
            raise InputError('"texture" must be {"image": "face.png", "coords": {"2.1": [u, v], ...}}', source)
        image = tex.get("image")
        if image is not None and not isinstance(image, str):
            raise InputError('"texture"."image" must be a file name', source)
        fdp.texture_image = image
        coords = tex.get("coords") or {}
        if not isinstance(coords, dict):
            raise InputError('"texture"."coords" must be {"2.1": [u, v], ...}', source)
        seen_uv: dict = {}
        for label, uv in coords.items():
            label = _check_label(label, seen_uv, source, None)
            if uv is not None and not (isinstance(uv, (list, tuple)) and len(uv) == 2):
                raise InputError(f"texture coordinate of {label} must be [u, v]", source)
            if uv is None:
                continue
            try:
                fdp.texture_coords[label] = np.array([_number(str(c), "texture coordinate") for c in uv])
            except ValueError as exc:
                raise InputError(str(exc), source) from None
            if not np.all((fdp.texture_coords[label] >= 0.0) & (fdp.texture_coords[label] <= 1.0)):
                raise InputError(f"texture coordinate of feature point {label} {list(uv)} is outside [0, 1]", source)
        ortho = tex.get("orthographic", False)
        if not isinstance(ortho, bool):
            raise InputError('"texture"."orthographic" must be true or false', source)
        fdp.use_ortho_texture = ortho
    if doc.get("calibration_mesh") is not None:
        if not isinstance(doc["calibration_mesh"], str) or not doc["calibration_mesh"].strip():
            raise InputError('"calibration_mesh" must be a file name', source)
        fdp.calibration_mesh = doc["calibration_mesh"]
    if doc.get("face_scene_graph") is not None:
        if not isinstance(doc["face_scene_graph"], str) or not doc["face_scene_graph"].strip():
            raise InputError('"face_scene_graph" must be the file name of a VRML scene graph', source)
        if fdp.calibration_mesh:
            raise InputError('"face_scene_graph" (a substitute model) and "calibration_mesh" exclude each other',
                             source)
        fdp.scene_graph_file = doc["face_scene_graph"]
    if doc.get("face_def_tables") is not None:
        if fdp.scene_graph_file is None:
            raise InputError('"face_def_tables" animate a "face_scene_graph", which the FDP does not name', source)
        if not isinstance(doc["face_def_tables"], list):
            raise InputError('"face_def_tables" must be a list of tables', source)
        fdp.tables_json = doc["face_def_tables"]
    if doc.get("fit") is not None:
        fdp.fit = fat.fit_from_json(doc["fit"], source)
    if doc.get("look") is not None:
        from ..face.proxies import look_from_spec

        try:
            fdp.look = look_from_spec(doc["look"])
        except ValueError as exc:
            raise InputError(str(exc), source) from None
    return fdp


# --------------------------------------------------------------------------- text form

_LABEL = re.compile(r"^\d+\.\d+$")


def _parse_text(text: str, source: str) -> FaceDefinition:
    points: dict[str, np.ndarray] = {}
    seen: dict = {}
    warnings: list[str] = []
    skip = 0
    first = True
    text = text.replace("\r\n", "\n").replace("\r", "\n")
    if text.count("\n") >= MAX_TEXT_FDP_LINES:
        raise InputError(f"more than {MAX_TEXT_FDP_LINES:,} lines: not a feature-point text (84 points and a few "
                         "sections)", source, MAX_TEXT_FDP_LINES + 1)
    lines = text.split("\n")
    for lineno, raw in enumerate(lines, 1):
        if len(raw) > MAX_LINE_CHARS:
            raise InputError(f"line of {len(raw):,} characters; at most {MAX_LINE_CHARS:,} are accepted", source,
                             lineno)
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        toks = line.split()
        if skip:
            skip -= 1
            continue
        if toks[0] in ("NUL", "NLL"):           # Visage lip-contour sections: skip them
            if len(toks) < 2 or not (toks[1].isascii() and toks[1].isdigit()) or len(toks[1]) > 9:
                raise InputError(f"{toks[0]} needs a count of lines", source, lineno)
            skip = int(toks[1])
            section = (toks[0], lineno)
            continue
        is_point = bool(_LABEL.match(toks[0])) and len(toks) >= 4
        if first and not (is_point and toks[0] in tables.feature_point_labels()):
            first = False                       # a header line (e.g. "1.0 name 0 0 0 0 0 0")
            continue
        first = False
        if not _LABEL.match(toks[0]):
            raise InputError(f"expected 'label x y z', got {line[:40]!r}", source, lineno)
        if toks[0].startswith("12."):
            if not warnings:
                warnings.append("Visage group 12 points are not MPEG-4 feature points: ignored")
            continue
        if len(toks) < 4:
            raise InputError(f"feature point {toks[0]} needs x y z", source, lineno)
        label = _check_label(toks[0], seen, source, lineno)
        try:
            xyz = np.array([_number(t, f"feature point {label} coordinate") for t in toks[1:4]])
        except ValueError as exc:
            raise InputError(str(exc), source, lineno) from None
        if np.any(xyz < ABSENT_BELOW):
            continue
        points[label] = xyz
    if skip:
        raise InputError(f"the {section[0]} section of line {section[1]} runs past the end of the file ({skip} lines "
                         "missing)", source, section[1])
    return FaceDefinition(points, source, warnings=warnings)


# --------------------------------------------------------------------------- VRML / BIFS-text

class _Tokens:
    def __init__(self, toks: list, source: str):
        self.toks = toks
        self.i = 0
        self.source = source

    def peek(self):
        return self.toks[self.i][0] if self.i < len(self.toks) else None

    def line(self):
        return self.toks[min(self.i, len(self.toks) - 1)][1] if self.toks else 1

    def next(self):
        if self.i >= len(self.toks):
            raise InputError("unexpected end of the FDP node", self.source, self.line())
        tok = self.toks[self.i][0]
        self.i += 1
        return tok

    def expect(self, tok):
        got = self.next()
        if got != tok:
            raise InputError(f"expected {vrml.shown(tok)}, got {vrml.shown(got)}", self.source, self.toks[self.i - 1][1])

    def skip_value(self):
        """Skip one field value: a node (``DEF name`` first, or ``USE name``), a
        ``[ list ]``, or a single token."""
        tok = self.next()
        if tok in ("DEF", "USE"):
            self.next()                        # the name
            if tok == "USE":
                return
            tok = self.next()                  # the node's type
        if tok in ("{", "["):
            depth, close = 1, "}" if tok == "{" else "]"
            opened = tok
            toks, i, n = self.toks, self.i, len(self.toks)
            while depth and i < n:             # (a scene graph is millions of tokens: no calls)
                t = toks[i][0]
                i += 1
                if t == opened:
                    depth += 1
                elif t == close:
                    depth -= 1
            self.i = i
            if depth:
                raise InputError("unexpected end of the FDP node", self.source, self.line())
            return
        if self.peek() == "{":                 # NodeName { ... }
            self.skip_value()


#: words that are no field name (a node after a faceSceneGraph list's "]" is not a field)
_KEYWORDS = frozenset(("DEF", "USE", "NULL", "TRUE", "FALSE", "ROUTE", "PROTO", "EXTERNPROTO", "IS", "TO"))


def _parse_vrml(tokens: list, source: str, has_fit: bool = True) -> FaceDefinition:
    tk = _Tokens(tokens, source)
    # find the FDP node
    found = vrml.node_starts(tokens, "FDP", first=True)
    if not found:
        raise InputError("no FDP node found", source)
    tk.i = found[0] + 1
    tk.expect("{")
    coords, tex = None, None
    scene_tokens = table_tokens = None
    fdp = FaceDefinition({}, source)
    while True:
        name = tk.next()
        line = tk.toks[tk.i - 1][1]
        if name == "}":
            break
        if name in ("featurePointsCoord", "textureCoord"):
            if tk.peek() == "NULL":
                tk.next()
                continue
            if tk.peek() == "DEF":
                tk.next()
                tk.next()
            node = tk.next()
            want = "Coordinate" if name == "featurePointsCoord" else "TextureCoordinate"
            if node == "USE":
                raise InputError(f"{name} USE ... is not supported: write the {want} node there", source, line)
            if node != want:
                raise InputError(f"{name} must be a {want} node, got {vrml.shown(node)}", source, line)
            tk.expect("{")
            values = None
            while True:
                field = tk.next()
                if field == "}":
                    break
                if field != "point":
                    tk.skip_value()
                    continue
                tk.expect("[")
                values, value_lines = [], []
                while tk.peek() != "]":
                    t = tk.next()
                    try:
                        values.append(_number(t, "coordinate"))
                    except ValueError as exc:
                        raise InputError(str(exc), source, tk.toks[tk.i - 1][1]) from None
                    value_lines.append(tk.toks[tk.i - 1][1])
                    if len(values) > 84 * 3:
                        raise InputError(f"{name} lists more than 84 points; the FDP has 84 feature points",
                                         source, line)
                tk.next()
            n = 3 if name == "featurePointsCoord" else 2
            if values is None:
                values = []
            if len(values) % n:
                raise InputError(f"{name} holds {len(values)} numbers, not a multiple of {n}", source, line)
            arr = np.asarray(values).reshape(-1, n)
            if len(arr) > 84:
                raise InputError(f"{name} lists {len(arr)} points; the FDP has 84 feature points", source, line)
            if name == "featurePointsCoord":
                coords = arr
            else:
                tex = arr
                for k, uv in enumerate(arr):
                    if np.all(uv >= ABSENT_BELOW) and not np.all((uv >= 0.0) & (uv <= 1.0)):
                        raise InputError(f"texture coordinate of feature point {tables.feature_point_labels()[k]} "
                                         f"({uv[0]:g}, {uv[1]:g}) is outside [0, 1]", source, value_lines[2 * k])
        elif name == "useOrthoTexture":
            val = tk.next()
            if val not in ("TRUE", "FALSE"):
                raise InputError(f"useOrthoTexture must be TRUE or FALSE, got {vrml.shown(val)}", source, line)
            fdp.use_ortho_texture = val == "TRUE"
        elif name == "faceSceneGraph":
            start = tk.i
            tk.skip_value()
            scene_tokens = tk.toks[start:tk.i]
        elif name == "faceDefTables":
            start = tk.i
            tk.skip_value()
            table_tokens = tk.toks[start:tk.i]
        elif re.match(r"^[A-Za-z_][A-Za-z0-9_]*$", name) and name not in _KEYWORDS:
            tk.skip_value()                      # other fields (featurePointsList, ...)
        else:
            raise InputError(f"unexpected {vrml.shown(name)} in the FDP node", source, line)
    defs: dict = {}
    if scene_tokens is not None:
        # the scene graph first, whatever the order of the fields: the tables USE its DEFs
        fdp.scene_graph = " ".join(t for t, _ in scene_tokens)
        fdp.scene_nodes = vrml.parse_nodes(scene_tokens, source, defs)
        fdp.texture_image = vrml.first_image_url(fdp.scene_nodes)
    if table_tokens is not None:
        if scene_tokens is None:
            raise InputError("the FDP node has faceDefTables but no faceSceneGraph for them to animate", source,
                             table_tokens[0][1] if table_tokens else None)
        fdp.tables_text = " ".join(t for t, _ in table_tokens)
        value = vrml.parse_nodes(table_tokens, source, dict(defs))
        fdp.face_tables = fat.read_tables(value, fdp.scene_nodes, source)
        fdp.scene_defs = dict(defs)
        _check_scene(fdp)
    fdp.fit = _find_fit(tk, source) if has_fit else None
    labels = tables.feature_point_labels()
    if coords is None:
        raise InputError("the FDP node has no featurePointsCoord", source)
    for k, xyz in enumerate(coords):
        if np.all(xyz >= ABSENT_BELOW):
            fdp.points[labels[k]] = xyz
    if tex is not None:
        for k, uv in enumerate(tex):
            if np.all(uv >= ABSENT_BELOW):
                fdp.texture_coords[labels[k]] = uv
    return fdp


def _find_fit(tk: _Tokens, source: str):
    """The document's ``FIT`` node (in a ``Face`` node, or anywhere), or None."""
    toks = tk.toks
    found = vrml.node_starts(toks, "FIT")
    if not found:
        return None
    if len(found) > 1:
        raise InputError("the document has more than one FIT node", source, toks[found[1]][1])
    i = found[0]
    if i >= 2 and toks[i - 2][0] == "DEF":
        i -= 2
    tk.i = i
    tk.skip_value()
    nodes = vrml.parse_nodes(toks[i:tk.i], source)
    return fat.read_fit(nodes[0], source)


def format_fdp_json(fdp: FaceDefinition) -> str:
    doc = {"feature_points": {k: [float(c) for c in fdp.points[k]] for k in fdp.labels()}}
    return json.dumps(doc, indent=1) + "\n"


def format_fdp_vrml(fdp: FaceDefinition) -> str:
    """An FDP node in scene text (absent points as -10000); a substitute model's scene
    graph and Face Animation Tables go in it, and with a Face Interpolation Table the
    node is the ``fdp`` of a ``Face`` node whose ``fit`` holds it."""
    rows = []
    for label in tables.feature_point_labels():
        p = fdp.points.get(label)
        rows.append("      " + (" ".join(f"{c:.9g}" for c in p) if p is not None else "-10000 -10000 -10000")
                    + f",  # {label}")
    scene = ""
    if fdp.is_substitute:
        graph = fdp.scene_graph.strip()
        graph = graph if graph.startswith("[") else f"[ {graph} ]"
        scene = f"  faceSceneGraph {graph}\n  faceDefTables {fdp.tables_text}\n"
    node = ("FDP {\n  featurePointsCoord Coordinate {\n    point [\n" + "\n".join(rows)
            + "\n    ]\n  }\n" + scene + "  useOrthoTexture FALSE\n}\n")
    if fdp.fit is None:
        return "#VRML V2.0 utf8\n" + node
    return f"#VRML V2.0 utf8\nFace {{\n fdp {node} fit {fat.format_fit(fdp.fit)}\n}}\n"


def format_fdp_text(fdp: FaceDefinition) -> str:
    lines = ["# mpeg4face feature points: label x y z"]
    for label in tables.feature_point_labels():
        p = fdp.points.get(label)
        lines.append(f"{label} " + (" ".join(f"{c:.6g}" for c in p) if p is not None else "-10000 -10000 -10000"))
    return "\n".join(lines) + "\n"
