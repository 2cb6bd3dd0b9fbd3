import math

import numpy as np
import pytest
from mpeg4face.decoder.errors import InputError
from mpeg4face.decoder.fdp import vrml

SCENE = """#VRML V2.0 utf8
# a quad and a triangle, nested transforms, DEF/USE
DEF T Transform {
  translation 1 0 0
  rotation 0 0 1 1.5707963267948966
  scale 2 2 2
  children [
    Shape {
      appearance Appearance { texture ImageTexture { url [ "skin.png" "other.png" ] } }
      geometry IndexedFaceSet {
        coord DEF C Coordinate { point [ 0 0 0, 1 0 0, 1 1 0, 0 1 0 ] }
        coordIndex [ 0 1 2 3 -1 ]
        texCoord TextureCoordinate { point [ 0 0, 1 0, 1 1, 0 1 ] }
        texCoordIndex [ 0 1 2 3 -1 ]
      }
    }
  ]
}
Shape { geometry IndexedFaceSet { coord USE C coordIndex [ 0, 2, 3 ] ccw FALSE } }
"""


def test_nodes_fields_def_and_use():
    nodes = vrml.parse_nodes(vrml.tokenize(SCENE), "scene.wrl")
    assert [n.type for n in nodes] == ["Transform", "Shape"]
    assert nodes[0].name == "T"
    assert nodes[0].get("translation") == [1.0, 0.0, 0.0]
    shape = nodes[0].get("children")[0]
    coord = shape.get("geometry").get("coord")
    assert nodes[1].get("geometry").get("coord") is coord       # USE is the same node


def test_triangle_meshes_apply_transforms_fans_uv_and_ccw():
    meshes = vrml.triangle_meshes(vrml.parse_nodes(vrml.tokenize(SCENE), "s"), "s")
    a, b = meshes
    # T * R(90 deg about z) * S(2): (1, 0, 0) -> (1, 2, 0)
    assert np.allclose(a.positions[1], [1.0, 2.0, 0.0], atol=1e-12)
    assert a.triangles.tolist() == [[0, 1, 2], [0, 2, 3]]        # the quad as a fan
    assert a.image == "skin.png"
    assert np.allclose(a.corner_uv[1], [[0, 0], [1, 1], [0, 1]])
    assert b.triangles.tolist() == [[3, 2, 0]]                    # ccw FALSE reverses
    assert np.allclose(b.positions, [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])   # not transformed
    assert b.corner_uv is None


def test_center_and_scale_orientation_follow_vrml97():
    text = ("Transform { center 1 0 0 rotation 0 0 1 3.141592653589793 "
            "children [ Shape { geometry IndexedFaceSet { coord Coordinate { point [ 0 0 0, 2 0 0, 0 1 0 ] } "
            "coordIndex [ 0 1 2 ] } } ] }")
    m = vrml.triangle_meshes(vrml.parse_nodes(vrml.tokenize(text), "s"), "s")[0]
    # rotation by pi about (1, 0, 0): (0, 0, 0) -> (2, 0, 0), (2, 0, 0) -> (0, 0, 0)
    assert np.allclose(m.positions[:2], [[2, 0, 0], [0, 0, 0]], atol=1e-12)


@pytest.mark.parametrize("text, line, words", [
    ("Shape {\n geometry IndexedFaceSet {\n coord Coordinate { point [ 0 0 0, 1 0 ] }\n coordIndex [ 0 1 2 ] } }", 3,
     "multiple of 3"),
    ("Shape { geometry IndexedFaceSet {\n coord Coordinate { point [ 0 0 0 ] }\n coordIndex [ 0 5 1 ] } }", 1,
     "refers to point"),
    ("Shape {\n geometry USE X }", 2, "before its DEF"),
    ("Shape { geometry IndexedFaceSet { coord Coordinate { point [ 0 0 1e999 ] } } }", 1, "not finite"),
    ("Shape {\n geometry IndexedFaceSet {\n", 2, "not closed"),
    ("Shape { geometry IndexedFaceSet {\n coord Coordinate { point [ 0 nan 0 ] } } }", 2, "not finite"),
    ("Transform { translation 1 2 children [ ] }", 1, "3 numbers"),
    ("Shape { geometry IndexedFaceSet { coord Coordinate { point [ 0 0 0, 1 0 0, 0 1 0 ] } coordIndex [ 0 1 2 ]"
     " texCoord TextureCoordinate { point [ 0 0 ] } texCoordIndex [ 0 0 ] } }", 1, "polygon by polygon"),
    ("DEF A Group {\n children [ USE A ] }", 2, "inside its own DEF"),
    ("Shape { geometry IndexedFaceSet {\n coord Coordinate { point [ 0 0 0, 1 0 0, 0 1 0, 0 0 1 ] }\n"
     " coordIndex [ 0 1 2 -2 1 2 3 -1 ] } }", 1, "-1 ends a polygon"),
    ("Shape { geometry IndexedFaceSet {\n coord Coordinate { point TRUE } coordIndex [ 0 1 2 -1 ] } }", 2,
     "must hold numbers"),
    ("Shape { geometry IndexedFaceSet {\n coord Coordinate { point Foo { } } coordIndex [ 0 1 2 -1 ] } }", 2,
     "must hold numbers"),
])
def test_errors_name_the_line(text, line, words):
    with pytest.raises(InputError) as e:
        vrml.triangle_meshes(vrml.parse_nodes(vrml.tokenize(text), "bad.wrl"), "bad.wrl")
    assert words in str(e.value)
    assert e.value.source == "bad.wrl"
    assert e.value.line == line


def test_tokens_keep_line_numbers_and_strings():
    toks = vrml.tokenize('a "b # not a comment" # comment\n  c')
    assert toks == [("a", 1), ('"b # not a comment"', 1), ("c", 2)]
    assert math.isclose(vrml.parse_nodes(vrml.tokenize("X { v 0x10 }"), "s")[0].get("v"), 16.0)


def test_shared_nodes_are_walked_once_and_their_instances_are_bounded():
    """USE may share a node many times: a chain of groups that each use the previous one
    twice instances 2^40 shapes.  Counting is linear, and the limit is a clear error."""
    text = ["DEF L0 Shape { geometry IndexedFaceSet { coord Coordinate { point [0 0 0, 1 0 0, 0 1 0, 0 0 1] }"
            " coordIndex [0 1 2 -1 0 1 3 -1] } }"]
    text += [f"DEF L{k} Group {{ children [ USE L{k - 1} USE L{k - 1} ] }}" for k in range(1, 41)]
    nodes = vrml.parse_nodes(vrml.tokenize("\n".join(text)), "dag.wrl")
    with pytest.raises(InputError, match="instances more than"):
        vrml.triangle_meshes(nodes, "dag.wrl")
    from mpeg4face.decoder.fdp.vrml import first_image_url, has_face_set

    assert has_face_set(nodes) and first_image_url(nodes) is None      # returns at once
    small = vrml.parse_nodes(vrml.tokenize("\n".join(text[:4])), "dag.wrl")
    assert len(vrml.triangle_meshes(small, "dag.wrl")) == 1 + 2 + 4 + 8   # each use is an instance


# --------------------------------------------------------------------------- number runs in bulk

def _outcome(text: str, runs: bool):
    try:
        nodes = vrml.parse_nodes(vrml.tokenize(text, "s.wrl", runs=runs), "s.wrl")
        meshes = vrml.triangle_meshes(nodes, "s.wrl")
    except InputError as e:
        return "error", str(e)
    return "ok", [(m.positions.tobytes(), m.triangles.tolist(), None if m.corner_uv is None else m.corner_uv.tobytes())
                  for m in meshes], [n.type for n in nodes]


_PIECES = ["1", "-2.5", "0x1F", "1e999", "nan", "e5", "1.2.3", "+", "-0", ".5", "5.", "1e-5", "12345678901234567890",
           "DEF", "USE", "A", "[", "]", "{", "}", ",", "\n", "#c\n", '"s"', "Shape", "point", "TRUE", "-1", "0"]


def test_number_runs_read_as_the_tokens_would():
    """``tokenize(runs=True)`` makes a run of numbers one token; the parser must read
    exactly what it reads from one token per number: the same meshes, or the same error
    on the same line (generated scenes with long lists, mutated)."""
    rng = np.random.default_rng(3)
    grid = " ".join(f"{x} {y} {z}" for x in range(4) for y in range(3) for z in (0, 1, 2.5))
    index = " ".join(f"{a} {a + 1} {a + 4} -1" for a in range(30))
    base = (f"DEF A Transform {{ translation 1 2 3 children [ Shape {{ geometry IndexedFaceSet {{\n"
            f" coord DEF C Coordinate {{ point [ {grid} ] }}\n coordIndex [ {index} ] }} }} ] }}\n"
            f"Shape {{ geometry IndexedFaceSet {{ coord USE C coordIndex [ {index} ] }} }}\n")
    compared = 0
    for _ in range(400):
        words = base.split(" ")
        for _ in range(int(rng.integers(0, 4))):
            k = int(rng.integers(0, len(words)))
            op = rng.random()
            if op < 0.5:
                words.insert(k, str(rng.choice(_PIECES)))
            elif op < 0.8:
                words[k] = str(rng.choice(_PIECES))
            else:
                words.insert(k, " ".join(["7"] * int(rng.integers(15, 40))))
        text = " ".join(words)
        a, b = _outcome(text, True), _outcome(text, False)
        assert a == b, text
        compared += 1
    assert compared == 400


def test_number_runs_are_one_token_and_convert_exactly():
    toks = vrml.tokenize("X { v [ " + " ".join(["0.1", "-2e3", "5.", ".25", "-0"] * 4) + " ] }", "s", runs=True)
    assert [t for t, _ in toks][:4] == ["X", "{", "v", "["]
    run = toks[4][0]
    assert isinstance(run, vrml.NumberRun) and len(run) == 20 and str(run) == "0.1"
    assert [float(t) for t in ["0.1", "-2e3", "5.", ".25", "-0"] * 4] == run.values().tolist()
    assert np.signbit(run.values()[4])


def test_repeated_tokens_share_one_tuple_and_read_the_same():
    text = "X {\n v [ " + "1 " * 30_000 + "]\n w [ " + "1 2 " * 2_000 + "] }\n"
    toks = vrml.tokenize(text, "s")
    assert len(toks) == 4 + 30_000 + 3 + 4_000 + 2
    assert toks[4] is toks[5] and toks[4] == ("1", 2)
    assert toks[30_004:30_007] == [("]", 2), ("w", 3), ("[", 3)]
    assert toks[30_007:30_011] == [("1", 3), ("2", 3), ("1", 3), ("2", 3)]
    node = vrml.parse_nodes(toks, "s")[0]
    assert node.get("v") == [1.0] * 30_000 and node.get("w") == [1.0, 2.0] * 2_000
