import pytest
from mpeg4face.decoder.errors import InputError
from mpeg4face.decoder.fdp.obj import read_obj


def test_reads_groups_uvs_and_negative_indices(tmp_path):
    f = tmp_path / "m.obj"
    f.write_text("# c\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvt 0 0\nvt 1 0\nvt 0 1\n"
                 "g a\nf 1/1 2/2 3/3\ng b\nf -1 -2 -3\n", encoding="utf-8")
    m = read_obj(f)
    assert m.positions.shape == (4, 3) and m.texcoords.shape == (3, 2)
    assert m.groups["a"] == [[0, 1, 2]] and m.groups["b"] == [[3, 2, 1]]
    assert m.group_texcoords["a"] == [[0, 1, 2]]


@pytest.mark.parametrize("body, line, words", [
    ("v 0 0 0\nv 1 0 0\nf 1 2 3\n", 3, "vertex index 3"),
    ("v 0 0\n", 1, "x y z"),
    ("v 0 0 nan\n", 1, "not finite"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 0\n", 4, "index 0"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 1 2\n", 4, "degenerate"),
    ("v a b c\n", 1, "could not convert"),
])
def test_errors_name_file_and_line(tmp_path, body, line, words):
    f = tmp_path / "bad.obj"
    f.write_text(body, encoding="utf-8")
    with pytest.raises(InputError) as e:
        read_obj(f)
    assert e.value.line == line
    assert str(e.value).startswith(f"{f}:{line}:")
    assert words in str(e.value)


def test_missing_and_binary_files(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_obj(tmp_path / "nope.obj")
    b = tmp_path / "bin.obj"
    b.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(InputError, match="not a text OBJ"):
        read_obj(b)
    e = tmp_path / "empty.obj"
    e.write_text("# nothing\n")
    with pytest.raises(InputError, match="no vertices"):
        read_obj(e)
