"""Regression tests for the reproducers of the independent fuzzing campaign
(``shared/repro/calls-and-inputs``): every input is built here, so nothing skips."""
from __future__ import annotations

import struct
import threading
import time

import numpy as np
import pytest


def _returns_within(fn, seconds: float):
    """Runs ``fn()`` in a thread; fails when it has not returned after ``seconds`` (a
    hang leaves a daemon thread behind, not a stuck test run)."""
    box = {}

    def run():
        try:
            box["value"] = fn()
        except BaseException as exc:  # noqa: BLE001 - handed to the test
            box["error"] = exc

    t = threading.Thread(target=run, daemon=True)
    t0 = time.perf_counter()
    t.start()
    t.join(seconds)
    assert not t.is_alive(), f"still running after {seconds} s"
    if "error" in box:
        raise box["error"]
    return box.get("value"), time.perf_counter() - t0


# --------------------------------------------------------------------- 1. VMC: OSC bundles
def _osc_string(s: bytes) -> bytes:
    s += b"\x00"
    return s + b"\x00" * (-len(s) % 4)


def _osc_msg(address: str, *args) -> bytes:
    tags, body = ",", b""
    for a in args:
        if isinstance(a, str):
            tags, body = tags + "s", body + _osc_string(a.encode())
        else:
            tags, body = tags + "f", body + struct.pack(">f", a)
    return _osc_string(address.encode()) + _osc_string(tags.encode()) + body


def _osc_bundle(*elements: bytes, sizes=None) -> bytes:
    out = b"#bundle\x00" + b"\x00" * 7 + b"\x01"
    for k, e in enumerate(elements):
        n = len(e) if sizes is None or sizes[k] is None else sizes[k]
        out += struct.pack(">i", n) + e
    return out


def test_vmc_bundle_with_an_element_size_of_minus_4_is_dropped_at_once():
    from mpeg4face.encoder.vmc import VmcFaces

    datagram = b"#bundle\x00" + b"\x00" * 8 + struct.pack(">i", -4)
    assert len(datagram) == 20
    faces = VmcFaces()
    _, took = _returns_within(lambda: faces.feed(datagram), 1.0)
    assert faces.malformed == 1 and faces.faces == 0
    # and the listener still works afterwards
    faces.feed(_osc_bundle(_osc_msg("/VMC/Ext/Blend/Val", "jawOpen", 0.5), _osc_msg("/VMC/Ext/Blend/Apply")))
    assert faces.faces == 1 and faces.malformed == 1


@pytest.mark.parametrize("size", [-4, -1, 0, 2, 7, 1 << 30, -(1 << 31)])
def test_vmc_bad_element_sizes_are_counted(size):
    from mpeg4face.encoder.vmc import VmcFaces

    faces = VmcFaces()
    apply = _osc_msg("/VMC/Ext/Blend/Apply")
    _returns_within(lambda: faces.feed(_osc_bundle(apply, apply, sizes=[None, size])), 1.0)
    assert faces.malformed == 1 and faces.faces == 0          # dropped whole


def test_vmc_element_counts_and_nesting_are_bounded():
    from mpeg4face.encoder.vmc import MAX_BUNDLE_DEPTH, MAX_OSC_ELEMENTS, VmcFaces

    apply = _osc_msg("/VMC/Ext/Blend/Apply")          # 24 bytes: "/VMC/Ext/Blend/Apply\0..." and ","
    faces = VmcFaces()
    faces.feed(_osc_bundle(*[b"/\x00\x00\x00"] * (MAX_OSC_ELEMENTS + 1)))
    assert faces.malformed == 1
    faces.feed(_osc_bundle(*[b"/\x00\x00\x00"] * (MAX_OSC_ELEMENTS - 1), apply))
    assert faces.malformed == 1 and faces.faces == 1 and faces.ignored == MAX_OSC_ELEMENTS - 1
    nested = apply
    for _ in range(MAX_BUNDLE_DEPTH + 1):
        nested = _osc_bundle(nested)
    faces.feed(nested)
    assert faces.faces == 2                                       # top bundle + MAX_BUNDLE_DEPTH inside
    faces.feed(_osc_bundle(nested))
    assert faces.malformed == 2 and faces.faces == 2


def test_vmc_random_bundles_return_within_a_second():
    from mpeg4face.encoder.vmc import MAX_DATAGRAM, VmcFaces

    rng = np.random.default_rng(7)
    faces = VmcFaces()
    leaves = [_osc_msg("/VMC/Ext/Blend/Val", "jawOpen", 0.25), _osc_msg("/VMC/Ext/Blend/Apply"),
              b"/\x00\x00\x00", b"#bundle\x00", b"\x00" * 4]

    def bundle(depth):
        elements, sizes = [], []
        for _ in range(int(rng.integers(0, 5))):
            e = bundle(depth + 1) if depth < 7 and rng.random() < 0.4 else leaves[int(rng.integers(len(leaves)))]
            elements.append(e)
            r = rng.random()
            sizes.append(None if r < 0.6 else int(rng.choice([-4, -8, -1, 0, 3, 1 << 31 - 1, -(1 << 31),
                                                               len(e) + 4, len(e) - 4])))
        b = _osc_bundle(*elements, sizes=sizes)
        if rng.random() < 0.2:                            # truncated, or with a random tail
            b = b[: int(rng.integers(8, len(b) + 1))] if rng.random() < 0.5 else b + rng.bytes(int(rng.integers(1, 9)))
        return b

    worst = 0.0
    for _ in range(400):
        d = bundle(0)[:MAX_DATAGRAM]
        _, took = _returns_within(lambda: faces.feed(d), 1.0)
        worst = max(worst, took)
    assert worst < 1.0
    assert faces.malformed > 50 and faces.faces > 10
    assert np.all((faces.latest() >= 0) & (faces.latest() <= 1))


# --------------------------------------------------------------------- substitute models: a small one, built here
_SCENE = """
    DEF Quad Shape {
      appearance Appearance { material Material { diffuseColor 0.8 0.2 0.2 } }
      geometry DEF QuadMesh IndexedFaceSet {
        coord Coordinate { point [ -1 -1 0, 1 -1 0, 1 1 0, -1 1 %(z)s ] }
        coordIndex [ 0 1 2 3 -1 ]
      }
    }
    DEF Box Transform {
      translation %(t)s
      scale %(s)s
      children [ Shape { geometry DEF Cube IndexedFaceSet {
        coord Coordinate { point [ -0.5 -0.5 -0.5, 0.5 -0.5 -0.5, 0.5 0.5 -0.5, -0.5 0.5 -0.5,
                                   -0.5 -0.5 0.5, 0.5 -0.5 0.5, 0.5 0.5 0.5, -0.5 0.5 0.5 ] }
        coordIndex [ 0 3 2 1 -1, 4 5 6 7 -1, 0 1 5 4 -1, 2 3 7 6 -1, 1 2 6 5 -1, 0 4 7 3 -1 ]
      } } ]
    }
"""
_TABLES = """FaceDefTables { fapID 3 faceDefMesh [ FaceDefMesh {
        faceSceneGraphNode USE QuadMesh
        intervalBorders [ -100 0 100 200 ]
        coordIndex [ 0 1 ]
        displacements [ 0 1 0, 0 -1 0, 0 -2 0,   0.5 0 0, 0 -1 0, 0 0 3 ] } ] }
    FaceDefTables { fapID 33 faceDefTransform [ FaceDefTransform { faceSceneGraphNode USE Box fieldId 3
        translationDef 0 2 0 } ] }"""
_TABLES_JSON = [{"fap": 3, "meshes": [{"node": "QuadMesh", "interval_borders": [-100, 0, 100, 200],
                                       "coord_index": [0, 1],
                                       "displacements": [[0, 1, 0], [0, -1, 0], [0, -2, 0], [0.5, 0, 0], [0, -1, 0],
                                                         [0, 0, 3]]}]},
                {"fap": 33, "transforms": [{"node": "Box", "field": "translation", "translation": [0, 2, 0]}]}]


def _feature_points() -> dict:
    from mpeg4face.decoder.face import tables

    rng = np.random.default_rng(3)
    labels = tables.feature_point_labels()
    return {k: rng.normal(0, 1, 3).round(4).tolist() for k in labels[:30]}


def _substitute_vrml(scene: str | None = None, z="0", t="0 0 -2", s="1 1 1", tables=_TABLES) -> str:
    from mpeg4face.decoder.face import tables as fb

    pts = _feature_points()
    rows = ",\n".join(" ".join(str(c) for c in pts[k]) if k in pts else "-10000 -10000 -10000"
                      for k in fb.feature_point_labels())
    scene = _SCENE % {"z": z, "t": t, "s": s} if scene is None else scene
    return (f"#VRML V2.0 utf8\nFDP {{\n  featurePointsCoord Coordinate {{ point [ {rows} ] }}\n"
            f"  faceSceneGraph [\n{scene}\n  ]\n  faceDefTables [\n{tables}\n  ]\n}}\n")


def _substitute_json(folder, scene: str | None = None, **fields) -> str:
    import json

    scene = _SCENE % {"z": "0", "t": "0 0 -2", "s": "1 1 1"} if scene is None else scene
    (folder / "scene.wrl").write_text("#VRML V2.0 utf8\n" + scene)
    doc = {"feature_points": _feature_points(), "face_scene_graph": "scene.wrl", "face_def_tables": _TABLES_JSON}
    doc.update(fields)
    (folder / "face.json").write_text(json.dumps(doc))
    return str(folder / "face.json")


def _substitute_blob(text: str) -> bytes:
    import zlib

    data = text.encode()
    return zlib.compress(struct.pack(">BI", 5, len(data)) + data)


# --------------------------------------------------------------------- 2. coordinates of a substitute model
def test_a_substitute_vertex_of_1e100_is_refused_when_read_with_file_and_line(tmp_path):
    from mpeg4face.decoder.errors import InputError
    from mpeg4face.decoder.fdp.definition import read_fdp
    from mpeg4face.decoder.fdp.wire import unpack_fdp

    text = _substitute_vrml(z="1e100")
    path = tmp_path / "a.wrl"
    path.write_text(text)
    line = next(k for k, l in enumerate(text.splitlines(), 1) if "1e100" in l)
    with pytest.raises(InputError) as e:
        read_fdp(path)
    assert e.value.source == str(path) and e.value.line == line
    assert "1e+12" in str(e.value) and "Coordinate.point 3" in str(e.value)
    with pytest.raises(InputError, match="beyond"):            # the same over the network
        unpack_fdp(_substitute_blob(text))
    scene = _SCENE % {"z": "-1e100", "t": "0 0 -2", "s": "1 1 1"}
    with pytest.raises(InputError, match="beyond") as e:        # and in the JSON form's scene file
        read_fdp(_substitute_json(tmp_path, scene))
    assert e.value.source.endswith("face.json") or e.value.source.endswith("scene.wrl")


@pytest.mark.parametrize("fields, message", [
    ({"t": "0 0 1e100"}, "Transform.translation"),
    ({"t": "0 0 2e12"}, "Transform.translation"),
    ({"s": "1 1e7 1"}, "Transform.scale"),
    ({"z": "9e11", "s": "1e6 1e6 1e6"}, None),                     # (the quad is outside the Transform: fine)
])
def test_substitute_transforms_are_bounded(fields, message):
    from mpeg4face.decoder.errors import InputError
    from mpeg4face.decoder.fdp.definition import parse_fdp

    text = _substitute_vrml(**fields)
    if message is None:
        parse_fdp(text, "t.wrl")
        return
    with pytest.raises(InputError, match=message) as e:
        parse_fdp(text, "t.wrl")
    assert e.value.line is not None


def test_a_vertex_beyond_the_bound_after_its_transforms_is_refused():
    from mpeg4face.decoder.errors import InputError
    from mpeg4face.decoder.fdp.definition import parse_fdp

    big = ("Transform { scale 1e6 1e6 1e6 children [ Transform { scale 1e6 1e6 1e6 children [ "
           "Transform { scale 10 10 10 children [ USE Quad ] } ] } ] }")
    scene = _SCENE % {"z": "0", "t": "0 0 -2", "s": "1 1 1"} + big
    with pytest.raises(InputError, match="after its Transforms"):
        parse_fdp(_substitute_vrml(scene), "t.wrl")
    small = big.replace("scale 10 10 10 children [ USE", "scale 0.5 0.5 0.5 children [ USE")
    parse_fdp(_substitute_vrml(_SCENE % {"z": "0", "t": "0 0 -2", "s": "1 1 1"} + small), "t.wrl")


def test_export_of_a_substitute_vertex_of_1e100_exits_2_with_one_line(tmp_path):
    from conftest import run_cli

    (tmp_path / "a.wrl").write_text(_substitute_vrml(z="1e100"))
    out = tmp_path / "a.obj"
    r = run_cli("export", "--fdp", str(tmp_path / "a.wrl"), "--out", str(out))
    assert r.returncode == 2, r.stderr
    assert "Coordinate.point 3" in r.stderr and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()


# --------------------------------------------------------------------- 3. one grammar for files and the wire
def test_a_stray_bracket_in_a_json_fdp_s_scene_graph_is_refused_naming_file_and_line(tmp_path):
    from mpeg4face.decoder.errors import InputError
    from mpeg4face.decoder.fdp.definition import read_fdp

    scene = _SCENE % {"z": "0", "t": "0 0 -2", "s": "1 1 1"}
    stray = scene.replace("    DEF Box Transform", "    ] DEF Box Transform")
    with pytest.raises(InputError, match=r"unexpected '\]'") as e:
        read_fdp(_substitute_json(tmp_path, stray))
    assert e.value.source.endswith("scene.wrl")
    assert e.value.line == 1 + next(k for k, l in enumerate(stray.splitlines(), 1) if "] DEF Box" in l)
    for bad in ("[ " + scene + " ] ]", "[ " + scene, scene + " [ ]", "[ ] " + scene, "[ " + scene + " ] [ ]"):
        with pytest.raises(InputError):
            read_fdp(_substitute_json(tmp_path, bad))
    fdp = read_fdp(_substitute_json(tmp_path, "[ " + scene + " ]"))      # one list: the MFNode form
    assert fdp.is_substitute


def test_a_node_after_the_scene_graph_list_is_refused_not_skipped_as_a_field():
    from mpeg4face.decoder.errors import InputError
    from mpeg4face.decoder.fdp.definition import parse_fdp

    text = _substitute_vrml().replace("  ]\n  faceDefTables", "  ] DEF Extra Transform { }\n  faceDefTables", 1)
    line = next(k for k, l in enumerate(text.splitlines(), 1) if "DEF Extra" in l)
    with pytest.raises(InputError, match="unexpected 'DEF' in the FDP node") as e:
        parse_fdp(text, "x.wrl")
    assert e.value.line == line
    text = _substitute_vrml().replace("  ]\n  faceDefTables", "  ] ]\n  faceDefTables", 1)
    with pytest.raises(InputError, match=r"unexpected '\]'"):
        parse_fdp(text, "x.wrl")


def _same(a, b) -> None:
    """Two FaceDefinitions carry the same face (points, texture coordinates, tables,
    meshes, FIT)."""
    from mpeg4face.decoder.fdp import vrml

    assert a.labels() == b.labels()
    for k in a.labels():
        np.testing.assert_allclose(a.points[k], b.points[k], rtol=1e-8, atol=1e-12)
    assert a.is_substitute == b.is_substitute
    if a.is_substitute:
        assert [(t.fap, t.select) for t in a.face_tables] == [(t.fap, t.select) for t in b.face_tables]
        for s, t in zip(a.face_tables, b.face_tables):
            for m, n in zip(s.meshes, t.meshes):
                np.testing.assert_array_equal(m.coord_index, n.coord_index)
                np.testing.assert_allclose(m.displacements, n.displacements, rtol=1e-8)
        ia = vrml.face_set_instances(a.scene_nodes, "a")
        ib = vrml.face_set_instances(b.scene_nodes, "b")
        assert len(ia) == len(ib)
        for x, y in zip(ia, ib):
            np.testing.assert_allclose(x.mesh.positions, y.mesh.positions, rtol=1e-8, atol=1e-12)
            np.testing.assert_array_equal(x.mesh.triangles, y.mesh.triangles)
    else:
        assert sorted(a.texture_coords) == sorted(b.texture_coords)
    assert (a.fit is None) == (b.fit is None)


def _round_trip(fdp) -> None:
    from mpeg4face.decoder.fdp.wire import pack_fdp, unpack_fdp

    _same(fdp, unpack_fdp(pack_fdp(fdp), max_pixels=None))


def test_every_sample_fdp_survives_the_wire():
    import pathlib

    from mpeg4face.decoder.fdp.definition import read_fdp

    samples = pathlib.Path(__file__).resolve().parents[1] / "samples"
    paths = sorted(p for p in samples.iterdir() if p.suffix in (".json", ".wrl", ".txt", ".fdp"))
    assert len(paths) >= 4
    for p in paths:
        _round_trip(read_fdp(p))


def test_substitute_models_survive_the_wire(tmp_path):
    from mpeg4face.decoder.fdp.definition import parse_fdp, read_fdp

    _round_trip(parse_fdp(_substitute_vrml(), "s.wrl"))
    _round_trip(read_fdp(_substitute_json(tmp_path)))
    fit = {"FAPs": [4, -1, 51, -1], "Graph": [0, 1], "numeratorTerms": [1], "denominatorTerms": [0],
           "numeratorExp": [1], "denominatorExp": [], "numeratorImpulse": [0], "numeratorCoefs": [1.0],
           "denominatorCoefs": []}
    _round_trip(read_fdp(_substitute_json(tmp_path, fit=fit)))


# random scene graphs and token soup around the substitute model: whatever the file path
# accepts, the wire path must accept and give back the same face
_PIECES = ["]", "[", "{", "}", "NULL", "USE Quad", "USE QuadMesh", "Group { }", "Group { children [ USE Quad ] }",
           "Transform { translation 1 2 3 children [ USE Quad ] }", "# a comment ] [\n", '"a string ] ["',
           "WorldInfo { info [ \"x\" \"y\" ] }", ",", "\n", "DEF G Group { children [ ] }", "USE G", "Shape { }",
           "Transform { children USE Box }", "Switch { choice [ USE Quad ] }", "1 2 3", "TRUE", "DEF X",
           "Group { children [ Shape { geometry IndexedFaceSet { coord Coordinate { point [ 0 0 0, 1 0 0, 0 1 0 ] }"
           " coordIndex [ 0 1 2 ] } } ] }"]


def _soup(draw_list) -> str:
    base = _SCENE % {"z": "0", "t": "0 0 -2", "s": "1 1 1"}
    before, after = draw_list
    return " ".join(_PIECES[i] for i in before) + "\n" + base + "\n" + " ".join(_PIECES[i] for i in after)


def test_generated_substitute_models_read_from_files_survive_the_wire(tmp_path):
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st
    from mpeg4face.decoder.errors import InputError
    from mpeg4face.decoder.fdp.definition import parse_fdp, read_fdp

    folder = tmp_path
    pieces = st.lists(st.integers(0, len(_PIECES) - 1), max_size=6)
    counts = {"vrml": 0, "json": 0}

    @settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
    @given(pieces, pieces, st.booleans())
    def check(before, after, wrap):
        scene = _soup((before, after))
        if wrap:
            scene = "[ " + scene + " ]"
        try:
            fdp = parse_fdp(_substitute_vrml(scene), "s.wrl")
        except InputError:
            fdp = None
        if fdp is not None:
            counts["vrml"] += 1
            _round_trip(fdp)
        try:
            fdp = read_fdp(_substitute_json(folder, scene))
        except InputError:
            return
        counts["json"] += 1
        _round_trip(fdp)

    check()
    assert counts["vrml"] > 20 and counts["json"] > 20, counts


def test_mutated_sample_fdps_that_are_read_survive_the_wire(tmp_path):
    import pathlib

    from mpeg4face.decoder.errors import InputError
    from mpeg4face.decoder.fdp.definition import read_fdp

    samples = pathlib.Path(__file__).resolve().parents[1] / "samples"
    texts = {p.name: p.read_bytes() for p in samples.iterdir() if p.suffix in (".json", ".wrl")}
    for name in list(texts):
        if b"IndexedFaceSet" in texts[name] and len(texts[name]) > 200_000:
            del texts[name]                               # (a large calibration mesh: slow to repeat)
    rng = np.random.default_rng(5)
    tokens = [b"]", b"[", b"{", b"}", b" ", b"\n", b"#", b'"', b"-10000", b"1e12", b"1e13", b",", b"NULL", b"0"]
    accepted = 0
    for k in range(100):
        name = sorted(texts)[k % len(texts)]
        data = bytearray(texts[name])
        for _ in range(int(rng.integers(1, 4))):
            at = int(rng.integers(0, len(data)))
            if rng.random() < 0.5:
                data[at:at + int(rng.integers(0, 4))] = tokens[int(rng.integers(len(tokens)))]
            else:
                del data[at:at + int(rng.integers(1, 8))]
        path = samples / name if False else tmp_path / name
        for other in samples.iterdir():                      # the images and meshes it names, beside it
            if other.suffix in (".png", ".jpg", ".obj") and not (tmp_path / other.name).exists():
                (tmp_path / other.name).write_bytes(other.read_bytes())
        path.write_bytes(bytes(data))
        try:
            fdp = read_fdp(path)
        except InputError:
            continue
        accepted += 1
        _round_trip(fdp)
    assert accepted > 20


# --------------------------------------------------------------------- 4. refusals at the size limit, in linear time
_RUNS = ['"', "\\", "[", "]", "{", "}", "1", "a", "#", "#\n", "\n", '\\"', '"\\', "1 ", "[ ", ",", "e"]


def _fdp_prefix() -> str:
    text = _substitute_vrml()
    return text[:text.index("  faceSceneGraph")]


@pytest.mark.parametrize("unit", _RUNS)
def test_a_run_at_the_fdp_size_limit_is_refused_or_read_in_well_under_a_second(unit):
    from mpeg4face.decoder.errors import InputError
    from mpeg4face.decoder.fdp.definition import parse_fdp
    from mpeg4face.decoder.limits import MAX_FDP_FILE_BYTES

    pre = _fdp_prefix()
    for text in (pre + unit * ((MAX_FDP_FILE_BYTES - len(pre)) // len(unit)) + "\n}\n",
                 pre + "faceSceneGraph [ " + unit * ((MAX_FDP_FILE_BYTES - len(pre)) // len(unit) - 20) + " ]\n}\n",
                 "#VRML V2.0 utf8\n" + unit * ((MAX_FDP_FILE_BYTES - 40) // len(unit)) + "\nFDP { }\n"):
        assert len(text.encode()) <= MAX_FDP_FILE_BYTES + 64
        t0 = time.process_time()
        try:
            parse_fdp(text, "run.wrl")
        except InputError as exc:
            assert "\n" not in str(exc) and len(str(exc)) < 400
        took = time.process_time() - t0
        # measured 0.15-0.5 s of CPU on a loaded 2-core machine (the quotes took 1.1-2.4 s at 1 MB before)
        assert took < 1.5, (unit, took)


def test_a_megabyte_of_quotes_in_an_fdp_is_refused_at_once():
    from mpeg4face.decoder.errors import InputError
    from mpeg4face.decoder.fdp.definition import parse_fdp

    text = _fdp_prefix() + '  faceSceneGraph [ ' + '"' * (1 << 20) + ' ]\n}\n'
    t0 = time.process_time()
    with pytest.raises(InputError, match="strings"):
        parse_fdp(text, "d.wrl")
    assert time.process_time() - t0 < 0.5


def test_vrml_surface_runs_are_refused_in_linear_time():
    from mpeg4face.decoder.errors import InputError
    from mpeg4face.decoder.fdp.surface import parse_surface
    from mpeg4face.decoder.limits import MAX_MESH_FILE_BYTES

    for unit in (b"[", b'"', b"\\\"", b"#\n", b"Group { } "):
        data = b"#VRML V2.0 utf8\n" + unit * ((MAX_MESH_FILE_BYTES - 20) // len(unit))
        t0 = time.process_time()
        with pytest.raises(InputError):
            parse_surface(data, "run.wrl", ".wrl")
        assert time.process_time() - t0 < 1.5, unit


def test_a_megabyte_line_of_numbers_is_refused_without_a_token_per_number():
    """The fuzzer's slow seeds: a megabyte line of ``1 `` (786,000 numbers) where no run
    of numbers may be, in a calibration VRML (top level, a node's field name) and in an
    FDP node.  A calibration mesh's runs are one token now (no string per number)."""
    from mpeg4face.decoder.errors import InputError
    from mpeg4face.decoder.fdp.definition import parse_fdp
    from mpeg4face.decoder.fdp.surface import parse_surface

    line = b"1 " * 393_000
    for data in (line, b"Shape { " + line + b"}", b"DEF " + line + b"Shape { }", b"Group { children [ " + line + b"] }"):
        t0 = time.process_time()
        with pytest.raises(InputError):
            parse_surface(data, "line.wrl", ".wrl")
        took = time.process_time() - t0
        assert took < 1.5, (data[:20], took)          # measured 0.1-0.2 s of CPU (0.4-0.65 s before, loaded)
    text = _fdp_prefix() + "  x " + line.decode() + "\n}\n"
    t0 = time.process_time()
    with pytest.raises(InputError, match="unexpected '1' in the FDP node"):
        parse_fdp(text, "line.wrl")
    assert time.process_time() - t0 < 1.5


def test_a_point_field_at_the_size_limit_is_read_or_refused_at_once():
    """32 MiB of numbers in a calibration mesh's point and coordIndex fields."""
    from mpeg4face.decoder.errors import InputError
    from mpeg4face.decoder.fdp.surface import parse_surface
    from mpeg4face.decoder.limits import MAX_MESH_FILE_BYTES

    head = b"Shape { geometry IndexedFaceSet { coord Coordinate { point [ "
    for body in (head + b"1 " * ((MAX_MESH_FILE_BYTES - 100) // 2) + b"] } } }",
                 head + b"0 0 0 1 0 0 0 1 0 ] } coordIndex [ " + b"0 1 2 -1 " * ((MAX_MESH_FILE_BYTES - 200) // 9)
                 + b"] } }"):
        assert len(body) <= MAX_MESH_FILE_BYTES
        t0 = time.process_time()
        with pytest.raises(InputError, match="tokens"):
            parse_surface(body, "big.wrl", ".wrl")
        assert time.process_time() - t0 < 1.5          # measured 0.4-0.55 s of CPU, loaded


# --------------------------------------------------------------------- 5. Xface's XML FDP, in any encoding, after any prolog
_XFACE = ('<xfdp>\n  <!--XFaceEd generated-->\n  <head><fapu ENS0="51" ES0="69" IRISD0="16" MNS0="30" MW0="50"/></head>\n'
          '  <fdp affects="alice.wrl_3" index="2395" name="2.1"></fdp>\n</xfdp>\n')
_DECL = '<?xml version="1.0" encoding="UTF-8" standalone="no" ?>\n'


@pytest.mark.parametrize("name, data", [
    ("utf16le-bom", b"\xff\xfe" + (_DECL + _XFACE).encode("utf-16-le")),
    ("utf16be-bom", b"\xfe\xff" + (_DECL + _XFACE).encode("utf-16-be")),
    ("utf16le", (_DECL + _XFACE).encode("utf-16-le")),
    ("utf32-bom", b"\xff\xfe\x00\x00" + (_DECL + _XFACE).encode("utf-32-le")),
    ("utf8-bom", b"\xef\xbb\xbf" + (_DECL + _XFACE).encode()),
    ("comment", (_DECL + "<!--" + "x" * 70_000 + "-->\n" + _XFACE).encode()),
    ("doctype", (_DECL + '<!DOCTYPE xfdp [\n' + '<!ENTITY e "v">\n' * 5000 + ']>\n' + _XFACE).encode()),
    ("prolog", (_DECL + "<?pi x?>\n<!-- a -->\n" * 3000 + _XFACE).encode()),
    ("utf16-comment", b"\xff\xfe" + (_DECL + "<!--" + "<face>" * 20_000 + "-->" + _XFACE).encode("utf-16-le")),
])
def test_an_xface_fdp_is_refused_with_the_xface_reason(tmp_path, name, data):
    from mpeg4face.decoder.errors import InputError
    from mpeg4face.decoder.fdp.definition import read_fdp

    path = tmp_path / f"{name}.fdp"
    path.write_bytes(data)
    with pytest.raises(InputError, match="Xface's XML FDP") as e:
        read_fdp(path)
    assert e.value.source == str(path)


def test_other_xml_keeps_its_reason_and_other_forms_read_in_utf16(tmp_path):
    import json

    from mpeg4face.decoder.errors import InputError
    from mpeg4face.decoder.fdp.definition import parse_fdp, read_fdp

    with pytest.raises(InputError, match="not one of the FDP forms"):
        parse_fdp(_DECL + "<!-- <xfdp> in a comment -->\n<face><xfdp-like/></face>", "other.xml")
    path = tmp_path / "face.json"
    path.write_bytes(b"\xff\xfe" + json.dumps({"feature_points": _feature_points()}).encode("utf-16-le"))
    assert len(read_fdp(path).points) == 30
    path.write_bytes(b"\xff\xfe" + "{\x00".encode("utf-16-le"))
    with pytest.raises(InputError, match="binary"):
        read_fdp(path)
    path.write_bytes(b"\xff\xfe{\x00\x00\xd8")                    # a lone surrogate: not UTF-16
    with pytest.raises(InputError, match="UTF-16"):
        read_fdp(path)


def test_an_xml_prolog_at_the_size_limit_is_refused_in_linear_time():
    from mpeg4face.decoder.errors import InputError
    from mpeg4face.decoder.fdp.definition import parse_fdp
    from mpeg4face.decoder.limits import MAX_FDP_FILE_BYTES

    for unit, reason in (("<!---->", "Xface"), ("<?p?>", "Xface"), (" ", "Xface"), ("<!--", "not one of")):
        text = _DECL + unit * ((MAX_FDP_FILE_BYTES - 400) // len(unit)) + (_XFACE if reason == "Xface" else "")
        t0 = time.process_time()
        with pytest.raises(InputError, match=reason):
            parse_fdp(text, "x.fdp")
        assert time.process_time() - t0 < 1.5, unit
