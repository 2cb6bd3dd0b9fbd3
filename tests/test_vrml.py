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
