#!/usr/bin/env python3
"""Make ``samples/grace_hopper.json``: a photo FDP with few points, as a new user makes one.

The photo is the U.S. Navy's official portrait of Commodore Grace M. Hopper (1984, public
domain as a work of the U.S. federal government), 512x600.  Twenty-four feature points
were placed by eye on an enlarged crop (pixels below; "left" is the face's own left, the
image's right): the pupils, the eye corners, the brows (partly behind the glasses'
frame), the nose tip and base, the nostrils, the lips (corners, outer middles, their
contact), the chin and the jaw's corners.  Her hat hides the hairline and her glasses the
lids.  The 3-D points come from the same pixels as for the astronaut sample
(``make_texture_sample.feature_points_3d``).
"""
from __future__ import annotations

import json
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SIZE = (512, 600)

PIXELS = {
    "3.5": (305.0, 186.7), "3.6": (220.0, 190.0),
    "3.7": (326.7, 189.3), "3.11": (286.7, 190.0), "3.8": (240.0, 193.3), "3.12": (200.0, 192.7),
    "4.1": (281.7, 176.7), "4.3": (310.0, 170.0), "4.5": (346.7, 173.3),
    "4.2": (250.0, 178.3), "4.4": (216.7, 173.3), "4.6": (180.0, 180.0),
    "9.3": (266.7, 236.7), "9.15": (266.7, 246.7), "9.1": (286.7, 243.3), "9.2": (243.3, 245.0),
    "8.1": (266.7, 270.0), "8.2": (266.7, 286.7), "8.3": (303.3, 275.0), "8.4": (230.0, 276.7),
    "2.2": (266.7, 276.7),
    "2.1": (263.0, 330.0), "2.13": (336.7, 280.0), "2.14": (190.0, 283.3),
}


def main() -> int:
    sys.path.insert(0, ROOT)
    sys.path.insert(0, os.path.join(ROOT, "tools"))
    from make_texture_sample import feature_points_3d
    from mpeg4face.decoder.face.head import load_generic_head

    generic = load_generic_head().feature_point_positions()
    pts = feature_points_3d(generic, PIXELS, texture_only=(), close=())
    tex = {k: [round(x / SIZE[0], 5), round(1 - y / SIZE[1], 5)] for k, (x, y) in PIXELS.items()}
    doc = {"about": "Grace M. Hopper (U.S. Navy portrait, public domain): 24 feature points placed by eye "
                    "(tools/make_hopper_sample.py)",
           "feature_points": {k: [round(c, 3) for c in v] for k, v in pts.items()},
           "texture": {"image": "grace_hopper.jpg", "coords": tex},
           # her hair is under the hat: the photo gives no colour above the hairline, so
           # the look says it (white, as at her temples)
           "look": {"hair": "short02", "hair_color": "#d8d5cf"}}
    with open(os.path.join(ROOT, "samples", "grace_hopper.json"), "w") as fh:
        json.dump(doc, fh, indent=1)
        fh.write("\n")
    print("wrote samples/grace_hopper.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
