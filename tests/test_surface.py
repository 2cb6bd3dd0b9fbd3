import numpy as np
import pytest
from mpeg4face.decoder.errors import InputError
from mpeg4face.decoder.fdp.surface import Surface, check_surface, read_surface

TETRA = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 2 3 4\nf 3 1 4\n"


def test_obj_with_texture_and_material(tmp_path):
    (tmp_path / "m.mtl").write_text("newmtl a\nmap_Kd tex/face.png\n")
    (tmp_path / "m.obj").write_text("mtllib m.mtl\n" + TETRA.replace("f 1 3 2\nf 1 2 4\nf 2 3 4\nf 3 1 4\n", "")
                                    + "vt 0 0\nvt 1 0\nvt 0 1\nvt 1 1\n"
                                    "f 1/1 3/3 2/2\nf 1/1 2/2 4/4\nf 2/2 3/3 4/4\nf 3/3 1/1 4/4\n")
    s = read_surface(tmp_path / "m.obj")
    assert s.triangles.shape == (4, 3) and s.textured
    assert s.image == str(tmp_path / "tex" / "face.png")
    assert np.allclose(s.corner_uv[0], [[0, 0], [0, 1], [1, 0]])


def test_vrml_file(tmp_path):
    f = tmp_path / "scan.wrl"
    f.write_text("#VRML V2.0 utf8\nShape { geometry IndexedFaceSet { coord Coordinate { point "
                 "[ 0 0 0, 1 0 0, 0 1 0, 0 0 1 ] } coordIndex [ 0 2 1 -1 0 1 3 -1 1 2 3 -1 2 0 3 -1 ] } }\n")
    s = read_surface(f)
    assert len(s.triangles) == 4 and not s.textured


def test_zero_area_faces_are_dropped():
    p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [2, 0, 0]], float)
    t = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [2, 0, 3], [0, 1, 4]])
    assert len(check_surface(Surface(p, t)).triangles) == 4


@pytest.mark.parametrize("text, words", [
    ("", "no vertices"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no faces"),
    ("v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n", "not finite"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nv 0 0 -1\nf 1 2 3\nf 2 1 4\nf 1 2 5\n", "non-manifold"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n", "flat"),
    ("v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\n", "zero area"),
])
def test_bad_meshes_are_clear_errors(tmp_path, text, words):
    f = tmp_path / "bad.obj"
    f.write_text(text)
    with pytest.raises(InputError, match=words) as e:
        read_surface(f)
    assert e.value.source == str(f)


def test_missing_and_unknown_files(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_surface(tmp_path / "none.obj")
    (tmp_path / "x.ply").write_text("ply\n")
    with pytest.raises(InputError, match="unknown mesh format"):
        read_surface(tmp_path / "x.ply")


@pytest.mark.parametrize("kind, mesh, pad", [
    (".obj", TETRA.encode(), b"# " + b"x" * 1000 + b"\n"),
    (".obj", TETRA.encode(), b"\n"),
    (".obj", TETRA.encode(), b"usemtl a\ns 1\nvn 0 0 1\n"),
    (".wrl", b"Shape { geometry IndexedFaceSet { coord Coordinate { point [ 0 0 0, 1 0 0, 0 1 0, 0 0 1 ] } "
             b"coordIndex [ 0 2 1 -1 0 1 3 -1 1 2 3 -1 2 0 3 -1 ] } }\n", b"# " + b"x" * 1000 + b"\n"),
])
def test_a_mesh_padded_to_the_size_limit_is_read_at_once(kind, mesh, pad):
    """An accepted read at the 32 MiB limit: the lines that are not read cost no step
    of Python (a step per line took 1 to 6 s of CPU)."""
    import time

    from mpeg4face.decoder.fdp.surface import parse_surface
    from mpeg4face.decoder.limits import MAX_MESH_FILE_BYTES

    data = mesh + pad * ((MAX_MESH_FILE_BYTES - len(mesh)) // len(pad))
    t0 = time.process_time()
    s = parse_surface(data, "big" + kind, kind)
    assert time.process_time() - t0 < 1.5
    assert len(s.triangles) == 4 and len(s.positions) == 4
