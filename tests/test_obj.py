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


# --------------------------------------------------------------------------- reading in bulk
import random  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from mpeg4face.decoder.fdp.obj import decimal_floats, _ints, _parse_obj_bulk, _parse_obj_lines, parse_obj  # noqa: E402
from mpeg4face.decoder.limits import MAX_MESH_FILE_BYTES  # noqa: E402

_WORDS = ["v", "vt", "f", "g", "o", "mtllib", "#", " ", "\t", "\n", "\r\n", "\r", "\x0b", "\x1f", "\u00a0", "\u3000",
          "\u2028", "\x85", "1", "2", "3", "-1", "-2", "0", "1.5", ".5", "5.", "1e3", "1e-400", "1e400", "nan", "inf",
          "1_0", "+2", "-0", "1.2.3", "e5", "/", "//", "1/1", "2/2", "3/3", "1//1", "/1", "x", "usemtl", "s", "vn", "a",
          "\u0663", "0x1", "00000000000000000001", "123456789012345678901", "1.23456789012345678", "1e22", "1e23",
          "4e-22", "9007199254740993", "\u00e9", "1e+5", "+", "-", ".", "1/", "1/2/3/4", "99"]


def _mutated_obj(rng: random.Random) -> bytes:
    lines = []
    nv = rng.randint(0, 6)
    lines += ["v " + " ".join(rng.choice(["0", "1", "-1", "0.5", "2", "1e2"]) for _ in range(3)) for _ in range(nv)]
    lines += ["vt " + " ".join(rng.choice(["0", "1", "0.5"]) for _ in range(2)) for _ in range(rng.randint(0, 3))]
    for _ in range(rng.randint(0, 5)):
        if rng.random() < 0.3:
            lines.append(rng.choice(["g", "o", "g a", "g b", "o c d", "  g a"]))
        lines.append("f " + " ".join(str(rng.randint(1, max(nv, 1))) + rng.choice(["", "/1", "/2", "//1", "/"])
                                     for _ in range(rng.randint(3, 5))))
    if rng.random() < 0.3:
        lines.insert(rng.randint(0, len(lines)), "mtllib " + rng.choice(["m.mtl", "a b.mtl", " x ", ""]))
    text = "\n".join(lines)
    for _ in range(rng.randint(0, 6)):
        i, op = rng.randint(0, len(text)), rng.random()
        if op < 0.5:
            text = text[:i] + rng.choice(_WORDS) + text[i:]
        elif op < 0.8:
            text = text[:i] + text[i + rng.randint(1, 4):]
        else:
            text = text[:i] + " " + rng.choice(_WORDS) + " " + text[i:]
    return text.encode("utf-8")


def _result(parse, data):
    try:
        m = parse(data, "x.obj")
    except InputError as e:
        return str(e)
    return (m.positions.tobytes(), m.positions.shape, m.texcoords.tobytes(), m.texcoords.shape, m.groups,
            m.group_texcoords, m.mtllibs)


def test_bulk_reading_is_the_line_by_line_reading():
    """The same meshes (bit for bit), groups and libraries, or the same first error on
    the same line, on 3,000 generated and mutated files (odd numbers, Unicode spaces and
    line breaks, comments, bad indices, ...)."""
    rng = random.Random(11)
    for _ in range(1500):
        data = _mutated_obj(rng)
        assert _result(_parse_obj_bulk, data) == _result(_parse_obj_lines, data), data


def test_bulk_numbers_are_pythons():
    rng = random.Random(2)
    toks = ["".join(rng.choice("0123456789" * 4 + ".eE+-") for _ in range(rng.randint(1, 12))) for _ in range(20000)]
    toks += ["1.5", "-0", "0.1", "1e22", "1e23", "123456789012345678", "9007199254740993", ".5", "5.", "-.5e-3",
             "1e-22", "+1", "e5", "1.2.3", "1e", "1e+", "--1", "1-", "1e5e5"]
    gb = np.frombuffer((" ".join(toks) + " ").encode(), np.uint8)
    s = np.cumsum([0] + [len(t) + 1 for t in toks[:-1]])
    e = s + np.array([len(t) for t in toks])
    values, odd = decimal_floats(gb, s, e)
    assert (~odd).sum() > 10000
    for t, v in zip(np.array(toks)[~odd], values[~odd]):
        assert np.float64(float(t)).tobytes() == np.float64(v).tobytes(), t
    ivalues, iodd = _ints(gb, s, e)
    for t, v in zip(np.array(toks)[~iodd], ivalues[~iodd]):
        assert int(t) == v, t


def _cpu(fn):
    t = time.process_time()
    try:
        fn()
    except InputError as e:
        return time.process_time() - t, e
    return time.process_time() - t, None


@pytest.mark.parametrize("unit, words", [
    (b"\n", "no vertices"), (b"#\n", "no vertices"), (b"# v 1 2 3\n", "no vertices"), (b"g x\n", "no vertices"),
    (b"   \n", "no vertices"), (b"\r\n", "no vertices"),
    (b"v 1 2 3\n", "1000001: more than 1,000,000 vertices"),
    (b"vt 1 2\n", "1000001: more than 1,000,000 texture coordinates"),
    (b"f 1 2 3\n", ":1: vertex index 1 refers to a vertex not yet defined"),
])
def test_files_at_the_size_limit_are_refused_at_once(unit, words):
    """32 MiB of blank, comment, group or vertex lines took 1 to 6 s of CPU (a step of
    Python per line); the lines are now classified in numpy and counted before any is
    converted (about 0.3 to 0.8 s on a loaded 2-core machine)."""
    data = (unit * (MAX_MESH_FILE_BYTES // len(unit) + 1))[:MAX_MESH_FILE_BYTES]
    cpu, err = _cpu(lambda: parse_obj(data, "big.obj"))
    assert err is not None and words in str(err)
    assert cpu < 1.5, cpu


def test_a_long_first_line_is_the_error(tmp_path):
    """(The fuzzer's seed 7: a 200,000-character first line raised numpy's ValueError.)"""
    for data in (b"v" * 200_000 + b"\nv 1 2 3\n", b"x" * 70_000, b"v 1 2 3\n" + b"f" * 70_000):
        with pytest.raises(InputError, match="characters; at most") as e:
            parse_obj(data, "long.obj")
        assert _result(_parse_obj_bulk, data) == _result(_parse_obj_lines, data)
