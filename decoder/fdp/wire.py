"""An FDP as network bytes: a complete :class:`~.definition.FaceDefinition` (feature
points, texture coordinates and image, calibration mesh and its texture) packed into
one compressed blob, and read back through the same parsers and limits as files.

Layout (``docs/protocol.md``)::

    zlib( { kind u8 | length u32 big-endian | bytes } )
    kind 1  the FDP as JSON (feature_points, texture coords, orthographic): parse_fdp
    kind 2  the texture image (PNG): decode_image
    kind 3  the calibration mesh: vertices u32, triangles u32, textured u8,
            positions f64 x 3V, triangles u32 x 3T, [corner uv f32 x 6T]: check_surface
    kind 4  the calibration mesh's texture (PNG): decode_image
    kind 5  instead of kind 1, a substitute model: the FDP as VRML text (feature points,
            faceSceneGraph, faceDefTables, and the FIT in a Face node): parse_fdp
    kind 6  the substitute model's ImageTextures: count u16, then for each
            url length u16 | url UTF-8 | PNG length u32 | PNG: decode_image

A Face Interpolation Table of an FDP sent as JSON travels in it as ``"fit"``, the look
(hair, brows, lashes) as ``"look"``.  Every
declared length and count is checked against :mod:`..limits` before anything is
allocated; the blob inflates to at most :data:`~..limits.MAX_FDP_WIRE_BYTES`.
"""
from __future__ import annotations

import io
import json
import struct
import zlib

import numpy as np

from ..errors import InputError
from ..limits import (
    MAX_FDP_FILE_BYTES,
    MAX_FDP_WIRE_BYTES,
    MAX_IMAGE_FILE_BYTES,
    MAX_MESH_TRIANGLES,
    MAX_MESH_VERTICES,
    MAX_SCENE_IMAGES,
    MAX_WIRE_IMAGE_PIXELS,
)
from . import fat, vrml
from .definition import FaceDefinition, format_fdp_vrml, parse_fdp

__all__ = ["pack_fdp", "unpack_fdp"]

FDP_JSON, TEXTURE, CALIBRATION_MESH, CALIBRATION_TEXTURE, FDP_SCENE, SCENE_IMAGES = 1, 2, 3, 4, 5, 6
_PART_LIMITS = {FDP_JSON: MAX_FDP_FILE_BYTES, TEXTURE: MAX_IMAGE_FILE_BYTES,
                CALIBRATION_MESH: 9 + 24 * MAX_MESH_VERTICES + 36 * MAX_MESH_TRIANGLES,
                CALIBRATION_TEXTURE: MAX_IMAGE_FILE_BYTES, FDP_SCENE: MAX_FDP_FILE_BYTES,
                SCENE_IMAGES: MAX_FDP_WIRE_BYTES}


def _png(pixels: np.ndarray) -> bytes:
    from PIL import Image

    out = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(pixels, np.uint8)).save(out, format="PNG", compress_level=6)
    return out.getvalue()


def pack_fdp(fdp: FaceDefinition) -> bytes:
    """The FDP as one compressed blob (what the session header carries)."""
    if fdp.is_substitute:
        parts = [(FDP_SCENE, format_fdp_vrml(fdp).encode("utf-8"))]
        urls = list(vrml.image_urls(fdp.scene_nodes))
        if urls:
            pics = [b"".join((struct.pack(">H", len(u.encode())), u.encode(),
                              struct.pack(">I", len(png := _png(fdp.scene_images[u]))), png)) for u in urls]
            parts.append((SCENE_IMAGES, struct.pack(">H", len(urls)) + b"".join(pics)))
        raw = b"".join(struct.pack(">BI", kind, len(data)) + data for kind, data in parts)
        return zlib.compress(raw, 6)
    doc: dict = {"feature_points": {k: [float(c) for c in fdp.points[k]] for k in fdp.labels()}}
    if fdp.fit is not None:
        doc["fit"] = fat.fit_to_json(fdp.fit)
    if fdp.look is not None:
        from ..face.proxies import look_to_spec

        doc["look"] = look_to_spec(fdp.look)
    if fdp.texture_coords:
        doc["texture"] = {"coords": {k: [float(c) for c in v] for k, v in fdp.texture_coords.items()},
                          "orthographic": bool(fdp.use_ortho_texture)}
    parts = [(FDP_JSON, json.dumps(doc, separators=(",", ":")).encode())]
    if fdp.texture is not None:
        parts.append((TEXTURE, _png(fdp.texture)))
    surface = fdp.calibration_surface()
    if surface is not None:
        uv = surface.corner_uv if surface.textured and fdp.calibration_texture is not None else None
        mesh = [struct.pack(">IIB", len(surface.positions), len(surface.triangles), uv is not None),
                np.asarray(surface.positions, ">f8").tobytes(), np.asarray(surface.triangles, ">u4").tobytes()]
        if uv is not None:
            mesh.append(np.asarray(uv, ">f4").tobytes())
        parts.append((CALIBRATION_MESH, b"".join(mesh)))
        if uv is not None:
            parts.append((CALIBRATION_TEXTURE, _png(fdp.calibration_texture)))
    raw = b"".join(struct.pack(">BI", kind, len(data)) + data for kind, data in parts)
    return zlib.compress(raw, 6)


def _inflate(blob: bytes, source: str) -> bytes:
    d = zlib.decompressobj()
    try:
        raw = d.decompress(blob, MAX_FDP_WIRE_BYTES + 1)
    except zlib.error as exc:
        raise InputError(f"the FDP is not zlib data ({exc})", source) from None
    if len(raw) > MAX_FDP_WIRE_BYTES or d.unconsumed_tail:
        raise InputError(f"the FDP inflates beyond {MAX_FDP_WIRE_BYTES:,} bytes", source)
    if not d.eof:
        raise InputError("the FDP's zlib data is truncated", source)
    if d.unused_data:
        raise InputError("bytes after the FDP's zlib data", source)
    return raw


def _parse_part(data: bytes, begins: str, what: str, not_it: str, source: str) -> FaceDefinition:
    """A text part (UTF-8, starting with ``begins``) read by :func:`parse_fdp`."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{what} is not UTF-8", source) from None
    if not text.lstrip().startswith(begins):
        raise InputError(not_it, source)
    return parse_fdp(text, source)


def unpack_fdp(blob: bytes, source: str = "<network>",
               max_pixels: int | None = MAX_WIRE_IMAGE_PIXELS) -> FaceDefinition:
    """Read an FDP blob back into a complete :class:`FaceDefinition` (nothing is read
    from files).  A malformed or hostile blob raises :class:`InputError` naming
    ``source`` and the byte position in the inflated data.  ``max_pixels``: the pixel
    budget of each image in it, checked from the image's header (None: the file limit
    only)."""
    from .image_file import decode_image
    from .surface import Surface, check_surface

    raw = _inflate(bytes(blob), source)
    parts: dict[int, bytes] = {}
    pos = 0
    while pos < len(raw):
        if len(raw) - pos < 5:
            raise InputError("a truncated part header", source, offset=f"byte {pos}")
        kind, n = struct.unpack_from(">BI", raw, pos)
        if kind not in _PART_LIMITS:
            raise InputError(f"unknown part kind {kind}", source, offset=f"byte {pos}")
        if kind in parts:
            raise InputError(f"part kind {kind} given twice", source, offset=f"byte {pos}")
        if n > _PART_LIMITS[kind]:
            raise InputError(f"a part of {n:,} bytes (at most {_PART_LIMITS[kind]:,} for kind {kind})", source,
                             offset=f"byte {pos}")
        if n > len(raw) - pos - 5:
            raise InputError(f"a part of {n:,} bytes runs past the end", source, offset=f"byte {pos}")
        parts[kind] = raw[pos + 5:pos + 5 + n]
        pos += 5 + n
    if FDP_SCENE in parts:
        return _unpack_substitute(parts, source, max_pixels)
    if SCENE_IMAGES in parts:
        raise InputError("substitute model images (part 6) without a substitute model (part 5)", source)
    if FDP_JSON not in parts:
        raise InputError("the FDP has no feature points (part 1)", source)
    fdp = _parse_part(parts[FDP_JSON], "{", "the FDP's JSON", "the FDP's part 1 is not a JSON object", source)
    if TEXTURE in parts:
        if not fdp.texture_coords:
            raise InputError("a texture image without texture coordinates", source)
        fdp.texture = decode_image(parts[TEXTURE], source, "texture image", max_pixels)
    elif fdp.texture_coords:
        raise InputError("texture coordinates without a texture image", source)
    if CALIBRATION_MESH in parts:
        m = parts[CALIBRATION_MESH]
        if len(m) < 9:
            raise InputError("a truncated calibration mesh", source)
        nv, nt, textured = struct.unpack_from(">IIB", m, 0)
        if nv > MAX_MESH_VERTICES or nt > MAX_MESH_TRIANGLES:
            raise InputError(f"a calibration mesh of {nv:,} vertices and {nt:,} triangles (at most "
                             f"{MAX_MESH_VERTICES:,} and {MAX_MESH_TRIANGLES:,})", source)
        if textured not in (0, 1):
            raise InputError("the calibration mesh's textured flag is not 0 or 1", source)
        need = 9 + 24 * nv + 12 * nt + (24 * nt if textured else 0)
        if len(m) != need:
            raise InputError(f"the calibration mesh holds {len(m):,} bytes, not the {need:,} its counts give",
                             source)
        p = np.frombuffer(m, ">f8", 3 * nv, 9).reshape(nv, 3).astype(np.float64)
        t = np.frombuffer(m, ">u4", 3 * nt, 9 + 24 * nv).reshape(nt, 3).astype(np.int64)
        uv = np.frombuffer(m, ">f4", 6 * nt, 9 + 24 * nv + 12 * nt).reshape(nt, 3, 2).astype(np.float64) \
            if textured else None
        if textured and CALIBRATION_TEXTURE not in parts:
            raise InputError("a textured calibration mesh without its texture image", source)
        fdp.calibration = check_surface(Surface(p, t, uv, "calibration texture" if textured else None, source))
        if textured:
            fdp.calibration_texture = decode_image(parts[CALIBRATION_TEXTURE], source, "calibration mesh texture",
                                                   max_pixels)
    elif CALIBRATION_TEXTURE in parts:
        raise InputError("a calibration texture without a calibration mesh", source)
    return fdp


def _unpack_substitute(parts: dict, source: str, max_pixels: int | None) -> FaceDefinition:
    """Parts 5 and 6: a substitute model and its images."""
    from .image_file import decode_image

    extra = sorted(set(parts) - {FDP_SCENE, SCENE_IMAGES})
    if extra:
        raise InputError(f"a substitute model (part 5) comes with parts {extra}: it carries its own mesh and "
                         "images (parts 5 and 6 only)", source)
    fdp = _parse_part(parts[FDP_SCENE], "#VRML", "the substitute model's VRML", "part 5 is not VRML text "
                      "(#VRML V2.0 utf8)", source)
    if not fdp.is_substitute:
        raise InputError("part 5 holds no substitute model (a faceSceneGraph with faceDefTables); other FDPs "
                         "travel as JSON (part 1)", source)
    blob = parts.get(SCENE_IMAGES, b"")
    images: dict = {}
    if blob:
        if len(blob) < 2:
            raise InputError("a truncated image list (part 6)", source)
        (n,) = struct.unpack_from(">H", blob, 0)
        if n > MAX_SCENE_IMAGES:
            raise InputError(f"{n} substitute model images (at most {MAX_SCENE_IMAGES})", source)
        pos = 2
        for k in range(n):
            where = f"part 6, image {k + 1}"
            if len(blob) - pos < 2:
                raise InputError("a truncated image list", source, offset=where)
            (lu,) = struct.unpack_from(">H", blob, pos)
            if lu > len(blob) - pos - 2 - 4:
                raise InputError("an image url runs past the end", source, offset=where)
            try:
                url = blob[pos + 2:pos + 2 + lu].decode("utf-8")
            except UnicodeDecodeError:
                raise InputError("an image url is not UTF-8", source, offset=where) from None
            pos += 2 + lu
            (lp,) = struct.unpack_from(">I", blob, pos)
            if lp > min(MAX_IMAGE_FILE_BYTES, len(blob) - pos - 4):
                raise InputError(f"an image of {lp:,} bytes runs past the end or beyond "
                                 f"{MAX_IMAGE_FILE_BYTES:,}", source, offset=where)
            if url in images:
                raise InputError(f"image {url[:80]!r} given twice", source, offset=where)
            images[url] = decode_image(blob[pos + 4:pos + 4 + lp], source, "substitute model texture", max_pixels)
            pos += 4 + lp
        if pos != len(blob):
            raise InputError(f"{len(blob) - pos} bytes after the last image", source, offset="part 6")
    missing = [u for u in vrml.image_urls(fdp.scene_nodes) if u not in images]
    if missing:
        raise InputError(f"the substitute model's ImageTexture {missing[0][:80]!r} was not sent (part 6)", source)
    fdp.scene_images = images
    return fdp
