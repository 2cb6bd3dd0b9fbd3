"""Choosing the look: hair cut and colour from an FDP's JSON "look" and the command line."""
import json

import numpy as np
import pytest
from conftest import load_png, run_cli
from mpeg4face.decoder.errors import InputError
from mpeg4face.decoder.face.proxies import (
    BARE,
    HAIR_COLOR,
    Look,
    load_proxy,
    look_from_spec,
    srgb_hex_to_linear,
)
from mpeg4face.decoder.fdp.definition import format_fdp_json, read_fdp


def _fdp(tmp_path, identities, look):
    idn = identities.make_identity(2)
    doc = json.loads(format_fdp_json(identities.make_fdp(idn, 2)))
    doc["look"] = look
    path = tmp_path / "person.json"
    path.write_text(json.dumps(doc))
    return path


def test_the_fdp_chooses_the_look(tmp_path, identities):
    fdp = read_fdp(_fdp(tmp_path, identities, {"hair": "short04", "hair_color": "#a05a2c", "eyelashes": "none"}))
    assert fdp.look.hair == "short04" and fdp.look.eyelashes is None and fdp.look.eyebrows == Look().eyebrows
    assert np.allclose(fdp.look.hair_color, srgb_hex_to_linear("#a05a2c"))
    assert fdp.look.hair_color[0] > fdp.look.hair_color[1] > fdp.look.hair_color[2]


@pytest.mark.parametrize("look, words", [({"hair": "mohawk"}, '"hair" must be one of'),
                                         ({"hair_color": "red"}, "#rrggbb"),
                                         ({"hat": "bowler"}, "no key"),
                                         ([1, 2], "must be an object")])
def test_a_bad_look_is_a_clear_error(tmp_path, identities, look, words):
    path = _fdp(tmp_path, identities, look)
    with pytest.raises(InputError) as e:
        read_fdp(path)
    assert words in str(e.value) and "person.json" in str(e.value)
    r = run_cli("render", "--fdp", str(path), "--out", str(tmp_path / "x.png"))
    assert r.returncode == 2 and "Traceback" not in r.stderr and words in r.stderr
    assert not (tmp_path / "x.png").exists()


def test_spec_defaults_and_overrides():
    assert look_from_spec(None) == Look()
    assert look_from_spec({"hair": "none"}).hair is None
    assert look_from_spec({}, BARE) == BARE
    assert look_from_spec({"hair_color": "#000000"}).hair_color == (0.0, 0.0, 0.0)
    assert Look().hair_color is None and Look().color_of(load_proxy("short02")) == HAIR_COLOR


def test_the_command_line_draws_the_chosen_hair(tmp_path):
    outs = {}
    for name, extra in (("default", []), ("bald", ["--bald"]), ("blond", ["--hair-color", "#d8b070"]),
                        ("none", ["--hair", "none"])):
        out = tmp_path / f"{name}.png"
        r = run_cli("render", "--out", str(out), "--size", "200x200", *extra)
        assert r.returncode == 0, r.stderr
        outs[name] = load_png(out).astype(float)
    # the crown of the head: dark hair by default, skin when bald, light hair when blond
    crown = (slice(20, 45), slice(80, 120))
    lum = {k: v[crown].mean() for k, v in outs.items()}
    print(lum)
    assert lum["default"] < 0.6 * lum["bald"]
    assert lum["default"] < 0.8 * lum["blond"]
    assert lum["none"] > 0.9 * lum["bald"]          # no hair, but brows and lashes
    r = run_cli("render", "--out", str(tmp_path / "y.png"), "--hair", "mohawk")
    assert r.returncode == 2 and "Traceback" not in r.stderr


def test_the_look_travels_with_the_fdp_over_the_wire(tmp_path, identities, head):
    from mpeg4face.decoder.fdp.wire import pack_fdp, unpack_fdp
    from mpeg4face.decoder.personalise.pipeline import personalise

    fdp = read_fdp(_fdp(tmp_path, identities, {"hair": "short04", "hair_color": "#d8b070"}))
    back = unpack_fdp(pack_fdp(fdp))
    assert back.look.hair == "short04" and np.allclose(back.look.hair_color, fdp.look.hair_color, atol=2e-3)
    assert personalise(head, back).head.look == back.look


def test_a_room_shows_each_participant_with_their_hair(tmp_path, identities, head, gl_context):
    """The embedding renderer (the room window's) draws a participant's head with the
    look its FDP chose, the default look without one, and no hair when it says none."""
    from types import SimpleNamespace

    from mpeg4face.decoder.personalise.pipeline import personalise
    from mpeg4face.render.embed import ParticipantRenderer

    ctx = gl_context
    fbo = ctx.simple_framebuffer((128, 128))
    faces = ParticipantRenderer(ctx)
    crowns = {}
    for name, look in (("blond", {"hair": "short02", "hair_color": "#e0c080"}), ("default", None),
                       ("bald", {"hair": "none"})):
        fdp = read_fdp(_fdp(tmp_path, identities, look)) if look else identities.make_fdp(
            identities.make_identity(2), 2)
        h = personalise(head, fdp).head
        view = SimpleNamespace(name=name, key=(name,), head=h, pose=SimpleNamespace(positions=h.positions,
                                                                                     pupil_scale=(1.0, 1.0)),
                               frame=0)
        faces.draw(view, (0, 0, 128, 128), framebuffer=fbo)
        img = np.frombuffer(fbo.read(components=3), np.uint8).reshape(128, 128, 3)[::-1].astype(float)
        crowns[name] = img[12:24, 54:74].mean()
    faces.release()
    print(crowns)
    assert crowns["default"] < 0.6 * crowns["bald"]              # dark hair over a skin-coloured crown
    assert crowns["blond"] > 1.4 * crowns["default"]


def test_the_identity_gallery(tmp_path):
    """gallery --identities: a row per head (the generic one first), front and
    three-quarter, each wearing hair."""
    import os

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = tmp_path / "ids.png"
    r = run_cli("gallery", "--identities", os.path.join(root, "samples", "astronaut.json"),
                os.path.join(root, "samples", "person.wrl"), "--out", str(out), "--tile", "96")
    assert r.returncode == 0, r.stderr
    img = load_png(out)
    rows = 3
    assert img.shape[1] == 2 * 96 and img.shape[0] == rows * (96 + 22)
    for row in range(rows):
        tile = img[row * 118 + 22:(row + 1) * 118, :96].astype(float)
        crown = tile[8:22, 38:58]
        face = tile[45:59, 38:58]
        assert np.abs(crown - face).max(axis=2).mean() > 25, row        # hair, not forehead skin, on top
    bad = tmp_path / "bad.json"
    bad.write_text('{"feature_points": {}, "look": {"hair": "mohawk"}}')
    r = run_cli("gallery", "--identities", str(bad), "--out", str(tmp_path / "x.png"))
    assert r.returncode == 2 and "Traceback" not in r.stderr and not (tmp_path / "x.png").exists()


def test_a_head_of_another_topology_wears_no_proxies(gl_context, head):
    """The proxies are bound to the generic head's vertices: a head with a mesh of its own
    (a substitute model from a foreign FDP) is drawn without them, not with cards hung on
    the wrong vertices; a personalised-like head (same mesh, moved) wears them."""
    from dataclasses import replace

    from mpeg4face.render.offscreen import OffscreenRenderer

    assert Look.fits(head) and Look.fits(replace(head, positions=head.positions * 1.03, _cache={}))
    # the same vertices joined by triangles of its own (here: the generic ones, each
    # turned to start at another corner): a mesh the bindings do not know
    other = replace(head, triangles=np.ascontiguousarray(np.roll(head.triangles, 1, axis=1)), _cache={})
    assert not Look.fits(other)
    for model, wears in ((head, True), (other, False)):
        r = OffscreenRenderer((128, 128), head=model, look=Look(), ctx=gl_context)
        try:
            assert (r.scene.proxy_layer is not None) == wears
            img = r.render()
            assert img.std() > 10                      # drawn either way
        finally:
            r.release()
