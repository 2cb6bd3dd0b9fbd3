"""Contact sheets: every viseme and expression of a head, rendered headless and labelled."""
from __future__ import annotations

import math

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from ..decoder.face import tables
from ..decoder.face.rig import FaceRig
from ..decoder.stream.high_level import expression_values, viseme_values
from .camera import Camera
from .offscreen import OffscreenRenderer
from .scene import EyeState

LABEL_HEIGHT = 22
COLUMNS = 8


def face_camera(rig: FaceRig, fov_y_deg: float = 20.0) -> Camera:
    """A front camera framed on the face: from below the chin (2.1) to above the brows
    (4.1/4.2), where visemes and expressions show."""
    fp = rig.head.feature_points.as_dict(rig.head.positions)
    chin = np.asarray(fp["2.1"], float)
    brow = (np.asarray(fp["4.1"], float) + np.asarray(fp["4.2"], float)) / 2
    centre = np.array([(chin[0] + brow[0]) / 2, 0.53 * chin[1] + 0.47 * brow[1], float(fp["9.3"][2])])
    half = abs(brow[1] - chin[1]) / 2 * 1.35
    distance = half / math.tan(math.radians(fov_y_deg) / 2)
    return Camera(target=tuple(float(c) for c in centre), distance=distance, fov_y_deg=fov_y_deg)


def gallery_items() -> list[tuple[str, str, np.ndarray]]:
    """``(group, label, fap values)`` for the 15 visemes (0 = none) and 7 expressions
    (0 = neutral; the others at full intensity)."""
    items = []
    for v in tables.visemes():
        items.append(("viseme", f"{v.number} {v.name}", viseme_values(v.number)))
    for e in tables.expressions():
        items.append(("expression", f"{e.number} {e.name}", expression_values(e.number, 63)))
    return items


def render_gallery(rig: FaceRig, tile: int = 192, samples: int = 4, ctx=None) -> np.ndarray:
    """The contact sheet as an ``(H, W, 3)`` uint8 image: visemes on the first rows,
    expressions on the next, each tile labelled with the standard's number and name."""
    items = gallery_items()
    visemes = [it for it in items if it[0] == "viseme"]
    expressions = [it for it in items if it[0] == "expression"]
    rows_v = math.ceil(len(visemes) / COLUMNS)
    rows_e = math.ceil(len(expressions) / COLUMNS)
    cell_h = tile + LABEL_HEIGHT
    sheet = Image.new("RGB", (COLUMNS * tile, (rows_v + rows_e) * cell_h), (24, 26, 30))
    draw = ImageDraw.Draw(sheet)
    font = ImageFont.load_default(size=max(11, tile // 14))
    renderer = OffscreenRenderer((tile, tile), samples=samples, head=rig.head, ctx=ctx)
    try:
        camera = face_camera(rig)
        placed = [(i // COLUMNS, i % COLUMNS, it) for i, it in enumerate(visemes)]
        placed += [(rows_v + i // COLUMNS, i % COLUMNS, it) for i, it in enumerate(expressions)]
        for row, col, (_, label, values) in placed:
            pose = rig.pose(values)
            img = renderer.render(positions=pose.positions, camera=camera, eyes=EyeState(*pose.pupil_scale))
            x, y = col * tile, row * cell_h
            sheet.paste(Image.fromarray(img), (x, y))
            draw.text((x + 6, y + tile + 3), label, font=font, fill=(235, 235, 235))
    finally:
        renderer.release()
    return np.asarray(sheet)


def render_identity_sheet(items: list, tile: int = 256, samples: int = 4, ctx=None) -> np.ndarray:
    """One sheet of heads: a row per ``(label, head, look)`` (a HeadModel and a
    ``decoder.face.proxies.Look``), the head from the front and at three-quarter, each
    wearing its look; ``(H, W, 3)`` uint8."""
    cell_h = tile + LABEL_HEIGHT
    sheet = Image.new("RGB", (2 * tile, len(items) * cell_h), (24, 26, 30))
    draw = ImageDraw.Draw(sheet)
    font = ImageFont.load_default(size=max(11, tile // 18))
    for row, (label, head, look) in enumerate(items):
        renderer = OffscreenRenderer((tile, tile), samples=samples, head=head, ctx=ctx, look=look)
        try:
            for col, view in enumerate(("front", "three-quarter")):
                img = renderer.render(view=view)
                sheet.paste(Image.fromarray(img), (col * tile, row * cell_h + LABEL_HEIGHT))
        finally:
            ctx = ctx or renderer.ctx
            renderer.release()
        draw.text((6, row * cell_h + 3), label, fill=(220, 222, 226), font=font)
    return np.asarray(sheet)
