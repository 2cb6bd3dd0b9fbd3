"""Reading texture images (PNG, JPEG, ... through Pillow) into plain arrays."""
from __future__ import annotations

import io
import os
import warnings

import numpy as np

from ..errors import InputError
from ..limits import MAX_IMAGE_FILE_BYTES, MAX_IMAGE_SIDE
from ..reading import read_input_file

__all__ = ["read_image", "decode_image", "MAX_SIDE"]

#: Larger images are refused (a face texture needs far less; this guards memory).
MAX_SIDE = MAX_IMAGE_SIDE
#: the formats a texture may come in (Pillow's other decoders are not exposed to
#: hostile files: some call external programs, some print to the terminal)
IMAGE_FORMATS = ("PNG", "JPEG", "BMP", "WEBP", "PPM")


def read_image(path: str | os.PathLike, what: str = "texture image") -> np.ndarray:
    """``(H, W, 3)`` uint8 sRGB pixels, row 0 at the top.  Bad files raise
    :class:`InputError` naming the file."""
    path = os.fspath(path)
    if os.path.isdir(path):
        raise InputError(f"{what} is a folder, not an image", path)
    return decode_image(read_input_file(path, what, MAX_IMAGE_FILE_BYTES), path, what)


def decode_image(data: bytes, source: str, what: str = "texture image", max_pixels: int | None = None) -> np.ndarray:
    """The same from an image file's bytes (read from a file or a network message).
    ``max_pixels``: refuse an image of more pixels (width x height), read from its
    header before any pixel is decoded (the network's pixel budget)."""
    from PIL import Image, UnidentifiedImageError

    path = source
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            with Image.open(io.BytesIO(data), formats=IMAGE_FORMATS) as im:
                w, h = im.size
                if max(w, h) > MAX_SIDE:
                    raise InputError(f"{what} is {w}x{h} pixels; at most {MAX_SIDE} per side are accepted", path)
                if max_pixels is not None and w * h > max_pixels:
                    side = int(max_pixels ** 0.5)
                    raise InputError(f"{what} is {w}x{h} pixels; at most {max_pixels:,} ({side}x{side}) are "
                                     "accepted from the network", path)
                if min(w, h) < 8:
                    raise InputError(f"{what} is only {w}x{h} pixels", path)
                if im.mode.startswith("I") or im.mode == "F":
                    # 16-bit and float greyscale: Pillow's RGB conversion would clip at 255
                    g = np.asarray(im, dtype=np.float64)
                    if im.mode.startswith("I;16") or (im.mode == "I" and g.max(initial=0) > 255):
                        g = g / 257.0
                    elif im.mode == "F" and g.max(initial=0) <= 1.0:
                        g = g * 255.0
                    g = np.clip(np.nan_to_num(g), 0, 255).round().astype(np.uint8)
                    rgb = np.repeat(g[..., None], 3, axis=2)
                else:
                    rgb = np.asarray(im.convert("RGB"), dtype=np.uint8)
    except InputError:
        raise
    except (UnidentifiedImageError, Image.DecompressionBombError, Image.DecompressionBombWarning):
        raise InputError(f"{what} is not an image this player reads (PNG, JPEG, BMP, WebP or PPM)", path) from None
    except Exception as exc:           # Pillow's decoders on hostile data: any failure is a bad image
        raise InputError(f"{what} cannot be decoded ({str(exc)[:200] or type(exc).__name__})", path) from None
    return np.ascontiguousarray(rgb)
