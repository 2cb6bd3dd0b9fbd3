"""Rendering through EGL for real, compared against expectations with tolerances."""
import math
import os

import numpy as np
import pytest
from conftest import DATA, load_png
from mpeg4face.render.camera import Camera, frame_head
from mpeg4face.render.offscreen import OffscreenRenderer
from mpeg4face.render.scene import EyeState


def _diff(a, b):
    return np.abs(a.astype(np.int16) - b.astype(np.int16))


@pytest.mark.parametrize("view", ["front", "three-quarter"])
def test_neutral_face_matches_the_reference(renderer, view):
    img = renderer.render(view=view)
    assert img.shape == (256, 256, 3) and img.dtype == np.uint8
    ref = load_png(os.path.join(DATA, f"neutral_{view}_256.png"))
    d = _diff(img, ref)
    assert d.mean() < 2.0, d.mean()
    assert np.percentile(d, 99) < 40


def test_front_view_is_left_right_symmetric(renderer):
    img = renderer.render(view="front")
    d = _diff(img, img[:, ::-1])
    assert d.mean() < 1.0, d.mean()
    assert np.percentile(d, 99.5) < 40
    # and it is not symmetric by accident (a three-quarter view is not)
    tq = renderer.render(view="three-quarter")
    assert _diff(tq, tq[:, ::-1]).mean() > 5


def test_left_and_right_views_mirror_each_other(renderer):
    left = renderer.render(view="left")
    right = renderer.render(view="right")
    assert _diff(left, right[:, ::-1]).mean() < 1.5
    assert _diff(left, renderer.render(view="front")).mean() > 5


def test_image_orientation_and_projection(renderer, head, fp):
    cam = renderer.camera("front")
    img = renderer.render(camera=cam)
    bg = img[2, 2].astype(int)
    (nx, ny, _), (tx, ty, _) = cam.project(np.array([fp["9.3"], fp["11.4"]]), (256, 256))
    assert ty < ny                                   # the skull top is above the nose tip in the image
    nose = img[int(ny), int(nx)].astype(int)
    above = img[max(int(ty) - 6, 0), int(tx)].astype(int)
    assert nose[0] > nose[2] + 30                    # skin: warm
    assert above[2] >= above[0] - 5 and bg[2] >= bg[0] - 5   # just above the head: the cool backdrop


def test_multisampling_is_resolved_and_antialiases(ctx, head):
    cam = frame_head(head.positions, "three-quarter")
    msaa = OffscreenRenderer((128, 128), samples=4, ctx=ctx).render(camera=cam).astype(float)
    alias = OffscreenRenderer((128, 128), samples=0, ctx=ctx).render(camera=cam).astype(float)
    big = OffscreenRenderer((512, 512), samples=0, ctx=ctx).render(camera=cam).astype(float)
    truth = big.reshape(128, 4, 128, 4, 3).mean(axis=(1, 3))      # 16x supersampled
    edges = _diff(alias.astype(np.uint8), truth.astype(np.uint8)).max(axis=2) > 12
    assert edges.sum() > 50
    err_msaa = np.abs(msaa - truth)[edges].mean()
    err_alias = np.abs(alias - truth)[edges].mean()
    assert err_msaa < 0.7 * err_alias, (err_msaa, err_alias)
    assert np.abs(msaa - truth).mean() < 4.0                       # not garbage


def _turn(positions, about, angle):
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return (positions - about) @ rot.T + about


def test_normals_are_recomputed_from_the_current_pose(renderer, head):
    """A head turned by -90 degrees seen from the front must look exactly like the
    neutral head seen from its left (the lights travel with the camera) -- which only
    holds if the normals follow the deformed positions."""
    target = np.array(frame_head(head.positions, "front").target)
    cam_front = Camera(tuple(target), 7.0, 0.0, 0.0, 22.0)
    cam_left = Camera(tuple(target), 7.0, math.pi / 2, 0.0, 22.0)
    turned = _turn(head.positions, target, -math.pi / 2)
    a = renderer.render(positions=turned, camera=cam_front)
    b = renderer.render(positions=head.positions, camera=cam_left)
    assert _diff(a, b).mean() < 1.0
    # with stale (neutral) normals the same pose looks clearly different
    sc = renderer.scene
    sc.set_positions(turned)
    data = sc._dynamic_data.copy()
    data[:head.n_vertices, 3:6] = head.normals(head.positions)          # (the refined skull keeps its own)
    sc._dynamic.write(data)
    stale = renderer.render(camera=cam_front)
    assert _diff(stale, b).mean() > 3.0


def test_pupil_dilation_changes_the_pupil(renderer, fp):
    eye = fp["3.5"]
    cam = Camera(tuple(eye), 1.5, 0.0, 0.0, 12.0)
    def dark(scale):
        img = renderer.render(camera=cam, eyes=EyeState(scale, 1.0)).astype(int)
        return int((img.sum(axis=2) < 90).sum())
    small, normal, big = dark(0.5), dark(1.0), dark(2.0)
    assert small < normal < big
    assert 3.0 < big / normal < 7.0          # area grows with the square of the radius


def test_sealed_lips_hide_the_mouth_and_parted_lips_show_it(renderer, head, fp):
    sc = renderer.scene
    cam = Camera(tuple(fp["2.2"]), 2.5, 0.0, 0.0, 12.0)
    a = renderer.render(camera=cam)
    assert not sc.mouth_visible
    sc.mouth_visible = True          # drawing the interior anyway changes nothing visible
    b = renderer.render(camera=cam)  # (no new positions: the same pose, forced flag)
    d = _diff(a, b).max(axis=2)
    assert (d > 8).sum() <= 0.0005 * d.size, (d > 8).sum()    # at most a few seam pixels
    # part the lips (the lower lip's inner edge 1 cm down) and push the lower teeth out
    # in front of the face so that a front camera must see them, through the opening,
    # when the mouth parts are drawn
    p = head.positions.copy()
    p[head.contours["lip_inner_lower"]] -= (0.0, 0.1, 0.0)
    p[head.part("teeth_lower")] += (0.0, 0.0, 0.3)
    opened = renderer.render(positions=p, camera=cam)
    assert sc.mouth_visible
    x, y, _ = cam.project(np.array([fp["9.11"] + (0, -0.03, 0.3)]), (256, 256))[0]
    patch = opened[int(y) - 3:int(y) + 4, int(x) - 6:int(x) + 7].reshape(-1, 3).astype(int)
    # teeth: bright and nearly grey, unlike lips and skin
    assert ((patch.min(axis=1) > 120) & (patch.max(axis=1) - patch.min(axis=1) < 50)).mean() > 0.5
    sc.mouth_visible = False
    hidden = renderer.render(camera=cam)
    assert _diff(hidden, opened).max(axis=2).sum() > 1000


FAP_FRAMES = [("fap_smile_f40_256.png", "smile", 40, "front"),
              ("fap_speech_f20_256.png", "speech", 20, "three-quarter"),
              ("fap_blink_f17_256.png", "blink", 17, "front"),
              ("fap_head_turn_f12_256.png", "head_turn", 12, "front")]


@pytest.mark.parametrize("name, sample, frame, view", FAP_FRAMES)
def test_fap_frames_match_their_references(renderer, name, sample, frame, view):
    import sys

    sys.path.insert(0, os.path.join(os.path.dirname(DATA), "..", "tools"))
    from update_test_references import render_fap_frame

    img = render_fap_frame(renderer, sample, frame, view)
    ref = load_png(os.path.join(DATA, name))
    d = _diff(img, ref)
    assert d.mean() < 2.0, d.mean()
    assert np.percentile(d, 99) < 40
    # and the frame is not the neutral face
    changed = _diff(img, renderer.render(positions=renderer.head.positions, view=view)).max(axis=2) > 20
    assert changed.sum() > 40


def test_teeth_pushed_through_the_chin_stay_hidden(renderer, head, fp):
    """The mouth's solid parts show only through the inner lip contour: lower teeth
    moved down onto the chin and out in front of it are not drawn there, while the
    same teeth do show through the parted lips."""
    cam = Camera(tuple(fp["2.2"] + (0.0, -0.25, 0.0)), 4.0, 0.0, 0.0, 12.0)
    p = head.positions.copy()
    p[head.contours["lip_inner_lower"]] -= (0.0, 0.05, 0.0)          # the lips parted
    bare = p.copy()
    p[head.part("teeth_lower")] += (0.0, -0.35, 0.3)                 # on the chin, in front of it
    renderer.scene.set_positions(p)
    assert renderer.scene.mouth_visible
    chin = renderer.render(positions=p, camera=cam)
    renderer.scene.set_positions(bare)
    renderer.scene.mouth_visible = False
    skin = renderer.render(camera=cam)
    x, y, _ = cam.project(np.array([fp["2.1"]]), (256, 256))[0]       # the chin
    patch = (slice(int(y) - 12, int(y) + 4), slice(int(x) - 10, int(x) + 11))
    assert chin[patch].size
    assert _diff(chin[patch], skin[patch]).max() <= 8
    # and the scene's clip is the lips' inner contour, projected
    loop = renderer.scene.mouth_clip(cam, (256, 256))
    assert len(loop) == len(head.mouth_opening) >= 30
