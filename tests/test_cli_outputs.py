"""What a command leaves behind: poses are finite or refused, degenerate fits are clear
input errors, a failing command writes nothing, and file names that are not UTF-8 are
written as their bytes.  Every input is built here (nothing read from ../shared)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
from conftest import run_cli
from mpeg4face.decoder.errors import InputError
from mpeg4face.decoder.face import tables

SAMPLES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "samples")


def _refused(r, *words):
    """Exit status 2, one line on stderr (no traceback), naming ``words``."""
    assert r.returncode == 2, (r.returncode, r.stdout[-500:], r.stderr[-2000:])
    assert "Traceback" not in r.stderr and "internal error" not in r.stderr
    errors = [line for line in r.stderr.splitlines() if "error" in line]
    assert len(errors) == 1, r.stderr
    for w in words:
        assert w in errors[0], errors[0]
    return errors[0]


def _listing(folder):
    return sorted(os.listdir(folder))


def _fap_text(fap: int, value: int, frames: int = 1) -> str:
    """A .fap stream setting one FAP to ``value`` in every frame."""
    mask = ["0"] * 68
    mask[fap - 1] = "1"
    lines = [f"2.1 test 25 {frames}"]
    for k in range(frames):
        lines += [" ".join(mask), f"{k} {value}"]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------ 1. non-finite poses

#: the substitute model's scale: its coordinates stay well within the readers' bound
SCALE = 1e11


def _overflowing_fdp(head, scale_def: str = "1000", scaled: str = "ABC") -> str:
    """A substitute model within every reading bound (coordinates 1e11, a scaleDef of
    1000) whose tables, through its FAPUs (about 5e7 at this scale) and a FAP value of
    500, scale three nested transforms to 1e40: beyond float32."""
    fps = head.feature_point_positions()
    points = ",\n".join(" ".join(f"{c * SCALE:.6e}" for c in fps[k]) for k in tables.feature_point_labels())
    s = f"{SCALE:.0e}"
    quad = f"-{s} -{s} 0, {s} -{s} 0, {s} {s} 0, -{s} {s} 0"
    scene = f"""
  faceSceneGraph [
    DEF A Transform {{ children [ DEF B Transform {{ children [ DEF C Transform {{ children [
      Shape {{ geometry DEF Quad IndexedFaceSet {{ coord Coordinate {{ point [ {quad} ] }}
                                                coordIndex [ 0 1 2 3 -1 ] }} }} ] }} ] }} ] }}
  ]"""
    moves = ", ".join(f"FaceDefTransform {{ faceSceneGraphNode USE {n} fieldId 2 scaleDef {scale_def} {scale_def} "
                      f"{scale_def} }}"
                      for n in scaled)
    table = f"FaceDefTables {{ fapID 31 faceDefTransform [ {moves} ] }}"
    return (f"#VRML V2.0 utf8\nFDP {{\n  featurePointsCoord Coordinate {{ point [ {points} ] }}\n{scene}\n"
            f"  faceDefTables [\n{table}\n  ]\n}}\n")


@pytest.fixture()
def overflow(tmp_path, head):
    fdp = tmp_path / "big.wrl"
    fdp.write_text(_overflowing_fdp(head))
    fap = tmp_path / "brow.fap"
    fap.write_text(_fap_text(31, 500))
    out = tmp_path / "out"
    out.mkdir()
    return fdp, fap, out


def test_a_substitute_model_whose_tables_overflow_float32_is_refused(head, overflow):
    from mpeg4face.decoder.fdp.definition import parse_fdp
    from mpeg4face.decoder.personalise.substitute import substitute_model

    fdp, _, _ = overflow
    with pytest.raises(InputError, match="Face Animation Tables") as exc:
        substitute_model(parse_fdp(fdp.read_text(), str(fdp)), head)
    assert "big.wrl" in str(exc.value)


def test_a_large_model_that_stays_in_range_is_animated(head):
    """The same model with one transform scaled, a few times over at FAP value 500 (and
    5e4 times at the table rig's clamp, 1e7): accepted, and its poses are finite (the
    bound does not refuse a model for being large)."""
    from mpeg4face.decoder.fdp.definition import parse_fdp
    from mpeg4face.decoder.personalise.substitute import substitute_model

    _, rig = substitute_model(parse_fdp(_overflowing_fdp(head, "1e-10", "A"), "big.wrl"), head)
    v = np.zeros(68)
    v[30] = 500
    p0, p1 = rig.pose(np.zeros(68)).positions, rig.pose(v).positions
    assert np.isfinite(p1).all() and np.abs(p0).max() == pytest.approx(SCALE, rel=1e-6)
    assert np.abs(p1).max() > 2 * np.abs(p0).max()


@pytest.mark.parametrize("command", [
    ["export", "--out", "{out}/a.obj", "--frame", "0"],
    ["export", "--out", "{out}/a.obj", "--fp-json", "{out}/a.json"],
    ["render", "--out", "{out}/a.png", "--size", "64x64"],
    ["render", "--all-frames", "--out-dir", "{out}/frames", "--size", "64x64"],
    ["gallery", "--out", "{out}/g.png", "--tile", "64"],
    ["model", "--overlay", "{out}/m.png", "--size", "256x256"],
])
def test_every_command_refuses_a_pose_that_overflows_and_writes_nothing(overflow, command):
    fdp, fap, out = overflow
    args = [a.format(out=out) for a in command] + ["--fdp", str(fdp)]
    if command[0] in ("export", "render"):
        args += ["--fap", str(fap)]
    _refused(run_cli(*args), "big.wrl")
    assert _listing(out) == []


def test_a_pose_that_is_not_finite_is_never_returned(head):
    from mpeg4face.decoder.face.rig import FaceRig, check_pose, generic_rig

    # a head whose coordinates are finite in float64 but not in float32 (the pose's type)
    big = replace(head, positions=head.positions * 1e38, _cache={})
    with pytest.raises(InputError, match="out of scale"):
        FaceRig(big, template=generic_rig(), source="big.json")
    with pytest.raises(InputError, match="not finite"):
        check_pose(np.array([[0.0, np.inf, 0.0]], np.float32), "x")
    pose = generic_rig().pose(np.full(68, 1e9))          # clamped to the FAP ranges: finite
    assert np.isfinite(pose.positions).all()


def test_table_rig_checks_each_pose(head, overflow, monkeypatch):
    """The check at the pose itself, behind the one at construction."""
    from mpeg4face.decoder.fdp.definition import parse_fdp
    from mpeg4face.decoder.personalise import substitute

    fdp, _, _ = overflow
    monkeypatch.setattr(substitute.TableRig, "reach", lambda self: 0.0)   # let the construction pass
    _, rig = substitute.substitute_model(parse_fdp(fdp.read_text(), str(fdp)), head)
    v = np.zeros(68)
    assert np.isfinite(rig.pose(v).positions).all()
    v[30] = 500
    with pytest.raises(InputError, match="not finite"):
        rig.pose(v)


# ------------------------------------------------------------------ 2. degenerate fits

def _calibration_fdp(tmp_path, head, far_label="3.5"):
    """The E reproducer's shape: an FDP in millimetres with a face-only calibration mesh
    (the generic head's face), one feature point absurd (z = 1e5)."""
    from mpeg4face.decoder.face.head import MATERIALS
    from mpeg4face.decoder.fdp.obj import write_obj

    fps = head.feature_point_positions()
    s, t = 25.0, np.array([50.0, -170.0, 0.0])
    p = head.positions
    skin = np.zeros(len(p), bool)
    skin[head.part("skin")] = True
    face = skin & (head.material == MATERIALS["skin"]) & (p[:, 2] > fps["10.9"][2] + 0.1) \
        & (p[:, 1] > fps["2.1"][1] - 0.3) & (p[:, 1] < fps["11.1"][1])
    tri = head.part_triangles("skin")
    tri = tri[np.all(face[tri], axis=1)]
    used = np.unique(tri)
    remap = -np.ones(len(p), np.int64)
    remap[used] = np.arange(len(used))
    write_obj(str(tmp_path / "cal.obj"), p[used] * s + t, remap[tri], {"face": (0, len(used))})
    labels = [k for k in tables.feature_point_labels() if not k.startswith("11.") and fps[k][2] > 0.5][:59]
    points = {k: [float(c) for c in fps[k] * s + t] for k in labels}
    points[far_label][2] = 1e5
    doc = {"feature_points": points, "calibration_mesh": "cal.obj"}
    (tmp_path / "face.json").write_text(json.dumps(doc))
    return tmp_path / "face.json"


def test_an_absurd_feature_point_with_a_calibration_mesh_is_named(tmp_path, head):
    from mpeg4face.decoder.fdp.definition import read_fdp
    from mpeg4face.decoder.personalise.pipeline import personalise

    fdp = read_fdp(_calibration_fdp(tmp_path, head))
    with pytest.raises(InputError) as exc:
        personalise(head, fdp)
    assert "3.5" in str(exc.value) and "face.json" in str(exc.value)
    out = tmp_path / "out"
    out.mkdir()
    _refused(run_cli("export", "--fdp", str(tmp_path / "face.json"), "--out", str(out / "e.obj")), "3.5")
    assert _listing(out) == []


def test_the_receiver_refuses_such_an_fdp_by_name(tmp_path, head):
    from mpeg4face.decoder.fdp.definition import read_fdp
    from mpeg4face.decoder.fdp.wire import pack_fdp, unpack_fdp
    from mpeg4face.decoder.personalise.pipeline import personalise

    from mpeg4face.decoder.receiver import Receiver
    from mpeg4face.decoder.stream import protocol as proto

    blob = pack_fdp(read_fdp(_calibration_fdp(tmp_path, head)))
    with pytest.raises(InputError, match="3.5"):
        personalise(head, unpack_fdp(blob, "the FDP of bob"))
    t0 = 1.8e9
    rx = Receiver(clock=lambda: t0, personalise=True, background=False)
    rx.feed(proto.joined(0, proto.SessionMeta("bob", 25.0, 1, 25, t0, "s"), blob))
    detail = rx.health("bob").detail
    assert detail.startswith("FDP refused:") and "3.5" in detail, detail


def test_no_points_in_common_with_the_calibration_mesh_is_a_clear_error(head, monkeypatch):
    """The calibration fit itself, when no head vertex lands on the mesh (the checks
    before it bypassed): an InputError naming the points, not numpy's LinAlgError."""
    from mpeg4face.decoder.fdp.surface import Surface
    from mpeg4face.decoder.personalise import calibration
    from mpeg4face.decoder.personalise.calibration import fit_to_surface
    from mpeg4face.decoder.personalise.prior import identity_prior

    monkeypatch.setattr(calibration, "MAX_FEATURE_POINT_GAP", np.inf)

    fp = head.feature_point_positions()
    far = Surface(np.array([[0, 0, 1e3], [1, 0, 1e3], [0, 1, 1e3]], float) + fp["3.5"], np.array([[0, 1, 2]]),
                  None, None, "far.obj")
    targets = np.asarray([fp[k] for k in tables.feature_point_labels()])
    with pytest.raises(InputError, match="no points in common") as exc:
        fit_to_surface(head, far, targets, None, identity_prior(head), head.positions,
                       given=[tables.feature_point_labels().index("3.5")])
    assert "far.obj" in str(exc.value) and "3.5" in str(exc.value)


@pytest.mark.parametrize("src, words", [
    (np.zeros((0, 3)), "0 in common"),
    (np.array([[0, 0, 0], [1, 1, 1], [2, 2, 2], [3, 3, 3.0]]), "one line"),
    (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, np.nan]]), "not finite"),
])
def test_similarity_fits_refuse_degenerate_points(src, words):
    from mpeg4face.decoder.personalise.degenerate import DegenerateFit
    from mpeg4face.decoder.personalise.feature_points import fit_similarity

    dst = np.random.default_rng(0).normal(size=(len(src), 3))
    with pytest.raises(DegenerateFit, match=words):
        fit_similarity(src, dst)


# ------------------------------------------------------------------ 3. nothing left after exit 2

@pytest.fixture(scope="module")
def damaged_fba(tmp_path_factory):
    from mpeg4face.decoder.stream.bitstream import encode_fba, read_stream

    folder = tmp_path_factory.mktemp("fba")
    data = encode_fba(read_stream(os.path.join(SAMPLES, "smile.fap")), quant=4).data
    bad = folder / "bad.fba"
    bad.write_bytes(data[:len(data) // 2] + bytes(b ^ 0x5A for b in data[len(data) // 2:]))
    return bad


@pytest.mark.parametrize("extra, words", [
    (["--fap", "/dev/null"], "/dev/null"),
    (["--hair-color", "#zzzzzz"], "#zzzzzz"),
    (["--fap", os.path.join(SAMPLES, "smile.fap"), "--frame", "100001"], "100001"),
    (["--fba", "{bad}"], "bad.fba"),
])
def test_export_with_fdp_out_checks_everything_before_writing(tmp_path, damaged_fba, extra, words):
    out = tmp_path / "out"
    out.mkdir()
    extra = [a.format(bad=damaged_fba) for a in extra]
    r = run_cli("export", "--fdp-out", str(out / "o.wrl"), "--out", str(out / "o.obj"), *extra, timeout=300)
    _refused(r, words)
    assert _listing(out) == []


def test_an_output_that_fails_at_the_end_takes_the_others_with_it(tmp_path):
    """--fdp-out is complete before the OBJ goes to a full device: neither is left."""
    out = tmp_path / "out"
    out.mkdir()
    full = tmp_path / "full.obj"
    full.symlink_to("/dev/full")
    r = run_cli("export", "--fdp-out", str(out / "o.wrl"), "--out", str(full), "--fp-json",
                str(out / "fp.json"), "--fdp-tolerance", "1", timeout=300)
    _refused(r, "full.obj")
    assert _listing(out) == []
    assert full.is_symlink()


def test_render_all_frames_that_fails_midway_leaves_no_frames(tmp_path):
    """A frame that cannot be written (its name is taken by a folder) fails the command:
    the frames before it are not left, nor the folder the command created."""
    frames = tmp_path / "frames"
    frames.mkdir()
    (frames / "frame_00003.png").mkdir()
    smile = os.path.join(SAMPLES, "smile.fap")
    _refused(run_cli("render", "--all-frames", "--out-dir", str(frames), "--fap", smile, "--size", "64x64"),
             "frame_00003.png")
    assert _listing(frames) == ["frame_00003.png"]


@pytest.mark.parametrize("command, words", [
    (["render", "--out", "{out}/a.png", "--hair-color", "#zzzzzz"], "#zzzzzz"),
    (["render", "--out", "{out}/a.png", "--fap", "/dev/null"], "/dev/null"),
    (["render", "--out", "{out}/a.png", "--fap", "{smile}", "--frame", "100001"], "100001"),
    (["render", "--out", "{out}/a.png", "--fba", "{bad}"], "bad.fba"),
    (["render", "--all-frames", "--out-dir", "{out}/frames", "--fba", "{bad}"], "bad.fba"),
    (["render", "--all-frames", "--out-dir", "{out}/frames", "--fap", "{smile}", "--hair-color", "#12"], "#12"),
    (["render", "--video", "{out}/v.mp4", "--fap", "{smile}", "--hair-color", "#zzzzzz"], "#zzzzzz"),
    (["render", "--video", "{out}/v.mp4", "--fba", "{bad}"], "bad.fba"),
    (["gallery", "--out", "{out}/g.png", "--identities", "{out}/../missing.json"], "missing.json"),
    (["model", "--overlay", "{out}/m.png", "--fdp", "{out}/../missing.json"], "missing.json"),
    (["encode", "{bad}", "{out}/x.fba"], "bad.fba"),
    (["encode", "/dev/null", "{out}/x.fba"], "/dev/null"),
    (["decode", "{bad}", "{out}/x.fap"], "bad.fba"),
    (["convert", "--from", "arkit", "{out}/../missing.csv", "--out", "{out}/x.fap"], "missing.csv"),
])
def test_other_commands_write_nothing_when_they_fail(tmp_path, damaged_fba, command, words):
    out = tmp_path / "out"
    out.mkdir()
    args = [a.format(out=out, bad=damaged_fba, smile=os.path.join(SAMPLES, "smile.fap")) for a in command]
    _refused(run_cli(*args, timeout=300), words)
    assert _listing(out) == []


def test_output_set_is_all_or_nothing(tmp_path):
    from mpeg4face.decoder.atomic import OutputSet

    (tmp_path / "old.txt").write_text("old")
    with pytest.raises(RuntimeError):
        with OutputSet() as out:
            with out.open(tmp_path / "old.txt", "w") as fh:
                fh.write("new")
            out.folder(tmp_path / "made")
            with out.open(tmp_path / "made" / "a.txt", "w") as fh:
                fh.write("a")
            raise RuntimeError("later")
    assert _listing(tmp_path) == ["old.txt"] and (tmp_path / "old.txt").read_text() == "old"
    with OutputSet() as out:
        with out.open(tmp_path / "old.txt", "w") as fh:
            fh.write("new")
        out.folder(tmp_path / "made")
        with out.open(tmp_path / "made" / "a.txt", "w") as fh:
            fh.write("a")
        assert not (tmp_path / "made" / "a.txt").exists()
        assert (tmp_path / "old.txt").read_text() == "old"           # nothing in place before the end
    assert (tmp_path / "old.txt").read_text() == "new" and (tmp_path / "made" / "a.txt").read_text() == "a"
    assert _listing(tmp_path) == ["made", "old.txt"] and _listing(tmp_path / "made") == ["a.txt"]


# ------------------------------------------------------------------ 4. names that are not UTF-8

def _run_bytes(*args, timeout=300):
    return subprocess.run([os.fsencode(sys.executable), b"-m", b"mpeg4face", *args], capture_output=True,
                          timeout=timeout)


def test_a_textured_obj_named_by_bytes_that_are_not_utf8(tmp_path):
    folder = os.fsencode(tmp_path)
    r = _run_bytes(b"export", b"--fdp", os.fsencode(os.path.join(SAMPLES, "grace_hopper.json")),
                   b"--out", folder + b"/\xff.obj")
    assert r.returncode == 0, r.stderr.decode(errors="replace")[-2000:]
    assert sorted(os.listdir(folder)) == [b"\xff.mtl", b"\xff.obj", b"\xff.png"]
    obj = open(folder + b"/\xff.obj", "rb").read()
    mtl = open(folder + b"/\xff.mtl", "rb").read()
    assert b"\nmtllib \xff.mtl\n" in obj
    assert b"map_Kd \xff.png\n" in mtl
    assert obj.startswith(b"# ") and obj.isascii() is False and obj.count(b"\xff") == 1    # only the name's byte
    v = np.array([line.split()[1:] for line in obj.splitlines() if line.startswith(b"v ")], float)
    assert len(v) > 1000 and np.isfinite(v).all()


def test_input_names_that_are_not_utf8_are_escaped_in_the_obj_comment(tmp_path):
    folder = os.fsencode(tmp_path)
    fap = folder + b"/\xfe.fap"
    with open(os.path.join(SAMPLES, "smile.fap"), "rb") as src, open(fap, "wb") as dst:
        dst.write(src.read())
    r = _run_bytes(b"export", b"--fap", fap, b"--frame", b"3", b"--out", folder + b"/a.obj")
    assert r.returncode == 0, r.stderr.decode(errors="replace")[-2000:]
    obj = open(folder + b"/a.obj", "rb").read()
    obj.decode("utf-8")
    assert b"frame 3 of " in obj and obj.splitlines()[0].endswith(b"\\udcfe.fap")


def test_an_fdp_out_name_that_is_not_utf8_is_refused_before_any_work(tmp_path):
    folder = os.fsencode(tmp_path)
    r = _run_bytes(b"export", b"--fdp-out", folder + b"/\xff.wrl", timeout=120)
    assert r.returncode == 2, r.stderr
    err = r.stderr.decode()
    assert "UTF-8" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert os.listdir(folder) == []
