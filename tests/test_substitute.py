"""Substitute models: Face Animation Tables (FaceDefTables / FaceDefMesh /
FaceDefTransform) and the FIT node, read from VRML and JSON, played on a tiny mesh,
rendered, and refused when malformed."""
from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest
from conftest import run_cli
from mpeg4face.decoder.errors import InputError
from mpeg4face.decoder.face import tables
from mpeg4face.decoder.fdp import fat
from mpeg4face.decoder.fdp.definition import parse_fdp, read_fdp
from mpeg4face.decoder.personalise.substitute import substitute_model
from mpeg4face.decoder.stream.fap_file import FapSequence

SCENE = """
  faceSceneGraph [
    DEF Quad Shape {
      appearance Appearance { material Material { diffuseColor 0.8 0.2 0.2 } }
      geometry DEF QuadMesh IndexedFaceSet {
        coord Coordinate { point [ -1 -1 0, 1 -1 0, 1 1 0, -1 1 0 ] }
        coordIndex [ 0 1 2 3 -1 ]
      }
    }
    DEF Box Transform {
      translation 0 0 -2
      children [ Shape { geometry DEF Cube IndexedFaceSet {
        coord Coordinate { point [ -0.5 -0.5 -0.5, 0.5 -0.5 -0.5, 0.5 0.5 -0.5, -0.5 0.5 -0.5,
                                   -0.5 -0.5 0.5, 0.5 -0.5 0.5, 0.5 0.5 0.5, -0.5 0.5 0.5 ] }
        coordIndex [ 0 3 2 1 -1, 4 5 6 7 -1, 0 1 5 4 -1, 2 3 7 6 -1, 1 2 6 5 -1, 0 4 7 3 -1 ]
      } } ]
    }
  ]
"""

JAW = """FaceDefTables { fapID 3 faceDefMesh [ FaceDefMesh {
        faceSceneGraphNode USE QuadMesh
        intervalBorders [ -100 0 100 200 ]
        coordIndex [ 0 1 ]
        displacements [ 0 1 0, 0 -1 0, 0 -2 0,   0.5 0 0, 0 -1 0, 0 0 3 ] } ] }"""
YAW = "FaceDefTables { fapID 49 faceDefTransform [ FaceDefTransform { faceSceneGraphNode USE Box fieldId 1 " \
      "rotationDef 0 1 0 1 } ] }"
SCALE = "FaceDefTables { fapID 31 faceDefTransform [ FaceDefTransform { faceSceneGraphNode USE Box fieldId 2 " \
        "scaleDef 1 0 0 } ] }"
MOVE = "FaceDefTables { fapID 33 faceDefTransform [ FaceDefTransform { faceSceneGraphNode USE Box fieldId 3 " \
       "translationDef 0 2 0 } ] }"
VISEME = """FaceDefTables { fapID 1 highLevelSelect 3 faceDefMesh [ FaceDefMesh {
        faceSceneGraphNode USE QuadMesh intervalBorders [ 0 63 ] coordIndex [ 2 ] displacements [ 0 0.01 0 ] } ] }"""
EXPRESSION = """FaceDefTables { fapID 2 highLevelSelect 1 faceDefMesh [ FaceDefMesh {
        faceSceneGraphNode USE QuadMesh intervalBorders [ 0 63 ] coordIndex [ 3 ] displacements [ 0.01 0 0 ] } ] }"""


def _points(head) -> str:
    fps = head.feature_point_positions()
    return ",\n".join(" ".join(f"{c:.6f}" for c in fps[k]) for k in tables.feature_point_labels())


def fdp_text(head, body=(JAW, YAW, SCALE, MOVE, VISEME, EXPRESSION), scene=SCENE, extra="") -> str:
    return (f"#VRML V2.0 utf8\nFDP {{\n  featurePointsCoord Coordinate {{ point [ {_points(head)} ] }}\n{scene}\n"
            f"  faceDefTables [\n{chr(10).join(body)}\n  ]\n}}\n{extra}")


@pytest.fixture(scope="module")
def model(head):
    fdp = parse_fdp(fdp_text(head), "tiny.wrl")
    return fdp, *substitute_model(fdp, head)


def _pose(rig, **faps):
    v = np.zeros(68)
    for k, x in faps.items():
        v[tables.fap(k).number - 1] = x
    return rig.pose(v).positions.astype(np.float64)


def test_tables_are_read_with_their_references(model):
    fdp, head, _ = model
    assert fdp.is_substitute and not fdp.has_calibration_mesh()
    by = {(t.fap, t.select): t for t in fdp.face_tables}
    assert set(by) == {(3, 0), (49, 0), (31, 0), (33, 0), (1, 3), (2, 1)}
    m = by[(3, 0)].meshes[0]
    assert m.node is fdp.scene_defs["QuadMesh"] and m.displacements.shape == (2, 3, 3)
    assert np.array_equal(m.displacements[1, 2], [0, 0, 3])                 # vertex-major layout
    assert by[(49, 0)].transforms[0].node is fdp.scene_defs["Box"]
    assert head.n_vertices == 12 and len(head.triangles) == 2 + 12


def test_mesh_displacements_piecewise_linear_at_between_and_beyond_borders(model):
    _, head, rig = model
    mns = rig.fapu.MNS
    rest = _pose(rig)
    assert np.allclose(rest, head.positions, atol=1e-6)
    for value, d0, d1 in ((100, (0, -100, 0), (0, -100, 0)),             # at a border
                          (50, (0, -50, 0), (0, -50, 0)),                # between borders
                          (150, (0, -200, 0), (0, -100, 150)),             # across two intervals
                          (200, (0, -300, 0), (0, -100, 300)),             # the last border
                          (260, (0, -420, 0), (0, -100, 480)),           # beyond it: the last interval extended
                          (-60, (0, -60, 0), (-30, 0, 0)),               # negative values: the intervals below 0
                          (-250, (0, -250, 0), (-125, 0, 0))):           # ... and beyond the first border
        p = _pose(rig, open_jaw=value)
        assert np.allclose(p[0] - rest[0], np.array(d0) * mns, atol=1e-7), value
        assert np.allclose(p[1] - rest[1], np.array(d1) * mns, atol=1e-7), value
        assert np.allclose(p[2:], rest[2:], atol=1e-7)                    # other vertices stay


def test_transform_rotation_scale_and_translation(model):
    _, _, rig = model
    rest = _pose(rig)
    cube = slice(4, 12)
    centre = np.array([0.0, 0.0, -2.0])
    angle = 20000 * 1e-5                                                   # head_yaw in AU x rotationDef 1
    p = _pose(rig, head_yaw=20000)
    c, s = np.cos(angle), np.sin(angle)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    assert np.allclose(p[cube], (rest[cube] - centre) @ R.T + centre, atol=1e-6)
    assert np.allclose(p[:4], rest[:4])
    ens = rig.fapu.ENS
    p = _pose(rig, raise_l_i_eyebrow=500)                                  # scale x by 1 + 500 ENS
    assert np.allclose((p[cube] - centre)[:, 0], (rest[cube] - centre)[:, 0] * (1 + 500 * ens), atol=1e-6)
    assert np.allclose((p[cube] - centre)[:, 1:], (rest[cube] - centre)[:, 1:], atol=1e-6)
    p = _pose(rig, raise_l_m_eyebrow=-300)                                 # translate y by 2 x -300 ENS
    assert np.allclose(p[cube] - rest[cube], [0, -600 * ens, 0], atol=1e-6)
    both = _pose(rig, raise_l_m_eyebrow=-300, head_yaw=20000)             # fields of one Transform combine
    assert np.allclose(both[cube], (rest[cube] - centre) @ R.T + centre + [0, -600 * ens, 0], atol=1e-6)


def _high_sequence(frames):
    seq = FapSequence.empty(25.0, "high", len(frames))
    for i, (vis, exp) in enumerate(frames):
        seq.masks[i, :2] = True
        seq.visemes[i] = vis
        seq.expressions[i] = exp
    return seq


def test_visemes_and_expressions_through_high_level_select(model):
    from mpeg4face.decoder.session import PoseSource

    _, head, rig = model
    rest = head.positions
    seq = _high_sequence([((3, 0, 63, 0), (0, 0, 0, 0, 0, 0)),          # viseme 3 in full
                          ((3, 0, 21, 0), (1, 42, 0, 0, 0, 0)),         # a third of it; expression 1 at 42
                          ((5, 3, 21, 0), (0, 0, 1, 63, 0, 0))])        # viseme 3 as select2: 63 - 21
    poses = PoseSource(seq, rig)
    d = [poses.pose(i).positions.astype(np.float64) - rest for i in range(3)]
    assert np.allclose(d[0][2], [0, 0.63, 0], atol=1e-6) and np.allclose(d[0][3], 0, atol=1e-7)
    assert np.allclose(d[1][2], [0, 0.21, 0], atol=1e-6) and np.allclose(d[1][3], [0.42, 0, 0], atol=1e-6)
    assert np.allclose(d[2][2], [0, 0.42, 0], atol=1e-6) and np.allclose(d[2][3], [0.63, 0, 0], atol=1e-6)
    # a viseme without a table reaches the face through its low-level FAPs and their tables
    seq = _high_sequence([((9, 0, 63, 0), (0, 0, 0, 0, 0, 0))])
    from mpeg4face.decoder.stream.high_level import viseme_values

    jaw = viseme_values(9)[2]
    assert jaw > 0
    got = PoseSource(seq, rig).pose(0).positions.astype(np.float64)
    assert np.allclose(got[0], _pose(rig, open_jaw=jaw, **{
        tables.fap(k + 1).name: v for k, v in enumerate(viseme_values(9)) if k != 2 and v})[0], atol=1e-6)


def test_json_form_gives_the_same_tables(tmp_path, head, model):
    _, _, rig_v = model
    (tmp_path / "scene.wrl").write_text("#VRML V2.0 utf8\n" + SCENE.split("[", 1)[1].rsplit("]", 1)[0])
    doc = {"feature_points": {k: list(map(float, v)) for k, v in head.feature_point_positions().items()},
           "face_scene_graph": "scene.wrl",
           "face_def_tables": [
               {"fap": "open_jaw", "meshes": [{"node": "QuadMesh", "interval_borders": [-100, 0, 100, 200],
                                               "coord_index": [0, 1],
                                               "displacements": [[0, 1, 0], [0, -1, 0], [0, -2, 0],
                                                                 [0.5, 0, 0], [0, -1, 0], [0, 0, 3]]}]},
               {"fap": 49, "transforms": [{"node": "Box", "field": "rotation", "rotation": [0, 1, 0, 1]}]}]}
    (tmp_path / "face.json").write_text(json.dumps(doc))
    fdp = read_fdp(tmp_path / "face.json")
    assert fdp.is_substitute and len(fdp.face_tables) == 2
    _, rig = substitute_model(fdp, head)
    for faps in ({"open_jaw": 150}, {"open_jaw": -250, "head_yaw": 30000}):
        assert np.allclose(_pose(rig, **faps), _pose(rig_v, **faps), atol=1e-6)
    # and the tables written back as scene text read the same
    again = parse_fdp(fdp_text(head, body=[fdp.tables_text.strip()[1:-1]]), "again.wrl")
    _, rig2 = substitute_model(again, head)
    assert np.allclose(_pose(rig2, open_jaw=-250, head_yaw=30000), _pose(rig, open_jaw=-250, head_yaw=30000),
                       atol=1e-6)


@pytest.mark.parametrize("body, message", [
    (JAW.replace("[ -100 0 100 200 ]", "[ -100 0 100 100 ]"), "must increase"),
    (JAW.replace("[ -100 0 100 200 ]", "[ 10 100 200 300 ]"), "border 0"),
    (JAW.replace("0 0 3 ]", "]"), "2 vertices x 3 intervals need 6"),
    (JAW.replace("coordIndex [ 0 1 ]", "coordIndex [ 0 7 ]"), "vertex 7 of a face set of 4"),
    (JAW.replace("USE QuadMesh", "USE Nowhere"), "Nowhere"),
    (JAW.replace("USE QuadMesh", "USE Box"), "must be a IndexedFaceSet"),
    (JAW.replace("fapID 3", "fapID 0"), "FAPs are numbered 1 to 68"),
    (JAW.replace("fapID 3", "fapID 69"), "FAPs are numbered 1 to 68"),
    (VISEME.replace("highLevelSelect 3", "highLevelSelect 15"), "highLevelSelect 1..14"),
    (YAW.replace("fieldId 1", "fieldId 4"), "fieldId 4"),
    (YAW.replace("rotationDef 0 1 0 1", "rotationDef 0 1 0"), "rotationDef must be 4 numbers"),
    (JAW.replace("[ -100 0 100 200 ]", "[ -1e300 0 100 200 ]"), "beyond"),
])
def test_bad_tables_are_refused_with_the_line(head, body, message):
    with pytest.raises(InputError, match=message) as got:
        parse_fdp(fdp_text(head, body=(body,)), "bad.wrl")
    assert "bad.wrl" in str(got.value) and ":" in str(got.value).split("bad.wrl", 1)[1][:3]


def test_too_many_tables_and_displacements_are_refused(head, monkeypatch):
    many = [JAW.replace("fapID 3", f"fapID {k}") for k in range(3, 69)] + [JAW]
    with pytest.raises(InputError, match="two FaceDefTables"):
        parse_fdp(fdp_text(head, body=many), "dup.wrl")
    monkeypatch.setattr(fat, "MAX_FAT_DISPLACEMENTS", 10)
    with pytest.raises(InputError, match="more than 10 displacements"):
        parse_fdp(fdp_text(head, body=[JAW.replace("fapID 3", f"fapID {k}") for k in (3, 4)]), "big.wrl")


def test_cli_refuses_a_bad_table_with_status_2(tmp_path, head):
    bad = tmp_path / "bad.wrl"
    bad.write_text(fdp_text(head, body=(JAW.replace("fapID 3", "fapID 69"),)))
    r = run_cli("render", "--fdp", str(bad), "--out", str(tmp_path / "x.png"), "--size", "64x64")
    assert r.returncode == 2 and "fapID 69" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "x.png").exists()


FIT_TEXT = """Face { fdp USE F fit FIT {
  FAPs [ 4 -1 51 -1 12 13 -1 59 60 -1 ]
  Graph [ 0 1 2 3 ]
  numeratorTerms [ 1 1 2 ]  denominatorTerms [ 0 0 1 ]
  numeratorExp [ 1  1 0  1 0 0 1 ]  denominatorExp [ 0 0 ]
  numeratorImpulse [ 0 0 0 2 ]
  numeratorCoefs [ 0.9 1 0.5 0.25 ]  denominatorCoefs [ 2 ]
} }"""


def test_fit_is_read_and_written_back(head):
    fdp = parse_fdp(fdp_text(head, body=(JAW,), extra=FIT_TEXT), "fit.wrl")
    fit = fdp.fit
    assert fit.nodes == ((4,), (51,), (12, 13), (59, 60))
    assert fit.links == ((0, 1), (2, 3)) and fit.targets == (51, 59, 60)
    r = fit.rules[2]
    assert r.parents == (12, 13) and r.target == 60
    assert np.array_equal(r.numerator_exp, [[1, 0], [0, 1]]) and np.array_equal(r.numerator_impulse, [0, 2])
    again = parse_fdp(fdp_text(head, body=(JAW,), extra=fat.format_fit(fit)), "again.wrl").fit
    assert again.nodes == fit.nodes and again.links == fit.links
    for a, b in zip(again.rules, fit.rules):
        assert a.target == b.target and np.array_equal(a.numerator_coefs, b.numerator_coefs)
        assert np.array_equal(a.denominator_exp, b.denominator_exp)


@pytest.mark.parametrize("change, message", [
    (("Graph [ 0 1 2 3 ]", "Graph [ 0 1 2 9 ]"), "node that FAPs does not define"),
    (("numeratorTerms [ 1 1 2 ]", "numeratorTerms [ 1 1 ]"), "one count per link and child FAP"),
    (("numeratorExp [ 1  1 0  1 0 0 1 ]", "numeratorExp [ 1  1 0  1 0 0 ]"), "numeratorExp holds 6"),
    (("numeratorExp [ 1 ", "numeratorExp [ 16 "), "exponents run 0..15"),
    (("FAPs [ 4 -1", "FAPs [ 1 -1"), "FAPs 1 and 2"),
    (("numeratorImpulse [ 0 0 0 2 ]", "numeratorImpulse [ 0 0 0 3 ]"), "numeratorImpulse"),
])
def test_bad_fit_is_refused(head, change, message):
    with pytest.raises(InputError, match=message):
        parse_fdp(fdp_text(head, body=(JAW,), extra=FIT_TEXT.replace(*change)), "fit.wrl")


def test_substitute_model_renders_and_moves(ctx, head, model):
    from mpeg4face.render.offscreen import OffscreenRenderer

    _, own, rig = model
    r = OffscreenRenderer((128, 128), samples=4, ctx=ctx, head=own)
    try:
        cam = r.camera("front")
        rest = r.render(positions=rig.pose(np.zeros(68)).positions, camera=cam)
        v = np.zeros(68)
        v[2] = 400                                                         # the quad's lower corners drop
        moved = r.render(positions=rig.pose(v).positions, camera=cam)
    finally:
        r.release()
    red = lambda img: (img[..., 0] > 150) & (img[..., 1] < 110)
    rows = lambda m: np.flatnonzero(m.any(axis=1))
    assert red(rest).sum() > 2000
    assert rows(red(moved)).max() > rows(red(rest)).max() + 3              # its lower edge went down
    assert abs(rows(red(moved)).min() - rows(red(rest)).min()) <= 1         # its top stayed


# ----------------------------------------------------------------- over the network

TEXTURED = SCENE.replace("appearance Appearance { material Material { diffuseColor 0.8 0.2 0.2 } }",
                         'appearance Appearance { texture ImageTexture { url "skin.png" } }').replace(
    "coordIndex [ 0 1 2 3 -1 ]", "coordIndex [ 0 1 2 3 -1 ] texCoord TextureCoordinate { point [ 0 0, 1 0, 1 1, 0 1 ] }")


def _textured_fdp(head):
    fdp = parse_fdp(fdp_text(head, scene=TEXTURED, extra=fat.format_fit(fat.default_fit())), "tex.wrl")
    fdp.scene_images["skin.png"] = np.full((8, 8, 3), (200, 40, 40), np.uint8)
    return fdp


def test_a_substitute_model_and_its_fit_cross_the_wire(head):
    from mpeg4face.decoder.fdp.wire import pack_fdp, unpack_fdp

    fdp = _textured_fdp(head)
    back = unpack_fdp(pack_fdp(fdp), "net")
    assert back.is_substitute and set(back.scene_images) == {"skin.png"}
    assert np.array_equal(back.scene_images["skin.png"], fdp.scene_images["skin.png"])
    assert len(back.fit.rules) == len(fdp.fit.rules)
    _, rig_a = substitute_model(fdp, head)
    b, rig_b = substitute_model(back, head)
    v = np.zeros(68)
    v[[2, 48, 32]] = (150, 20000, 40)
    assert np.allclose(rig_a.pose(v).positions, rig_b.pose(v).positions, atol=1e-5)
    assert b.texture is not None
    # a plain FDP keeps its FIT in the JSON part
    plain = read_fdp(str(Path(__file__).parents[1] / "samples" / "person.wrl"))
    plain.fit = fat.default_fit()
    assert unpack_fdp(pack_fdp(plain), "net").fit.targets == plain.fit.targets


def _blob(parts):
    import struct
    import zlib

    return zlib.compress(b"".join(struct.pack(">BI", k, len(d)) + d for k, d in parts))


@pytest.mark.parametrize("parts, message", [
    ([(5, b"FDP { }")], "not VRML text"),
    ([(5, b"#VRML V2.0 utf8\nFDP { featurePointsCoord Coordinate { point [ 0 0 0, 1 0 0, 0 1 0, 0 0 1 ] } }")],
     "no substitute model"),
    ([(6, b"\x00\x00")], "without a substitute model"),
    (None, r"parts \[1\]"),
    ("missing", "was not sent"),
    ("truncated", "runs past the end"),
    ("many", "at most 16"),
    ("trailing", "after the last image"),
])
def test_hostile_substitute_blobs_are_refused(head, parts, message):
    import struct

    from mpeg4face.decoder.fdp.definition import format_fdp_vrml
    from mpeg4face.decoder.fdp.wire import unpack_fdp

    text = format_fdp_vrml(_textured_fdp(head)).encode()
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.zeros((16, 16, 3), np.uint8)).save(buf, format="PNG")
    png = buf.getvalue()
    one = struct.pack(">H", 8) + b"skin.png" + struct.pack(">I", len(png)) + png
    if parts is None:
        parts = [(5, text), (1, b"{}")]
    elif parts == "missing":
        parts = [(5, text)]
    elif parts == "truncated":
        parts = [(5, text), (6, struct.pack(">H", 1) + one[:-5])]
    elif parts == "many":
        parts = [(5, text), (6, struct.pack(">H", 17) + one)]
    elif parts == "trailing":
        parts = [(5, text), (6, struct.pack(">H", 1) + one + b"xx")]
    with pytest.raises(InputError, match=message):
        unpack_fdp(_blob(parts), "net")


def test_the_receiver_animates_a_participant_s_substitute_model(head):
    from callkit import speech
    from mpeg4face.decoder.fdp.wire import pack_fdp
    from mpeg4face.decoder.receiver import Receiver
    from mpeg4face.decoder.stream import protocol as proto
    from mpeg4face.decoder.stream.live import LiveEncoder

    t0 = 1.8e9
    now = [t0]
    rx = Receiver(clock=lambda: now[0], personalise=True, background=False)
    seq = speech()
    enc = LiveEncoder(seq.fps)
    rx.feed(proto.joined(0, proto.SessionMeta("ann", seq.fps, 1, 25, t0, "s"), pack_fdp(_textured_fdp(head))))
    assert rx.wait_personalised(5)
    moved = []
    for i in range(40):
        au, _ = enc.encode(i, seq.masks[i], seq.values[i], seq.visemes[i], seq.expressions[i])
        now[0] = t0 + i / seq.fps + 0.003
        rx.feed(proto.relayed_au(0, proto.au(i, au.payload, au.random_access)))
        v = rx.view("ann")
        assert v.head.n_vertices == 12 and v.health.personalised
        moved.append(float(np.abs(v.pose.positions[:2, 1] - v.head.positions[:2, 1]).max()))
    assert max(moved) > 1e-3                                     # the quad's corners follow open_jaw


def test_vertex_colours_colour_the_model(head):
    coloured = SCENE.replace("coordIndex [ 0 1 2 3 -1 ]",
                             "coordIndex [ 0 1 2 3 -1 ] color Color { color [ 1 0 0, 0 1 0, 0 0 1, 1 1 1 ] }")
    own, _ = substitute_model(parse_fdp(fdp_text(head, scene=coloured), "c.wrl"), head)
    assert np.allclose(own.albedo[:4], [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]], atol=1e-6)
    plain, _ = substitute_model(parse_fdp(fdp_text(head), "p.wrl"), head)
    assert np.allclose(plain.albedo[:4], plain.albedo[0]) and plain.albedo[0, 0] > 3 * plain.albedo[0, 1]
    # colours by colorIndex are not read: the Material's colour then
    indexed = coloured.replace("color Color {", "colorIndex [ 0 1 2 3 -1 ] color Color {")
    own, _ = substitute_model(parse_fdp(fdp_text(head, scene=indexed), "i.wrl"), head)
    assert np.allclose(own.albedo[:4], plain.albedo[:4])
    with pytest.raises(InputError, match="3 colours for 4 points"):
        substitute_model(parse_fdp(fdp_text(head, scene=coloured.replace(", 1 1 1 ]", " ]")), "short.wrl"), head)
