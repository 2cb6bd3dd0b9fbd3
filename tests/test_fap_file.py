"""The .fap reader and writer: the format, the quirks of real files, and bad input."""
import numpy as np
import pytest
from mpeg4face.decoder.errors import InputError
from mpeg4face.decoder.stream.fap_file import FapSequence, format_fap, parse_fap, read_fap, write_fap


def mask(*faps, n=68):
    m = ["0"] * n
    for f in faps:
        m[f - 1] = "1"
    return " ".join(m)


def test_basic_file_with_viseme_and_expression():
    text = ("# made by hand\n2.1 example 25 2\n"
            f"{mask(1, 2, 3, 49)}\n0 1 10 63 0 3 40 0 0 1 0 200 -5000\n"
            f"{mask(3, 49)}\n1 400 -5200\n")
    s = parse_fap(text, "ex.fap")
    assert (s.version, s.name, s.fps, len(s)) == ("2.1", "example", 25.0, 2)
    assert s.masks[0, [0, 1, 2, 48]].all() and s.masks[0].sum() == 4
    assert s.visemes[0].tolist() == [1, 10, 63, 0]
    assert s.expressions[0].tolist() == [3, 40, 0, 0, 1, 0]
    assert s.values[0, 2] == 200 and s.values[0, 48] == -5000
    assert s.values[1, 2] == 400 and s.values.dtype == np.int32
    assert s.frame_numbers.tolist() == [0, 1]
    assert s.warnings == []
    # unsent FAPs keep their last value
    held, have = s.held_values()
    assert held[1, 0] == 63 and have[1, 0]          # viseme blend held from frame 0
    assert held[1, 2] == 400 and not have[0, 10]


def test_crlf_tabs_trailing_blanks_and_comments_between_frames():
    text = ("#Fitxer de FAPs\r\n2.0\tjag\t5\t2  \r\n"
            f"{mask(3, 4)}  \r\n0\t10\t-20\t\r\n# a comment between frames\r\n"
            f"{mask(3, 4)}\r\n1\t11\t-21\r\n")
    s = parse_fap(text, "jag.fap")
    assert s.version == "2.0" and s.fps == 5.0
    assert s.values[:, 2].tolist() == [10, 11] and s.values[:, 3].tolist() == [-20, -21]


def test_greta_69_entry_masks_and_one_value_fap1():
    text = "2.1 greta 25 1\n" + mask(1, 3, n=69) + "\n0 0 150\n"
    s = parse_fap(text, "greta.fap")
    assert s.masks[0, 0] and s.masks[0, 2]
    assert s.visemes[0, 0] == 0 and s.values[0, 2] == 150
    assert any("69 entries" in w for w in s.warnings)
    assert any("single value" in w for w in s.warnings)


def test_decimals_are_rounded_and_frame_count_mismatches_tolerated():
    text = "2.1 d 25 5\n" + mask(3) + "\n0 10.6\n" + mask(3) + "\n1 -10.5\n"
    s = parse_fap(text, "d.fap")
    assert s.values[:, 2].tolist() == [11, -11]
    assert any("decimal" in w for w in s.warnings)
    assert any("announces 5 frames" in w for w in s.warnings)
    extra = parse_fap("2.1 d 25 1\n" + (mask(3) + "\n0 1\n") + (mask(3) + "\n1 2\n"), "e.fap")
    assert len(extra) == 2


def test_skipped_frame_numbers_are_kept_and_timed():
    s = parse_fap("2.1 s 10 2\n" + mask(3) + "\n0 1\n" + mask(3) + "\n5 2\n", "s.fap")
    assert s.frame_numbers.tolist() == [0, 5]
    assert s.time_of(1) == pytest.approx(0.5)
    assert any("skip" in w for w in s.warnings)


def test_header_frame_rate_is_honoured():
    s = parse_fap("2.1 x 12.5 0\n", "x.fap")
    assert s.fps == 12.5 and len(s) == 0


@pytest.mark.parametrize("text, line, words", [
    ("", None, "empty file"),
    ("# only a comment\n", None, "empty file"),
    ("2.1 x 25\n", 1, "header"),
    ("2.1 x 25 -3\n", 1, "frame count"),
    ("2.1 x 25 2.5\n", 1, "frame count"),
    ("2.1 x 0 1\n", 1, "frame rate"),
    ("2.1 x abc 1\n", 1, "not a number"),
    ("2.1 x 25 1\n" + " ".join(["0"] * 67) + "\n0\n", 2, "67 entries"),
    ("2.1 x 25 1\n" + mask(3).replace("1", "2") + "\n0 5\n", 2, "expected 0 or 1"),
    ("2.1 x 25 1\n" + mask(3, 4) + "\n0 5\n", 3, "need 2 values"),
    ("2.1 x 25 1\n" + mask(3) + "\n0 5 6\n", 3, "the line has 2"),
    ("2.1 x 25 1\n" + mask(3) + "\n0 five\n", 3, "not a number"),
    ("2.1 x 25 1\n" + mask(3) + "\n0 nan\n", 3, "not finite"),
    ("2.1 x 25 1\n" + mask(3) + "\n-1 5\n", 3, "frame number"),
    ("2.1 x 25 1\n" + mask(3) + "\n0 1e12\n", 3, "out of range"),
    ("2.1 x 25 1\n" + mask(3) + "\n", 2, "truncated"),
])
def test_malformed_files_are_rejected_with_file_and_line(text, line, words):
    with pytest.raises(InputError) as e:
        parse_fap(text, "bad.fap")
    assert e.value.source == "bad.fap" and e.value.line == line
    assert words in str(e.value)
    assert str(e.value).startswith("bad.fap" + (f":{line}:" if line else ":"))


def test_read_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_fap(tmp_path / "nope.fap")
    with pytest.raises(InputError, match="folder"):
        read_fap(tmp_path)
    b = tmp_path / "b.fap"
    b.write_bytes(b"2.1 x 25 1\x00\x01\x02")
    with pytest.raises(InputError, match="binary"):
        read_fap(b)


def test_write_then_read_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    s = FapSequence.empty(fps=30, name="round trip", frames=20)
    s.masks[:] = rng.random(s.masks.shape) < 0.4
    s.values[:] = np.where(s.masks, rng.integers(-2000, 2000, s.values.shape), 0)
    s.visemes[:] = rng.integers(0, 15, s.visemes.shape)
    s.expressions[:] = rng.integers(0, 7, s.expressions.shape)
    s.visemes[:, 3] = rng.integers(0, 2, len(s))                # the def and init_face flags are 0 or 1
    s.expressions[:, 4:] = rng.integers(0, 2, (len(s), 2))
    s.values[:, 0] = np.where(s.masks[:, 0], s.visemes[:, 2], 0)
    s.values[:, 1] = np.where(s.masks[:, 1], s.expressions[:, 1], 0)
    s.visemes[~s.masks[:, 0]] = 0
    s.expressions[~s.masks[:, 1]] = 0
    out = tmp_path / "rt.fap"
    write_fap(out, s)
    t = read_fap(out)
    assert t.fps == 30 and t.name == "roundtrip" and t.warnings == []
    for k in ("masks", "values", "visemes", "expressions", "frame_numbers"):
        assert np.array_equal(getattr(t, k), getattr(s, k)), k
    assert format_fap(t) == out.read_text()
