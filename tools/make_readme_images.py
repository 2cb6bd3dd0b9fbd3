#!/usr/bin/env python3
"""Re-render the README's images (docs/images/): the astronaut sample (the photo, the
textured head, smiling and speaking) and the viseme/expression gallery."""
import os

import numpy as np
from mpeg4face.decoder.face.head import load_generic_head
from mpeg4face.decoder.face.rig import FaceRig, generic_rig
from mpeg4face.decoder.fdp.definition import read_fdp
from mpeg4face.decoder.personalise.pipeline import personalise
from mpeg4face.decoder.stream.fap_file import read_fap
from mpeg4face.decoder.stream.high_level import resolve_sequence
from mpeg4face.render.gallery import render_gallery
from mpeg4face.render.image_io import save_png
from mpeg4face.render.offscreen import OffscreenRenderer
from mpeg4face.render.scene import EyeState
from PIL import Image

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TILE = 320


def astronaut() -> np.ndarray:
    fdp = read_fdp(os.path.join(ROOT, "samples", "astronaut.json"))
    head = personalise(load_generic_head(), fdp).head
    rig = FaceRig(head, template=generic_rig())
    r = OffscreenRenderer((TILE, TILE), samples=4, head=head)
    photo = Image.open(fdp.texture_image).convert("RGB").resize((TILE, TILE), Image.LANCZOS)
    tiles = [np.asarray(photo), r.render(view="front")]
    for sample, frame in (("smile", 40), ("speech", 20)):
        values = resolve_sequence(read_fap(os.path.join(ROOT, "samples", f"{sample}.fap")))[frame]
        pose = rig.pose(values)
        tiles.append(r.render(positions=pose.positions, view="front", eyes=EyeState(*pose.pupil_scale)))
    r.release()
    return np.concatenate(tiles, axis=1)


def main():
    out = os.path.join(ROOT, "docs", "images")
    save_png(os.path.join(out, "astronaut.png"), astronaut())
    save_png(os.path.join(out, "gallery.png"), render_gallery(generic_rig(), tile=160))
    print("wrote docs/images/astronaut.png, docs/images/gallery.png")


if __name__ == "__main__":
    main()
