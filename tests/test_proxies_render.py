"""Hair drawn for real (EGL): it covers the scalp without holes, as the head turns."""
import numpy as np
import pytest
from mpeg4face.decoder.face.proxies import BARE, Look


@pytest.fixture(scope="module")
def renderers(gl_context):
    from mpeg4face.render.offscreen import OffscreenRenderer

    bald = OffscreenRenderer((256, 256), look=BARE, ctx=gl_context)
    return {samples: (OffscreenRenderer((256, 256), samples=samples, look=Look(hair="short02"), ctx=bald.ctx), bald)
            for samples in (4, 0)}


@pytest.mark.parametrize("samples", [4, 0])          # alpha to coverage; two passes
@pytest.mark.parametrize("view", ["front", "three-quarter", "left"])
def test_hair_covers_the_scalp_without_holes(renderers, head, view, samples):
    hair, bald = renderers[samples]
    cam = bald.camera(view)
    a = hair.render(camera=cam, positions=head.positions).astype(float)
    b = bald.render(camera=cam, positions=head.positions).astype(float)
    # the scalp: skin pixels of the bald head above the hairline (feature point 11.1)
    # level on screen, leaving a margin at the silhouette
    H, W = b.shape[:2]
    top = cam.project(np.array([head.feature_point_positions()["11.1"]]), (W, H))[0, 1]
    backdrop = bald.render(camera=cam, positions=head.positions + 1000.0).astype(float)
    covered = np.abs(b - backdrop).max(axis=2) > 12
    from scipy.ndimage import binary_erosion

    scalp = binary_erosion(covered, iterations=4)
    scalp[int(top) - 6:] = False
    assert scalp.sum() > 150
    # hair (dark) wherever the bald head shows its scalp, and no pixel of the backdrop
    lum = a.mean(axis=2)
    through = np.abs(a - backdrop).max(axis=2) <= 12
    print(f"{view}: scalp pixels {scalp.sum()}, mean luminance bald {b.mean(axis=2)[scalp].mean():.0f} "
          f"with hair {lum[scalp].mean():.0f}, backdrop showing {through[scalp].sum()}")
    assert through[scalp].sum() == 0
    assert lum[scalp].mean() < 0.6 * b.mean(axis=2)[scalp].mean()
    assert np.percentile(lum[scalp], 95) < 0.9 * np.median(b.mean(axis=2)[scalp])
    # and the cards themselves are there (the scalp under them is dyed, so colour alone
    # would not show a hole): in front of the bald head's depth over the scalp
    hair.render(camera=cam, positions=head.positions)
    depth_hair = hair.read_depth()
    bald.render(camera=cam, positions=head.positions)
    covered_by_cards = (depth_hair < bald.read_depth() - 1e-6)[scalp].mean()
    print(f"{view}: cards over {100 * covered_by_cards:.1f} % of the scalp")
    assert covered_by_cards > 0.97


HAIR_FRAMES = [("hair_neutral_three-quarter_256.png", None, 0, "three-quarter"),
               ("hair_head_turn_f12_256.png", "head_turn", 12, "front"),
               ("hair_blink_f17_256.png", "blink", 17, "front")]


@pytest.mark.parametrize("name, sample, frame, view", HAIR_FRAMES)
def test_hair_frames_match_their_references(renderers, name, sample, frame, view):
    """The default look, neutral, in a head turn and in a blink, against reference
    renders (tools/update_test_references.py), with tolerances."""
    import os
    import sys

    from conftest import load_png

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    sys.path.insert(0, os.path.join(root, "tools"))
    from update_test_references import hair_renderer, render_fap_frame

    bald = renderers[4][1]
    r = hair_renderer(ctx=bald.ctx)
    try:
        img = render_fap_frame(r, sample, frame, view) if sample else r.render(view=view)
        plain = render_fap_frame(bald, sample, frame, view) if sample else bald.render(view=view)
    finally:
        r.release()
    ref = load_png(os.path.join(root, "tests", "data", name))
    d = np.abs(img.astype(int) - ref.astype(int))
    print(f"{name}: mean difference {d.mean():.2f}, 99th percentile {np.percentile(d, 99):.0f}")
    assert d.mean() < 2.0 and np.percentile(d, 99) < 40
    # and the hair shows: much of the image differs from the bald head's
    assert (np.abs(img.astype(int) - plain.astype(int)).max(axis=2) > 40).mean() > 0.05


def test_the_vertex_shader_poses_the_proxies_as_the_decoder_does(gl_context, head):
    """The cards are posed on the GPU from the head's positions texture.  Read back (each
    vertex drawn as a point into its own texel of a float framebuffer), every drawn
    vertex lies where ``Proxy.pose`` (numpy, float64) puts it, on a grown head in a head
    turn with the jaw open, to 1e-6 of the head's height."""
    from dataclasses import replace

    import moderngl
    from mpeg4face.decoder.face.rig import generic_rig
    from mpeg4face.render.proxies import HEAD_TEXTURE_UNIT, VERTEX_FORMAT, ProxyLayer
    from mpeg4face.render.shaders import shader_source

    grow = np.array([1.05, 0.97, 1.02])
    grown = replace(head, positions=head.positions * grow, _cache={})
    layer = ProxyLayer(gl_context, Look(), grown)
    values = np.zeros(68)
    values[47], values[48], values[2] = 0.25e5, 0.15e5, 600.0        # head pitch, yaw; open_jaw
    pose = generic_rig().pose(values).positions * grow
    layer.set_positions(pose)
    width = 64
    # the shader as drawn, but each vertex put on a texel of its own, its position the colour
    vert = shader_source("hair.vert").replace(
        "gl_Position = u_proj * p;",
        f"gl_Position = vec4((vec2(gl_VertexID % {width}, gl_VertexID / {width}) + 0.5) / {width}.0 * 2.0 - 1.0, "
        "0.0, 1.0); gl_PointSize = 1.0;")
    assert "gl_VertexID" in vert
    frag = "#version 330 core\nin vec3 v_model; out vec4 f_out; void main() { f_out = vec4(v_model, 1.0); }"
    capture = gl_context.program(vertex_shader=vert, fragment_shader=frag)
    target = gl_context.texture((width, width), 4, dtype="f4")
    fbo = gl_context.framebuffer(color_attachments=[target])
    height = np.ptp(pose[:, 1])
    try:
        fbo.use()
        gl_context.viewport = (0, 0, width, width)
        gl_context.disable(moderngl.DEPTH_TEST | moderngl.BLEND | moderngl.CULL_FACE)
        assert gl_context.error == "GL_NO_ERROR"
        layer.head_texture.use(location=HEAD_TEXTURE_UNIT)
        capture["u_head"].value = HEAD_TEXTURE_UNIT
        want = layer.posed()
        rest = layer.set.pose(grown.positions)[0]
        for (p, rng, static, _, _, _), scale in zip(layer._items, layer._scales):
            n = len(p.corner)
            assert n <= width * width
            capture["u_scale"].value = float(scale)
            fbo.clear(0.0, 0.0, 0.0, 0.0)
            # the binding's first three attributes (the capture shader needs no more)
            assert VERTEX_FORMAT[0] == "3i 3f 3f 3f 3f 1f" and VERTEX_FORMAT[1:4] == ("in_refs", "in_weights",
                                                                                     "in_offset")
            vao = gl_context.vertex_array(capture, [(static, "3i 3f 3f 28x", *VERTEX_FORMAT[1:4])])
            vao.render(moderngl.POINTS, vertices=n)
            vao.release()
            got = np.frombuffer(fbo.read(components=4, dtype="f4"), "f4").reshape(-1, 4)[:n]
            assert np.all(got[:, 3] == 1.0)                          # every vertex landed on its texel
            err = np.abs(got[:, :3] - want[rng]).max() / height
            print(f"{p.name}: largest difference {err:.2e} of the head's height")
            assert err < 1e-6
            assert np.abs(got[:, :3] - rest[rng]).max() / height > 1e-3       # and the pose moved them
            assert gl_context.error == "GL_NO_ERROR"
    finally:
        gl_context.detect_framebuffer(0).use()          # never release a bound framebuffer
        fbo.release()
        target.release()
        capture.release()
        layer.release()


@pytest.fixture(scope="module")
def every_cut(renderers):
    from mpeg4face.decoder.face.proxies import HAIR
    from mpeg4face.render.offscreen import OffscreenRenderer

    bald = renderers[4][1]
    made = {name: OffscreenRenderer((256, 256), look=Look(hair=name), ctx=bald.ctx) for name in HAIR}
    yield made
    for r in made.values():
        r.release()


def _scalp(bald, head, cam):
    """Pixels of the bald head's skin above the hairline (feature point 11.1) on screen,
    away from the silhouette; and the bald image."""
    from scipy.ndimage import binary_erosion

    b = bald.render(camera=cam, positions=head.positions).astype(float)
    backdrop = bald.render(camera=cam, positions=head.positions + 1000.0).astype(float)
    H, W = b.shape[:2]
    top = cam.project(np.array([head.feature_point_positions()["11.1"]]), (W, H))[0, 1]
    scalp = binary_erosion(np.abs(b - backdrop).max(axis=2) > 12, iterations=4)
    scalp[int(top) - 6:] = False
    return scalp, b


@pytest.mark.parametrize("view", ["front", "three-quarter", "left", "right"])
def test_no_cut_shows_bare_scalp(renderers, every_cut, head, view):
    """Where the cards of a cut leave a gap over the scalp, the skin there is dyed the
    hair's colour (as a scalp texture would be): no scalp pixel looks like the bald
    head's skin, for every shipped cut and view; and the cards themselves cover most of
    the scalp (their depth is in front of the bald head's)."""
    bald = renderers[4][1]
    cam = bald.camera(view)
    scalp, b = _scalp(bald, head, cam)
    bald.render(camera=cam, positions=head.positions)
    depth_bald = bald.read_depth()
    for name, r in every_cut.items():
        a = r.render(camera=cam, positions=head.positions).astype(float)
        bare = (np.abs(a - b).max(axis=2) < 12) & scalp
        in_front = (r.read_depth() < depth_bald - 1e-6)[scalp].mean()
        print(f"{name}, {view}: {scalp.sum()} scalp pixels, {bare.sum()} bare, {100 * in_front:.1f} % under cards")
        assert bare.sum() == 0
        assert in_front > 0.9


def test_coiled_hair_has_no_card_edges(renderers, head):
    """afro01's cards stand out every way: drawn as strands with hard card edges its
    outline was shingled.  Coiled (rings, fraying to the cards' borders), the outline of
    its top is much smoother than with hard edges (the mean bend between neighbouring
    outline samples, in a profile and a front render)."""
    import mpeg4face.render.proxies as rp
    from mpeg4face.render.offscreen import OffscreenRenderer
    from test_skull import outline_radii

    bald = renderers[4][1]
    r = OffscreenRenderer((256, 256), look=Look(hair="afro01"), ctx=bald.ctx)
    try:
        rough = {}
        for view in ("front", "left"):
            cam = bald.camera(view)
            bg = bald.render(camera=cam, positions=head.positions + 1000.0)
            centre = cam.project(np.array([head.feature_point_positions()["11.1"]]), (256, 256))[0, :2]
            centre = centre + np.array([0.0, 25.0])               # below the hairline: rays cross the hair
            angles = np.linspace(np.radians(200), np.radians(340), 120)     # image y grows down: the top
            for curly in (True, False):
                keep = rp.CURLY
                rp.CURLY = keep if curly else set()
                try:
                    img = r.render(camera=cam, positions=head.positions)
                finally:
                    rp.CURLY = keep
                radii = outline_radii(img, bg, centre, angles, 140)
                rough[view, curly] = float(np.abs(np.diff(radii, 2)).mean())
        print({k: round(v, 2) for k, v in rough.items()})
        for view in ("front", "left"):
            assert rough[view, True] < 0.6 * rough[view, False]
    finally:
        r.release()


def test_the_cards_are_sorted_once_while_the_head_holds_still(gl_context, head):
    """Single-sampled, the cards are drawn front to back, then their fringe back to
    front: one depth sort serves both passes and every frame in which only the face
    moves (talking); a head turn sorts them again, and the order is then right for the
    turned head."""
    from mpeg4face.decoder.face.rig import generic_rig
    from mpeg4face.render.camera import frame_head, gl_bytes
    from mpeg4face.render.proxies import ProxyLayer

    layer = ProxyLayer(gl_context, Look(hair="short02"), head)
    cam = frame_head(head.positions, "front")
    fbo = gl_context.simple_framebuffer((64, 64))
    rig = generic_rig()
    proj = gl_bytes(cam.projection_matrix(1.0))
    eye = np.asarray(cam.position, float)

    def check_order(head_positions):                 # the head as it was at the sort
        posed = layer.set.pose(head_positions)[0]
        for p, rng, _, _, ibos, _ in layer._items:
            near = np.frombuffer(ibos[0].read(), "i4").reshape(-1, 3)
            far = np.frombuffer(ibos[1].read(), "i4").reshape(-1, 3)
            assert np.array_equal(far, near[::-1])
            d = (np.linalg.norm(posed[rng] - eye, axis=1) ** 2)[near].sum(axis=1)
            assert np.all(np.diff(d) >= -1e-9 * d.max()), p.name       # front to back

    try:
        fbo.use()
        values = np.zeros(68)
        at_sort = rig.pose(values).positions
        for k in range(6):                                   # talking: the jaw and lips move
            values[2], values[4] = 100.0 * k, -60.0 * k      # open_jaw, lower_t_midlip
            layer.set_positions(rig.pose(values).positions)
            layer.draw(cam.view_matrix(), proj)
        assert layer.sorts == 1
        check_order(at_sort)
        values[48] = 0.2e5                                    # head yaw, about 11 degrees
        layer.set_positions(rig.pose(values).positions)
        layer.draw(cam.view_matrix(), proj)
        assert layer.sorts == 2
        check_order(rig.pose(values).positions)
        # without the fringe (small pictures) the opaque cards alone: no sort at all
        values[48] = 0.4e5
        layer.set_positions(rig.pose(values).positions)
        layer.draw(cam.view_matrix(), proj, fringe=False)
        assert layer.sorts == 2
        layer.draw(cam.view_matrix(), proj)
        assert layer.sorts == 3
        # multisampled (alpha to coverage) no sort at all
        ms = gl_context.framebuffer(color_attachments=[gl_context.renderbuffer((64, 64), 4, samples=4)],
                                    depth_attachment=gl_context.depth_renderbuffer((64, 64), samples=4))
        ms.use()
        values[48] = -0.2e5
        layer.set_positions(rig.pose(values).positions)
        layer.draw(cam.view_matrix(), proj)
        assert layer.sorts == 3
        assert gl_context.error == "GL_NO_ERROR"
        gl_context.detect_framebuffer(0).use()
        ms.release()
    finally:
        gl_context.detect_framebuffer(0).use()
        fbo.release()
        layer.release()
