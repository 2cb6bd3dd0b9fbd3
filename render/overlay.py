"""Feature-point overlay: the head rendered with every MPEG-4 feature point drawn and
labelled, so that a person can check where each point sits.

The sheet has four panels: front view, left profile, and front close-ups of the mouth
and of the left eye.  Points hidden behind the surface in a panel (teeth, tongue, 7.1
inside the neck) are drawn as hollow rings; visible points as filled dots.  Colours
follow the feature-point groups.
"""
from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from ..decoder.face import tables
from .camera import Camera, frame_head
from .offscreen import OffscreenRenderer

GROUP_COLOURS = {
    2: (255, 80, 80), 3: (80, 200, 255), 4: (255, 200, 60), 5: (120, 255, 120), 6: (255, 120, 220),
    7: (255, 255, 255), 8: (255, 150, 60), 9: (190, 140, 255), 10: (60, 255, 210), 11: (230, 230, 120),
}


def _panels(head, panel: int):
    pos = head.positions
    fp = head.feature_point_positions()
    mouth = np.mean([fp[k] for k in ("8.3", "8.4", "8.1", "8.2")], axis=0)
    eye = fp["3.5"]
    return [
        ("front", frame_head(pos, "front"), None),
        ("left profile", frame_head(pos, "left"), None),
        ("mouth, front", Camera(tuple(mouth), 2.6, 0.0, 0.0, 13.0), ("2.", "8.", "9.8", "9.9", "9.10", "9.11", "6.")),
        ("left eye, front", Camera(tuple(eye + (0.0, 0.06, 0.0)), 2.6, 0.0, 0.0, 10.0), ("3.", "4.")),
    ]


def feature_point_sheet(renderer: OffscreenRenderer, labels_only: tuple[str, ...] | None = None) -> np.ndarray:
    """Render the four-panel sheet; returns an RGB uint8 array."""
    head = renderer.head
    w, h = renderer.size
    fp = head.feature_point_positions()
    names = tables.feature_point_labels()
    pts = np.asarray([fp[k] for k in names])
    font = ImageFont.load_default(size=max(10, w // 60))
    title_font = ImageFont.load_default(size=max(12, w // 40))
    tiles = []
    for title, cam, prefixes in _panels(head, w):
        rgb = renderer.render(camera=cam)
        depth = renderer.read_depth()
        img = Image.fromarray(np.ascontiguousarray(rgb))
        draw = ImageDraw.Draw(img)
        proj = cam.project(pts, (w, h))
        r = max(3, w // 170)
        for name, (x, y, z) in zip(names, proj):
            if prefixes and not any(name == p or name.startswith(p) for p in prefixes):
                continue
            if not (0 <= x < w and 0 <= y < h):
                continue
            visible = z <= depth[int(y), int(x)] + 2e-4
            col = GROUP_COLOURS[tables.feature_point(name).group]
            box = (x - r, y - r, x + r, y + r)
            if visible:
                draw.ellipse(box, fill=col, outline=(0, 0, 0))
            else:
                draw.ellipse(box, outline=col, width=2)
            draw.text((x + r + 1, y - r - 1), name, fill=col, font=font, stroke_width=2, stroke_fill=(0, 0, 0))
        draw.text((8, 6), title, fill=(255, 255, 255), font=title_font, stroke_width=2, stroke_fill=(0, 0, 0))
        tiles.append(np.asarray(img))
    top = np.concatenate(tiles[:2], axis=1)
    bottom = np.concatenate(tiles[2:], axis=1)
    sheet = np.concatenate([top, bottom], axis=0)
    return sheet
