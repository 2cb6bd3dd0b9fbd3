#!/usr/bin/env python3
"""Re-render the reference images the GL tests compare against (tests/data/*.png).

Run after an intended change of the look (shaders, materials, head data), then look at
the images before committing them.
"""
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests"))

from mpeg4face.decoder.face.rig import generic_rig  # noqa: E402
from mpeg4face.decoder.stream.fap_file import read_fap  # noqa: E402
from mpeg4face.render.image_io import save_png  # noqa: E402
from mpeg4face.render.offscreen import OffscreenRenderer  # noqa: E402
from mpeg4face.render.scene import EyeState  # noqa: E402

REFERENCES = {"neutral_front_256.png": "front", "neutral_three-quarter_256.png": "three-quarter"}
#: FAP frames: reference name -> (sample, frame index, view)
FAP_REFERENCES = {"fap_smile_f40_256.png": ("smile", 40, "front"),
                  "fap_speech_f20_256.png": ("speech", 20, "three-quarter"),
                  "fap_blink_f17_256.png": ("blink", 17, "front"),
                  "fap_head_turn_f12_256.png": ("head_turn", 12, "front")}
#: photo-textured heads: reference name -> (FDP sample, view)
TEXTURED_REFERENCES = {"textured_astronaut_front_256.png": ("astronaut.json", "front"),
                       "textured_astronaut_three-quarter_256.png": ("astronaut.wrl", "three-quarter")}

#: the default look (hair, brows, lashes): reference name -> (sample or None, frame, view)
HAIR_REFERENCES = {"hair_neutral_three-quarter_256.png": (None, 0, "three-quarter"),
                   "hair_head_turn_f12_256.png": ("head_turn", 12, "front"),
                   "hair_blink_f17_256.png": ("blink", 17, "front")}

#: the viseme/expression contact sheet of the generic head
GALLERY_REFERENCE, GALLERY_TILE = "gallery_generic_96.png", 96


def main():
    r = OffscreenRenderer((256, 256), samples=4)
    for name, view in REFERENCES.items():
        path = os.path.join(ROOT, "tests", "data", name)
        save_png(path, r.render(view=view))
        print("wrote", path)
    for name, (sample, frame, view) in FAP_REFERENCES.items():
        path = os.path.join(ROOT, "tests", "data", name)
        save_png(path, render_fap_frame(r, sample, frame, view))
        print("wrote", path)
    r.release()
    r = hair_renderer()
    for name, (sample, frame, view) in HAIR_REFERENCES.items():
        path = os.path.join(ROOT, "tests", "data", name)
        save_png(path, render_fap_frame(r, sample, frame, view) if sample else r.render(view=view))
        print("wrote", path)
    r.release()
    for name, (sample, view) in TEXTURED_REFERENCES.items():
        path = os.path.join(ROOT, "tests", "data", name)
        save_png(path, render_textured(sample, view))
        print("wrote", path)
    from mpeg4face.render.gallery import render_gallery

    path = os.path.join(ROOT, "tests", "data", GALLERY_REFERENCE)
    save_png(path, render_gallery(generic_rig(), tile=GALLERY_TILE))
    print("wrote", path)


def hair_renderer(size=(256, 256), ctx=None):
    """The generic head wearing the default look (shared with the tests)."""
    from mpeg4face.decoder.face.proxies import Look

    return OffscreenRenderer(size, samples=4, look=Look(), ctx=ctx)


def render_fap_frame(renderer, sample, frame, view):
    """The image of one frame of samples/<sample>.fap (shared with the tests)."""
    values = read_fap(os.path.join(ROOT, "samples", f"{sample}.fap")).held_values()[0][frame]
    pose = generic_rig().pose(values)
    return renderer.render(positions=pose.positions, view=view, eyes=EyeState(*pose.pupil_scale))


def render_textured(sample, view, size=(256, 256)):
    """The neutral head personalised and textured by samples/<sample> (shared with the tests)."""
    from mpeg4face.decoder.face.head import load_generic_head
    from mpeg4face.decoder.fdp.definition import read_fdp
    from mpeg4face.decoder.personalise.pipeline import personalise

    head = personalise(load_generic_head(), read_fdp(os.path.join(ROOT, "samples", sample))).head
    r = OffscreenRenderer(size, samples=4, head=head)
    try:
        return r.render(view=view)
    finally:
        r.release()


if __name__ == "__main__":
    main()
