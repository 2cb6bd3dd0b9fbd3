"""Reading FDPs: the MPEG-4 FDP node, the feature-point text form and JSON."""
import numpy as np
import pytest
from mpeg4face.decoder.errors import InputError
from mpeg4face.decoder.face import tables
from mpeg4face.decoder.fdp.definition import (
    FaceDefinition,
    format_fdp_json,
    format_fdp_text,
    format_fdp_vrml,
    parse_fdp,
    read_fdp,
)

LABELS = tables.feature_point_labels()


def _points(n=84, seed=0):
    rng = np.random.default_rng(seed)
    return {k: rng.uniform(-100, 100, 3) for k in LABELS[:n]}


def test_vrml_fdp_node_with_the_usual_decorations():
    pts = [f"{i}.0 {i * i * 0.01:.2f} {-i}" for i in range(84)]
    pts[5] = "-10000 -10000 -10000"          # absent
    text = ("#VRML V2.0 utf8\n# a face\nDEF Face Group { children [ ] }\n"
            "DEF myFdp FDP {\n  featurePointsCoord DEF C Coordinate {\n    point [\n      "
            + ",\n      ".join(pts) + "\n    ]\n  }\n"
            "  textureCoord TextureCoordinate { point [ 0.5 0.5, 0.1 0.2 ] }\n"
            '  faceSceneGraph [ Shape { appearance Appearance { texture ImageTexture { url "face.png" } } } ]\n'
            "  useOrthoTexture TRUE\n}\n")
    f = parse_fdp(text, "face.wrl")
    assert len(f.points) == 83 and "2.6" not in f.points
    assert np.allclose(f.points["2.1"], (0, 0, 0)) and np.allclose(f.points["11.6"], (83, 68.89, -83))
    assert np.allclose(f.texture_coords["2.2"], (0.1, 0.2)) and len(f.texture_coords) == 2
    assert f.texture_image == "face.png" and f.use_ortho_texture is True


def test_short_vrml_point_list_leaves_the_rest_absent():
    text = "FDP { featurePointsCoord Coordinate { point [ 0 0 0, 1 0 0, 0 1 0, 0 0 1, 1 1 1 ] } }"
    f = parse_fdp(text, "short.wrl")
    assert f.labels() == list(LABELS[:5])


def test_text_form_with_header_comments_visage_extras_and_absent_points():
    text = ("# FDP file, created by hand\n1.0 alice 0 0 0 0 0 0\n"
            "2.1 1 2 3 0.15\n2.2 4 5 6\n3.1 -10000 -10000 -10000\n4.1 7 8 9  # brow\n"
            "12.1 0 0 0\n5.1 1 1 1\nNUL 2\nUL 0 0 0\nUL 1 1 1\n9.3 2 2 2\n")
    f = parse_fdp(text, "alice.fdp")
    assert f.labels() == ["2.1", "2.2", "4.1", "5.1", "9.3"]
    assert np.allclose(f.points["4.1"], (7, 8, 9))
    assert any("group 12" in w for w in f.warnings)


def test_json_form_with_nulls_and_the_later_keys():
    text = ('{"feature_points": {"2.1": [0, 0, 0], "2.2": [1, 0, 0], "3.5": null, "9.3": [0, 1, 0], '
            '"11.4": [0, 0, 1], "4.1": [-10001, 0, 0]}, "texture": {"image": "me.png", "coords": {"2.1": [0.5, 0.6]}},'
            ' "calibration_mesh": "scan.obj"}')
    f = parse_fdp(text, "me.json")
    assert f.labels() == ["2.1", "2.2", "9.3", "11.4"]
    assert f.texture_image == "me.png" and f.calibration_mesh == "scan.obj"
    assert np.allclose(f.texture_coords["2.1"], (0.5, 0.6))


@pytest.mark.parametrize("fmt", [format_fdp_vrml, format_fdp_text, format_fdp_json])
def test_writers_round_trip(fmt):
    pts = _points(40)
    f = FaceDefinition(pts, "x")
    g = parse_fdp(fmt(f), "rt")
    assert g.labels() == f.labels()
    for k in pts:
        assert np.allclose(g.points[k], pts[k], rtol=1e-5, atol=1e-3)


@pytest.mark.parametrize("text, line, words", [
    ("2.1 0 0 0\n2.2 1 0 0\n2.1 0 1 0\n3.1 0 0 1\n", 3, "given twice"),
    ("2.1 0 0 0\n2.2 1 0 0\n13.1 0 1 0\n3.1 0 0 1\n", 3, "unknown feature point"),
    ("2.1 0 0 0\n2.2 1 0 nan\n2.3 0 1 0\n3.1 0 0 1\n", 2, "not finite"),
    ("2.1 0 0 0\n2.2 1 x 0\n2.3 0 1 0\n3.1 0 0 1\n", 2, "not a number"),
    ("2.1 0 0 0\n2.2 1 0 0\n2.3 0 1 0\n", None, "at least 4"),
    ("2.1 1 1 1\n2.2 1 1 1\n2.3 1 1 1\n3.1 1 1 1\n", None, "one place"),
    ("2.1 0 0 0\n2.2 1 0 0\n2.3 2 0 0\n3.1 3 0 0\n", None, "one line"),
    ("FDP { featurePointsCoord Coordinate { point [ 0 0 0, 1 0 0, 0 1 ] } }", 1, "multiple of 3"),
    ("FDP { featurePointsCoord Coordinate { point [ 0 0 0, 1 0 0,\n 0 1 0, a b c ] } }", 2, "not a number"),
    ("FDP { featurePointsCoord Box { size 1 1 1 } }", 1, "Coordinate node"),
    ("FDP { featurePointsCoord Coordinate { point [ 0 0 0", None, "end of the FDP node"),
    ("FDP { useOrthoTexture MAYBE }", 1, "TRUE or FALSE"),
    ('{"feature_points": {"2.1": [0, 0]}}', None, "[x, y, z]"),
    ('{"feature_points": [1, 2]}', None, "feature_points"),
    ('{"feature_points": {"2.1": [0, 0, 0],}', 1, "invalid JSON"),
])
def test_bad_fdps_name_the_file_and_line(text, line, words):
    with pytest.raises(InputError) as e:
        parse_fdp(text, "bad.fdp")
    assert words in str(e.value), str(e.value)
    assert e.value.source == "bad.fdp"
    if line is not None:
        assert e.value.line == line


def test_read_fdp_files(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_fdp(tmp_path / "none.fdp")
    f = tmp_path / "face.json"
    f.write_text('{"feature_points": {"2.1": [0, 0, 0], "2.2": [1, 0, 0], "9.3": [0, 1, 0], "11.4": [0, 0, 1]},'
                 ' "calibration_mesh": "scan.obj"}')
    # the files an FDP names are read with it (relative to the FDP file): personalisation
    # then opens none
    with pytest.raises(InputError, match="not found") as e:
        read_fdp(f)
    assert e.value.source == str(tmp_path / "scan.obj")
    (tmp_path / "scan.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 2 3 4\nf 1 4 3\n")
    d = read_fdp(f)
    assert d.calibration_mesh == str(tmp_path / "scan.obj")
    assert d.calibration is not None and len(d.calibration.triangles) == 4
