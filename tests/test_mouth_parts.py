"""Teeth, gums and tongue are never seen outside the mouth's opening: in the camera's
depth buffer, wherever the mouth's solid parts are the front surface, the pixel lies
inside the inner lip contour as projected.  On every real-world .fap file (skip cleanly
without ../shared) and the samples, on the generic head every 5th frame, and on a photo
head and a calibrated head every 25th, front and three-quarter views by turns (the
worst frames the review found in both)."""
import glob
import os

import numpy as np
import pytest
from PIL import Image, ImageDraw

from mpeg4face.decoder.face.rig import FaceRig, generic_rig
from mpeg4face.decoder.fdp.definition import read_fdp
from mpeg4face.decoder.personalise.pipeline import personalise
from mpeg4face.decoder.stream.fap_file import read_fap
from mpeg4face.decoder.stream.high_level import resolve_sequence

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLES = os.path.join(ROOT, "samples")
REAL = os.path.join(os.path.dirname(ROOT), "shared", "realworld")
SIZE = 128
#: the worst frames the review found (MetaFace's th-example, frames 490 and 500)
KNOWN = {"th-example.fap": (490, 500, 505)}


def _files():
    files = sorted(glob.glob(os.path.join(SAMPLES, "*.fap")))
    files += sorted(glob.glob(os.path.join(REAL, "**", "*.fap"), recursive=True))
    return files


class _Pair:
    """A head's renderer, drawn twice a frame: with the mouth's solid parts and
    without them."""

    def __init__(self, ctx, head):
        from mpeg4face.decoder.face.proxies import BARE
        from mpeg4face.render.offscreen import OffscreenRenderer

        self.full = OffscreenRenderer((SIZE, SIZE), samples=0, head=head, ctx=ctx, look=BARE)

    def outside(self, positions, camera) -> tuple[int, int]:
        """(pixels where a mouth part is the front surface, those outside the opening)."""
        r = self.full
        r.render(positions=positions, camera=camera)
        front = r.read_depth()
        r.scene.mouth_visible = False                   # the same pose without its teeth, gums, tongue
        r.target.render(r.scene, camera)
        behind = r.read_depth()
        parts = front < behind - 1e-5
        if not parts.any():
            return 0, 0
        loop = self.full.scene.mouth_clip(camera, (SIZE, SIZE))
        mask = Image.new("L", (SIZE, SIZE), 0)
        if len(loop) >= 3:
            # window pixels (row 0 at the bottom) to image rows; one pixel of slack for
            # rasterisation at the contour
            ImageDraw.Draw(mask).polygon([(float(x), SIZE - float(y)) for x, y in loop], fill=255, outline=255)
        inside = np.asarray(mask) > 0
        from scipy.ndimage import binary_dilation

        inside = binary_dilation(inside, iterations=1)
        return int(parts.sum()), int((parts & ~inside).sum())


@pytest.fixture(scope="module")
def heads(gl_context):
    out = {"generic": (generic_rig(), 5)}
    for name, every in (("grace_hopper.json", 25), ("astronaut.wrl", 25)):   # a photo head, a calibrated head
        head = personalise(generic_rig().head, read_fdp(os.path.join(SAMPLES, name))).head
        out[name] = (FaceRig(head), every)
    return {k: (rig, every, _Pair(gl_context, rig.head)) for k, (rig, every) in out.items()}


def _check(heads, paths):
    from mpeg4face.render.camera import frame_head

    report = []
    for name, (rig, every, pair) in heads.items():
        cams = [frame_head(rig.head.positions, v) for v in ("front", "three-quarter")]
        seen = 0
        for path in paths:
            seq = read_fap(path)
            values = resolve_sequence(seq)
            frames = sorted(set(range(0, len(seq), every)) | {f for f in KNOWN.get(os.path.basename(path), ())
                                                              if f < len(seq)})
            for f in frames:
                pose = rig.pose(values[f]).positions
                if rig.head.lips_sealed(pose):
                    continue                                 # nothing inside the mouth is drawn
                # front and three-quarter by turns (the known frames in both)
                for cam in (cams if f in KNOWN.get(os.path.basename(path), ()) else cams[(f // every) % 2:][:1]):
                    parts, out = pair.outside(pose, cam)
                    seen += parts
                    assert out == 0, f"{name}, {os.path.basename(path)} frame {f}: {out} pixels of teeth, gums " \
                                     f"or tongue outside the lips (of {parts})"
        report.append((name, seen))
    return report


def test_the_samples_show_teeth_only_through_the_opening(heads):
    report = _check(heads, sorted(glob.glob(os.path.join(SAMPLES, "*.fap"))))
    # the mouth opens in the samples: its parts are seen, inside the lips
    assert all(seen > 50 for _, seen in report), report


@pytest.mark.skipif(not os.path.isdir(REAL), reason="no ../shared/realworld")
def test_every_real_world_stream_shows_teeth_only_through_the_opening(heads):
    report = _check(heads, sorted(glob.glob(os.path.join(REAL, "**", "*.fap"), recursive=True)))
    assert all(seen > 50 for _, seen in report), report


def test_a_photo_head_keeps_ivory_teeth(gl_context, heads):
    """Teeth take their own material, never the photo's colours: with the atlas made
    pure green, the teeth seen through the opening (the depth buffer says where the
    mouth's parts are the front surface) are still near-grey and bright."""
    from dataclasses import replace

    rig, _, _ = heads["grace_hopper.json"]
    head = rig.head
    green = np.zeros_like(head.texture.atlas)
    green[..., 1] = 200
    head = replace(head, texture=replace(head.texture, atlas=green), _cache={})
    pair = _Pair(gl_context, head)
    from mpeg4face.render.camera import frame_head

    seq = read_fap(os.path.join(SAMPLES, "speech.fap"))
    cam = frame_head(head.positions, "front")
    pose = FaceRig(head).pose(resolve_sequence(seq)[20]).positions
    r = pair.full
    img = r.render(positions=pose, camera=cam).astype(int)
    front = r.read_depth()
    r.scene.mouth_visible = False
    r.target.render(r.scene, cam)
    parts = front < r.read_depth() - 1e-5
    px = img[parts]
    teeth = (px.min(axis=1) > 110) & (px.max(axis=1) - px.min(axis=1) < 40)
    assert parts.sum() > 30 and teeth.sum() > 10, (parts.sum(), teeth.sum())
    skin = img[~parts & (img[..., 1] > img[..., 0] + 60)]
    assert len(skin) > 1000                                # the rest of the face is the green photo
