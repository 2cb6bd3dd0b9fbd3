#!/usr/bin/env python3
"""Re-render the reference images the GL tests compare against (tests/data/*.png).

Run after an intended change of the look (shaders, materials, head data), then look at
the images before committing them.
"""
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests"))

from mpeg4face.render.image_io import save_png  # noqa: E402
from mpeg4face.render.offscreen import OffscreenRenderer  # noqa: E402

REFERENCES = {"neutral_front_256.png": "front", "neutral_three-quarter_256.png": "three-quarter"}


def main():
    r = OffscreenRenderer((256, 256), samples=4)
    for name, view in REFERENCES.items():
        path = os.path.join(ROOT, "tests", "data", name)
        save_png(path, r.render(view=view))
        print("wrote", path)


if __name__ == "__main__":
    main()
