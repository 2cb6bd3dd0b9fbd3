"""Regression tests from the fuzzing campaign (issue 13) and the project's own fuzzing:
every hostile input is a clean one-line :class:`InputError` (CLI: exit status 2) within
a second, and outputs never replace devices, FIFOs or symbolic links.

The time bounds below are generous guards against the quadratic and exponential
behaviour these inputs used to trigger (62 s, 19 s, 8.8 s), not measurements."""
from __future__ import annotations

import json
import os
import stat
import threading
import time

import numpy as np
import pytest
from conftest import run_cli
from mpeg4face.decoder.errors import InputError
from mpeg4face.decoder.fdp import vrml
from mpeg4face.decoder.fdp.definition import FaceDefinition, format_fdp_vrml, parse_fdp, read_fdp
from mpeg4face.decoder.fdp.surface import read_surface
from mpeg4face.decoder.limits import MAX_LINE_CHARS, MAX_NESTING, MAX_VRML_INSTANCES
from mpeg4face.decoder.stream.fap_file import parse_fap, read_fap

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLES = os.path.join(ROOT, "samples")
FOUR = {"2.1": [0, 0, 0], "2.2": [1, 0, 0], "2.3": [0, 1, 0], "9.3": [0, 0, 1]}


class _Quick:
    """Asserts that the block took less than ``seconds``."""

    def __init__(self, seconds: float = 1.0):
        self.seconds = seconds

    def __enter__(self):
        self.t0 = time.perf_counter()

    def __exit__(self, *exc):
        took = time.perf_counter() - self.t0
        assert took < self.seconds, f"took {took:.2f} s"
        return False


def _fdp_node(scene: str = "") -> str:
    fdp = FaceDefinition({k: np.array(v, float) for k, v in FOUR.items()})
    text = format_fdp_vrml(fdp)
    return text.replace("  useOrthoTexture FALSE\n", f"  faceSceneGraph [ {scene} ]\n  useOrthoTexture FALSE\n")


# ----------------------------------------------------------------------------- 1. VRML nesting

DEEP_VRML = "Group { children [ " * 400 + "] }" * 400


def test_deeply_nested_vrml_is_an_error_not_a_recursion_error(tmp_path):
    with _Quick(), pytest.raises(InputError, match=f"nested more than {MAX_NESTING} deep"):
        vrml.parse_nodes(vrml.tokenize(DEEP_VRML, "deep.wrl"), "deep.wrl")
    # through the FDP's faceSceneGraph
    with _Quick(), pytest.raises(InputError, match="nested") as e:
        parse_fdp(_fdp_node(DEEP_VRML), "deep_fdp.wrl")
    assert e.value.source == "deep_fdp.wrl" and e.value.line is not None
    # through a calibration mesh file
    mesh = tmp_path / "deep.wrl"
    mesh.write_text("#VRML V2.0 utf8\n" + DEEP_VRML)
    with _Quick(), pytest.raises(InputError, match="nested"):
        read_surface(mesh)
    # and through the command line: a clean error, exit status 2
    fdp = tmp_path / "deep_fdp.wrl"
    fdp.write_text(_fdp_node(DEEP_VRML))
    proc = run_cli("model", "--fdp", str(fdp))
    assert proc.returncode == 2 and "nested" in proc.stderr and "Traceback" not in proc.stderr
    assert proc.stderr.count("\n") == 1


def test_a_long_chain_of_use_nodes_is_bounded_too():
    """Each DEF refers to the one before it: shallow text, a deep scene graph."""
    text = "DEF N0 Shape { geometry IndexedFaceSet { coord Coordinate { point [ 0 0 0, 1 0 0, 0 1 0 ] } " \
           "coordIndex [ 0 1 2 -1 ] } }\n"
    text += "".join(f"DEF N{k} Group {{ children [ USE N{k - 1} ] }}\n" for k in range(1, 1500))
    nodes = vrml.parse_nodes(vrml.tokenize(text, "chain.wrl"), "chain.wrl")
    with _Quick(), pytest.raises(InputError, match="nested more than .*through USE"):
        vrml.triangle_meshes(nodes, "chain.wrl")


# ----------------------------------------------------------------------------- 2., 3. FDP JSON

def test_deeply_nested_fdp_json_is_an_error():
    text = '{"x": ' + "[" * 5000 + "]" * 5000 + ', "feature_points": {}}'
    with _Quick(), pytest.raises(InputError, match="nested more than") as e:
        parse_fdp(text, "deep.json")
    assert e.value.source == "deep.json"
    # brackets inside strings do not count
    doc = {"note": "[" * 5000, "feature_points": FOUR}
    assert len(parse_fdp(json.dumps(doc), "ok.json").points) == 4


def test_a_huge_integer_in_fdp_json_is_an_error():
    text = '{"feature_points": {"2.1": [' + "1" * 4301 + ', 0, 0]}}'
    with _Quick(), pytest.raises(InputError, match="not finite") as e:
        parse_fdp(text, "big.json")
    assert e.value.source == "big.json"
    with pytest.raises(InputError, match="not a number JSON allows"):
        parse_fdp('{"feature_points": {"2.1": [NaN, 0, 0]}}', "nan.json")


# ----------------------------------------------------------------------------- 4. labels

def test_labels_with_surrounding_spaces_are_the_standard_labels():
    doc = {"feature_points": {" 2.1": [0, 0, 0], "2.2": [1, 0, 0], "2.3": [0, 1, 0], "2.4": [0, 0, 1]}}
    fdp = parse_fdp(json.dumps(doc), "spaces.json")
    assert fdp.labels() == ["2.1", "2.2", "2.3", "2.4"]
    labels, pts = fdp.array()
    assert pts.shape == (4, 3)
    doc["feature_points"]["2.1"] = [0, 0, 0.5]
    with pytest.raises(InputError, match="2.1 is given twice"):
        parse_fdp(json.dumps(doc), "twice.json")
    with pytest.raises(InputError, match="given twice"):
        parse_fdp(" 2.1 0 0 0\n2.1 1 0 0\n2.2 0 1 0\n2.3 0 0 1\n9.3 1 1 1\n", "twice.txt")
    # a FaceDefinition made in memory is held to the same spelling
    fdp = FaceDefinition({" 2.1 ": np.zeros(3), "2.2": np.ones(3)})
    assert fdp.labels() == ["2.1", "2.2"]
    with pytest.raises(InputError, match="given twice"):
        FaceDefinition({" 2.1": np.zeros(3), "2.1": np.ones(3)})


# ----------------------------------------------------------------------------- 5. referenced files

def _textured_obj(tmp_path, mtllib: str):
    obj = tmp_path / "scan.obj"
    obj.write_text(f"mtllib {mtllib}\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nvt 0 0\nvt 1 0\nvt 0 1\n"
                   "f 1/1 3/3 2/2\nf 1/1 2/2 4/3\nf 2/2 3/3 4/1\nf 1/1 4/3 3/2\n")
    return obj


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="needs /dev/zero")
def test_files_that_are_endless_devices_are_refused(tmp_path):
    obj = _textured_obj(tmp_path, "/dev/zero")
    with _Quick(), pytest.raises(InputError, match="is a device, not a regular file") as e:
        read_surface(obj)
    assert e.value.source == "/dev/zero"
    for reader in (read_fap, read_fdp):
        with _Quick(), pytest.raises(InputError, match="device"):
            reader("/dev/zero")
    doc = {"feature_points": FOUR, "texture": {"image": "/dev/zero", "coords": {"2.1": [0.5, 0.5]}}}
    (tmp_path / "t.json").write_text(json.dumps(doc))
    with _Quick(), pytest.raises(InputError, match="device"):
        read_fdp(tmp_path / "t.json")
    doc = {"feature_points": FOUR, "calibration_mesh": "/dev/zero"}
    (tmp_path / "c.json").write_text(json.dumps(doc))
    with _Quick(), pytest.raises(InputError, match="device"):
        read_fdp(tmp_path / "c.json")
    proc = run_cli("render", "--fap", "/dev/zero", "--out", str(tmp_path / "x.png"))
    assert proc.returncode == 2 and "device" in proc.stderr and "Traceback" not in proc.stderr


def test_a_fifo_as_input_is_refused_without_waiting_for_a_writer(tmp_path):
    fifo = tmp_path / "in.fap"
    os.mkfifo(fifo)
    with _Quick(), pytest.raises(InputError, match="FIFO"):
        read_fap(fifo)


def test_an_oversized_material_library_is_refused(tmp_path):
    obj = _textured_obj(tmp_path, "big.mtl")
    (tmp_path / "big.mtl").write_bytes(b"newmtl a\n" + b"x" * (2 << 20) + b"\n")
    with _Quick(), pytest.raises(InputError, match="at most"):
        read_surface(obj)


def test_megabyte_lines_are_refused_with_their_line_number(tmp_path):
    long = "1 " * (MAX_LINE_CHARS // 2 + 10)
    with _Quick(), pytest.raises(InputError, match="line of") as e:
        parse_fap("2.1 x 25 1\n" + long + "\n0\n", "long.fap")
    assert e.value.line == 2
    with _Quick(), pytest.raises(InputError, match="line of") as e:
        parse_fdp("2.1 0 0 0\n2.2 1 0 0\n" + long + "\n", "long.txt")
    assert e.value.line == 3
    (tmp_path / "long.obj").write_text("v 0 0 0\n" + "v " + long + "\n")
    with _Quick(), pytest.raises(InputError, match="line of"):
        read_surface(tmp_path / "long.obj")


# ----------------------------------------------------------------------------- 6. tokenizer

def test_a_large_fdp_node_is_read_in_linear_time():
    """200 kB and 1 MB FDP nodes took 14 s and 62 s (the tokenizer counted lines from the
    start of the text for every token)."""
    points = "\n".join("0 0 0," for _ in range(80))
    extra = "\n".join(f"  extra{k} [ {' '.join(['1.5'] * 20)} ]" for k in range(2500))   # about 1 MB
    text = ("FDP {\n  featurePointsCoord Coordinate { point [ 0 0 0, 1 0 0, 0 1 0, 0 0 1,\n"
            f"{points}\n ] }}\n{extra}\n}}\n")
    assert len(text) > 150_000
    with _Quick(3.0):
        fdp = parse_fdp(text, "big.wrl")
    assert len(fdp.points) == 84


# ----------------------------------------------------------------------------- 7. DEF/USE chains

def test_a_doubling_use_chain_is_refused_at_once():
    lines = ["DEF L0 Shape { geometry IndexedFaceSet { coord Coordinate { point [ 0 0 0, 1 0 0, 0 1 0 ] } "
             "coordIndex [ 0 1 2 -1 ] } }"]
    lines += [f"DEF L{k} Group {{ children [ USE L{k - 1} USE L{k - 1} ] }}" for k in range(1, 25)]
    text = "\n".join(lines)
    assert len(text) < 1500
    nodes = vrml.parse_nodes(vrml.tokenize(text, "dag.wrl"), "dag.wrl")
    with _Quick(), pytest.raises(InputError, match=f"more than {MAX_VRML_INSTANCES:,} nodes"):
        vrml.triangle_meshes(nodes, "dag.wrl")


# ----------------------------------------------------------------------------- 8. number regex

def test_a_long_digit_run_that_is_not_a_number_is_read_in_linear_time():
    text = "X { v " + "9" * 20000 + "x }"
    with _Quick():
        node = vrml.parse_nodes(vrml.tokenize(text, "n.wrl"), "n.wrl")[0]
    assert node.get("v") == "9" * 20000 + "x"
    assert vrml.is_number("1.5e3") and vrml.is_number("-.5") and vrml.is_number("0x1F")
    assert not vrml.is_number("1.5.3") and not vrml.is_number("9" * 20000 + "x") and not vrml.is_number("e5")


# ----------------------------------------------------------------------------- 10. outputs in /proc

@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs Linux /proc")
def test_outputs_where_nothing_can_be_created_are_clean_errors():
    speech = os.path.join(SAMPLES, "smile.fap")
    for args in (["--all-frames", "--out-dir", "/proc/frames"], ["--video", "/proc/x.mp4"]):
        proc = run_cli("render", "--fap", speech, "--size", "64x64", *args)
        assert proc.returncode == 2, proc.stderr
        assert "/proc" in proc.stderr and "internal error" not in proc.stderr and proc.stderr.count("\n") == 1


# ----------------------------------------------------------------------------- 11. special outputs

@pytest.mark.skipif(not (os.path.exists("/dev/full") and stat.S_ISCHR(os.stat("/dev/full").st_mode)),
                    reason="needs /dev/full")
def test_an_output_device_is_written_through_never_replaced(tmp_path):
    fap = os.path.join(SAMPLES, "smile.fap")
    fba = tmp_path / "s.fba"
    assert run_cli("encode", fap, str(fba)).returncode == 0
    for cmd in (("encode", fap, "/dev/full"), ("decode", str(fba), "/dev/full")):
        proc = run_cli(*cmd)
        assert proc.returncode == 2 and "No space left" in proc.stderr, proc.stderr
        assert stat.S_ISCHR(os.stat("/dev/full").st_mode)             # still the device
    proc = run_cli("decode", str(fba), "/dev/null")
    assert proc.returncode == 0, proc.stderr
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)


def test_a_fifo_output_is_written_through(tmp_path):
    fap = os.path.join(SAMPLES, "smile.fap")
    fba = tmp_path / "s.fba"
    assert run_cli("encode", fap, str(fba)).returncode == 0
    fifo = tmp_path / "out.fap"
    os.mkfifo(fifo)
    got = []
    reader = threading.Thread(target=lambda: got.append(open(fifo, "rb").read()))
    reader.start()
    proc = run_cli("decode", str(fba), str(fifo))
    reader.join(30)
    assert proc.returncode == 0, proc.stderr
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    assert len(parse_fap(got[0].decode("latin-1"))) == len(read_fap(fap))


def test_a_symlinked_output_replaces_its_target_and_stays_a_link(tmp_path):
    target = tmp_path / "real.fap"
    target.write_text("old")
    os.chmod(target, 0o600)
    link = tmp_path / "link.fap"
    os.symlink(target, link)
    fba = tmp_path / "s.fba"
    assert run_cli("encode", os.path.join(SAMPLES, "smile.fap"), str(fba)).returncode == 0
    assert run_cli("decode", str(fba), str(link)).returncode == 0
    assert os.path.islink(link) and os.readlink(link) == str(target)
    assert len(read_fap(target)) == len(read_fap(os.path.join(SAMPLES, "smile.fap")))
    assert stat.S_IMODE(os.stat(target).st_mode) == 0o600               # its permissions kept
    # a link to a file not there yet: the target is created
    os.symlink(tmp_path / "new.fap", tmp_path / "dangling.fap")
    assert run_cli("decode", str(fba), str(tmp_path / "dangling.fap")).returncode == 0
    assert (tmp_path / "new.fap").is_file() and os.path.islink(tmp_path / "dangling.fap")


# ----------------------------------------------------------------------------- 12. real-world quirks

def test_out_of_range_expression_intensity_is_a_warning_with_its_line():
    mask = ["0"] * 68
    mask[1] = "1"
    frames = [" ".join(mask) + f"\n{k} 1 {i} 0 0 0 0" for k, i in enumerate((40, -1, -1, 30))]
    seq = parse_fap("2.1 metaface 25 4\n" + "\n".join(frames) + "\n", "th.fap")
    w = [x for x in seq.warnings if "expression_intensity1" in x]
    assert w and "= -1 at line 5" in w[0] and "2 frames" in w[0] and "0..63" in w[0]


def test_metaface_file_warns_about_its_negative_intensities():
    path = os.path.join(ROOT, "..", "shared", "realworld", "metaface", "th-example.fap")
    if not os.path.exists(path):
        pytest.skip("../shared/realworld is not here")
    seq = read_fap(path)
    assert any("expression_intensity" in w and "-1" in w for w in seq.warnings)


XFACE = ('<?xml version="1.0" encoding="UTF-8" standalone="no" ?>\n<xfdp>\n  <!--XFaceEd generated-->\n'
         '  <head><fapu ENS0="51" ES0="69" IRISD0="16" MNS0="30" MW0="50"/></head>\n'
         '  <fdp affects="alice.wrl_3" index="2395" name="2.1"></fdp>\n</xfdp>\n')


def test_an_xface_xml_fdp_is_recognised_and_said_to_be_unsupported(tmp_path):
    with pytest.raises(InputError, match="Xface's XML FDP") as e:
        parse_fdp(XFACE, "alice.fdp")
    assert e.value.source == "alice.fdp"
    (tmp_path / "alice.fdp").write_text(XFACE)
    proc = run_cli("model", "--fdp", str(tmp_path / "alice.fdp"))
    assert proc.returncode == 2 and "Xface" in proc.stderr and "Traceback" not in proc.stderr
    with pytest.raises(InputError, match="XML"):
        parse_fdp("<?xml version='1.0'?><face/>", "other.xml")


# ----------------------------------------------------------------------------- found by our own fuzzing

def test_an_absurd_frame_number_is_an_error_not_an_overflow():
    with pytest.raises(InputError, match="frame number 1e300 is out of range") as e:
        parse_fap("2.1 x 25 1\n" + " ".join(["0"] * 68) + "\n1e300\n", "big.fap")
    assert e.value.line == 3


def test_a_negative_visage_section_count_is_an_error():
    with pytest.raises(InputError, match="count of lines"):
        parse_fdp("NUL -5\n2.1 0 0 0\n2.2 1 0 0\n2.3 0 1 0\n9.3 0 0 1\n", "v.fdp")


# ----------------------------------------------------------------------------- found by the review of the hardening

def _wrl_bomb(points: int, corners: int, extra_ends: int, depth: int) -> str:
    pts = ", ".join(f"{i % 7} {i % 5} {i % 3}" for i in range(points))
    index = " ".join(str(i % points) for i in range(corners)) + " -1" * (1 + extra_ends)
    text = f"DEF F Shape {{ geometry IndexedFaceSet {{ coord Coordinate {{ point [ {pts} ] }} coordIndex [ {index} ] }} }}\n"
    prev = "F"
    for d in range(depth):
        text += f"DEF G{d} Group {{ children [ USE {prev} USE {prev} ] }}\n"
        prev = f"G{d}"
    return text


def test_empty_polygons_do_not_hide_triangles_from_the_count():
    """A 200k-corner polygon followed by 100k extra -1s used to count as no triangles."""
    text = _wrl_bomb(10, 200_000, 100_000, 5)
    nodes = vrml.parse_nodes(vrml.tokenize(text, "bomb.wrl"), "bomb.wrl")
    with _Quick(), pytest.raises(InputError, match="triangles"):
        vrml.triangle_meshes(nodes, "bomb.wrl")


def test_instanced_vertices_are_bounded():
    nodes = vrml.parse_nodes(vrml.tokenize(_wrl_bomb(40_000, 3, 0, 5), "v.wrl"), "v.wrl")
    with _Quick(), pytest.raises(InputError, match="vertices"):
        vrml.triangle_meshes(nodes, "v.wrl")


def test_unterminated_strings_cost_linear_time(tmp_path):
    text = '"' + '\\"' * 20000
    with _Quick():
        with pytest.raises(InputError):
            parse_fdp(text, "q.txt")
        vrml.tokenize(text, "q.wrl")
    (tmp_path / "q.txt").write_text(text)
    proc = run_cli("model", "--fdp", str(tmp_path / "q.txt"))
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1


def test_a_long_hexadecimal_number_is_not_finite_not_an_overflow():
    with pytest.raises(InputError, match="not finite"):
        vrml.parse_nodes(vrml.tokenize("Group { x 0x" + "f" * 300 + " }", "h.wrl"), "h.wrl")


def test_frame_rates_and_spans_that_would_never_end_are_refused(tmp_path):
    from mpeg4face.decoder.face.idle import idle_overlay

    mask = " ".join(["0"] * 68)
    with pytest.raises(InputError, match="frame rate 1e-300 is out of range"):
        parse_fap(f"2.1 x 1e-300 2\n{mask}\n0\n{mask}\n1\n", "tiny.fap")
    with _Quick():
        idle_overlay(2, 1e-300)                       # the idle life's own loop is bounded too
    gap = tmp_path / "gap.fap"
    gap.write_text(f"2.1 gap 25 2\n{mask}\n0\n{mask}\n{1 << 40}\n")
    proc = run_cli("render", "--fap", str(gap), "--video", str(tmp_path / "g.mp4"), "--size", "64x64", timeout=60)
    assert proc.returncode == 2 and "a video is at most" in proc.stderr


def test_streams_of_too_many_frames_and_damage_reports_are_bounded(monkeypatch):
    import mpeg4face.decoder.stream.bitstream as bs
    from mpeg4face.decoder.stream.fap_file import FapSequence

    data = bs.encode_fba(FapSequence.empty(25.0, "still", 300), intra_every=1000).data
    monkeypatch.setattr(bs, "MAX_STREAM_FRAMES", 100)
    with pytest.raises(InputError, match="more than 100 frames"):
        bs.decode_fba(data)
    dec = bs.FbaStreamDecoder()
    got = dec.feed(data)
    assert len(got) == 100 and any("more than 100 frames" in d for d in dec.damaged)
    monkeypatch.undo()
    garbage = b"\x00\x00\x01\xba" + b"\x00\x00\x01\xbb\xff" * 5000 + b"\x00\x00\x01\xb1"
    seq, report = bs.decode_fba(garbage, resync=True)
    assert len(report.damaged) == 100 and report.damage_count >= 5000


def test_file_names_with_nul_or_surrogates_are_clean_errors(tmp_path):
    for name in ("a\u0000b.obj", "\ud800.obj"):
        doc = {"feature_points": FOUR, "calibration_mesh": name}
        (tmp_path / "p.json").write_text(json.dumps(doc))
        with pytest.raises(InputError, match="not a valid file name"):
            read_fdp(tmp_path / "p.json")


def test_a_visage_count_in_other_digits_is_an_error():
    with pytest.raises(InputError, match="count of lines"):
        parse_fdp("NUL \u00b2\n2.1 0 0 0\n2.2 1 0 0\n2.3 0 1 0\n9.3 0 0 1\n", "v.fdp")
    with pytest.raises(InputError, match="runs past the end"):
        parse_fdp("2.1 0 0 0\n2.2 1 0 0\n2.3 0 1 0\n9.3 0 0 1\nNUL 99\n1 2 3\n", "v.fdp")


def _wav(fmt: bytes, data: bytes | None) -> bytes:
    body = b"WAVE" + b"fmt " + len(fmt).to_bytes(4, "little") + fmt
    if data is not None:
        body += b"data" + len(data).to_bytes(4, "little") + data
    return b"RIFF" + len(body).to_bytes(4, "little") + body


def test_broken_wav_files_are_clean_errors(tmp_path):
    from mpeg4face.audio import read_wav

    pcm = (1).to_bytes(2, "little")
    cases = {
        "nodata.wav": _wav(pcm + (1).to_bytes(2, "little") + (8000).to_bytes(4, "little") + (16000).to_bytes(4, "little")
                           + (2).to_bytes(2, "little") + (16).to_bytes(2, "little"), None),
        "zeroch.wav": _wav(pcm + (0).to_bytes(2, "little") + (8000).to_bytes(4, "little") + (0).to_bytes(4, "little")
                           + (0).to_bytes(2, "little") + (16).to_bytes(2, "little"), b"\x00" * 64),
        "f8bit.wav": _wav((3).to_bytes(2, "little") + (1).to_bytes(2, "little") + (8000).to_bytes(4, "little")
                          + (8000).to_bytes(4, "little") + (1).to_bytes(2, "little") + (8).to_bytes(2, "little"),
                          b"\x00" * 64),
    }
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(InputError):
            read_wav(tmp_path / name)


def test_only_plain_image_formats_are_decoded(tmp_path):
    from mpeg4face.decoder.fdp.image_file import read_image
    from PIL import Image

    Image.new("RGB", (16, 16), (200, 100, 50)).save(tmp_path / "t.tiff")
    with pytest.raises(InputError, match="not an image this player reads"):
        read_image(tmp_path / "t.tiff")
    Image.new("RGB", (16, 16), (200, 100, 50)).save(tmp_path / "t.png")
    assert read_image(tmp_path / "t.png").shape == (16, 16, 3)


def test_say_refuses_text_that_is_not_utf8(tmp_path):
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "mpeg4face", "say", "-", "--out", str(tmp_path / "s.fap")],
                          input=b"hi \xff there", capture_output=True, timeout=60)
    assert proc.returncode == 2 and b"not valid UTF-8" in proc.stderr and b"Traceback" not in proc.stderr


def test_dev_stdout_is_written_through_to_a_pipe_or_appended_to_a_file(tmp_path):
    import subprocess
    import sys

    fap = os.path.join(SAMPLES, "smile.fap")
    fba = tmp_path / "s.fba"
    assert run_cli("encode", fap, str(fba)).returncode == 0
    proc = subprocess.run([sys.executable, "-m", "mpeg4face", "decode", str(fba), "/dev/stdout"], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert len(parse_fap(proc.stdout)) == len(read_fap(fap))
    log = tmp_path / "log"
    log.write_text("PRECIOUS\n")
    with open(log, "a") as out:
        proc = subprocess.run([sys.executable, "-m", "mpeg4face", "decode", str(fba), "/dev/stdout"], stdout=out,
                              stderr=subprocess.PIPE, timeout=60)
    assert proc.returncode == 0
    assert log.read_text().startswith("PRECIOUS\n2.1 ")


def test_a_fifo_output_without_a_reader_is_an_error_after_a_while(tmp_path, monkeypatch):
    from mpeg4face.decoder import atomic
    from mpeg4face.decoder.errors import OutputError

    fifo = tmp_path / "out"
    os.mkfifo(fifo)
    monkeypatch.setattr(atomic, "FIFO_WAIT_S", 0.2)
    with _Quick(), pytest.raises(OutputError, match="nothing reads from"):
        with atomic.atomic_output(fifo, "w") as fh:
            fh.write("x")


def test_hostile_text_in_messages_is_escaped_and_one_line(tmp_path):
    name = "\u001b[2J\u001b]0;owned\u0007x.obj\nmpeg4face: wrote everything fine"
    doc = {"feature_points": FOUR, "calibration_mesh": name}
    (tmp_path / "esc.json").write_text(json.dumps(doc))
    proc = run_cli("model", "--fdp", str(tmp_path / "esc.json"))
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    assert "\x1b" not in proc.stderr and "\\x1b" in proc.stderr


def test_huge_coordinates_are_one_clean_error(tmp_path):
    (tmp_path / "big.txt").write_text("2.1 1e200 0 0\n2.2 0 1e200 0\n2.3 0 0 1e200\n9.3 1 1 1\n")
    proc = run_cli("model", "--fdp", str(tmp_path / "big.txt"))
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "beyond" in proc.stderr


def test_greta_masks_warn_once():
    mask = " ".join(["1"] + ["0"] * 68)
    seq = parse_fap("2.1 greta 25 3\n" + "".join(f"{mask}\n{k} 3\n" for k in range(3)), "g.fap")
    assert sum(w.startswith("masks with 69") for w in seq.warnings) == 1


def test_a_json_key_given_twice_is_an_error():
    text = '{"feature_points": {"2.1": [0,0,0], "2.1": [1,0,0], "2.2": [0,1,0], "9.3": [0,0,1], "3.5": [1,1,1]}}'
    with pytest.raises(InputError, match="given twice"):
        parse_fdp(text, "d.json")


def test_a_scene_graph_given_with_def_is_read():
    text = ("FDP { featurePointsCoord Coordinate { point [ 0 0 0, 1 0 0, 0 1 0, 0 0 1 ] } "
            "faceSceneGraph DEF Scene Group { children [ ] } }")
    fdp = parse_fdp(text, "defsg.wrl")
    assert len(fdp.points) == 4 and fdp.scene_nodes[0].name == "Scene"


def test_a_broken_or_special_weight_cache_is_recomputed(tmp_path, monkeypatch, head):
    from mpeg4face.decoder.personalise import dffd

    monkeypatch.setenv("MPEG4FACE_CACHE", str(tmp_path))
    pts = head.feature_points.positions(head.positions)
    control = np.r_[pts, dffd.cage_points(head.positions)]
    path = tmp_path / f"sibson-{dffd._key(head.positions, control)}.npz"
    path.write_bytes(b"PK\x03\x04 not a zip")
    w = dffd.dffd_weights(head.positions, pts)
    assert w.W.shape == (len(head.positions), len(control))
    path.unlink()
    os.mkfifo(path)
    with _Quick(30.0):
        dffd.dffd_weights(head.positions, pts)            # recomputed: never blocked on the FIFO
