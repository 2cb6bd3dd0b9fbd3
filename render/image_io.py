"""Writing images atomically (never a half-written PNG)."""
from __future__ import annotations

import os

import numpy as np
from PIL import Image

from ..decoder.atomic import atomic_output, check_writable


def save_png(path: str | os.PathLike, rgb: np.ndarray) -> None:
    """Write an ``(H, W, 3|4)`` uint8 array as PNG, atomically."""
    check_writable(path)
    img = Image.fromarray(np.ascontiguousarray(rgb))
    with atomic_output(path, "wb") as fh:
        img.save(fh, format="PNG", optimize=False, compress_level=6)
