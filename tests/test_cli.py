"""The command line as a user runs it: real processes, real files, exit statuses."""
import json
import os

import numpy as np
import pytest
from conftest import load_png, run_cli


def _clean_error(r):
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    assert r.stderr.strip()
    return r.stderr


def test_render_writes_a_png_of_the_requested_size(tmp_path):
    out = tmp_path / "neutral.png"
    r = run_cli("render", "--out", str(out), "--size", "320x240", "--view", "three-quarter")
    assert r.returncode == 0, r.stderr
    img = load_png(out)
    assert img.shape == (240, 320, 3)
    assert img.std() > 10           # a face, not a blank image
    assert [p.name for p in tmp_path.iterdir()] == ["neutral.png"]    # no temporary left over


@pytest.mark.parametrize("size", ["0x0", "0x512", "512x-3", "abc", "512", "99999x10"])
def test_bad_size_is_a_clear_error(tmp_path, size):
    out = tmp_path / "n.png"
    err = _clean_error(run_cli("render", "--out", str(out), "--size", size))
    assert "size" in err
    assert not out.exists()


def test_unwritable_output_is_a_clear_error(tmp_path):
    err = _clean_error(run_cli("render", "--out", str(tmp_path / "missing" / "n.png")))
    assert "does not exist" in err
    (tmp_path / "dir.png").mkdir()
    err = _clean_error(run_cli("render", "--out", str(tmp_path / "dir.png")))
    assert "is a folder" in err
    err = _clean_error(run_cli("render", "--out", "/proc/mpeg4face-test.png"))
    assert "mpeg4face-test.png" in err
    err = _clean_error(run_cli("render", "--out", str(tmp_path / "n.jpg")))
    assert "PNG" in err


def test_existing_output_is_replaced_whole(tmp_path):
    out = tmp_path / "n.png"
    out.write_bytes(b"old")
    assert run_cli("render", "--out", str(out), "--size", "64x64").returncode == 0
    assert load_png(out).shape == (64, 64, 3)


def test_unknown_view_is_a_clear_error(tmp_path):
    err = _clean_error(run_cli("render", "--out", str(tmp_path / "n.png"), "--view", "top"))
    assert "top" in err and "front" in err


def test_every_subcommand_has_help():
    for cmd in ([], ["render"], ["model"], ["bench"]):
        r = run_cli(*cmd, "--help")
        assert r.returncode == 0 and "usage" in r.stdout
    _clean_error(run_cli())
    _clean_error(run_cli("fly"))


def test_model_json(head):
    r = run_cli("model", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert set(d) == {"vertices", "triangles", "parts", "feature_points", "fapu0", "fapu", "units"}
    assert d["vertices"] == head.n_vertices == sum(d["parts"].values())
    assert list(d["parts"]) == ["skin", "eye_l", "eye_r", "teeth_upper", "teeth_lower", "tongue"]
    assert d["triangles"] == len(head.triangles)
    assert len(d["feature_points"]) == 84 and len(d["feature_points"]["2.1"]) == 3
    for k in ("IRISD", "ES", "ENS", "MNS", "MW"):
        assert d["fapu"][k] == pytest.approx(d["fapu0"][k + "0"] / 1024, rel=1e-5)
    assert d["fapu"]["AU"] == 1e-5
    assert "decimetre" in d["units"]
    fp = head.feature_point_positions()
    assert np.allclose(d["feature_points"]["9.3"], fp["9.3"], atol=1e-6)


def test_model_text_summary():
    r = run_cli("model")
    assert r.returncode == 0 and "feature points" in r.stdout and "IRISD0" in r.stdout


def test_model_overlay_sheet(tmp_path):
    out = tmp_path / "fp.png"
    r = run_cli("model", "--overlay", str(out), "--size", "300x300")
    assert r.returncode == 0, r.stderr
    sheet = load_png(out)
    assert sheet.shape == (600, 600, 3)
    plain = run_cli("render", "--out", str(tmp_path / "plain.png"), "--size", "300x300")
    assert plain.returncode == 0
    # the front panel is the plain front render plus marks and labels
    front = sheet[:300, :300].astype(int)
    diff = np.abs(front - load_png(tmp_path / "plain.png").astype(int)).max(axis=2)
    assert 0.002 < (diff > 60).mean() < 0.3
    _clean_error(run_cli("model", "--overlay", str(tmp_path / "nope" / "fp.png")))


def test_bench_prints_its_table(tmp_path):
    plot = tmp_path / "rd.png"
    r = run_cli("bench", "--repeat", "1", "--frames", "3", "--size", "128x128", "--rd-plot", str(plot), timeout=300)
    assert r.returncode == 0, r.stderr
    for words in ("model load", "first frame", "shell to neutral.png", "steady headless frames/s",
                  "loopback through serve", "relay on NATS", "receiver memory", "room window",
                  "rate-distortion curves"):
        assert words in r.stdout
    img = load_png(plot)                                  # the curves, drawn where asked
    assert img.shape[0] > 200 and img.shape[1] > 200 and img.std() > 10
    _clean_error(run_cli("bench", "--repeat", "0"))


SAMPLES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "samples")


def test_render_one_fap_frame(tmp_path):
    out = tmp_path / "smile.png"
    r = run_cli("render", "--fap", os.path.join(SAMPLES, "smile.fap"), "--frame", "40", "--out", str(out),
                "--size", "160x160")
    assert r.returncode == 0, r.stderr
    neutral = tmp_path / "n.png"
    assert run_cli("render", "--out", str(neutral), "--size", "160x160").returncode == 0
    assert np.abs(load_png(out).astype(int) - load_png(neutral).astype(int)).max() > 40


def test_render_all_frames_numbered(tmp_path):
    from mpeg4face.decoder.stream.fap_file import read_fap

    path = os.path.join(SAMPLES, "blink.fap")
    out = tmp_path / "frames"
    r = run_cli("render", "--fap", path, "--all-frames", "--out-dir", str(out), "--size", "64x64")
    assert r.returncode == 0, r.stderr
    names = sorted(p.name for p in out.iterdir())
    n = len(read_fap(path))
    assert names == [f"frame_{i:05d}.png" for i in range(n)]
    assert load_png(out / names[-1]).shape == (64, 64, 3)


def test_fap_input_errors(tmp_path):
    smile = os.path.join(SAMPLES, "smile.fap")
    err = _clean_error(run_cli("render", "--fap", smile, "--frame", "9999", "--out", str(tmp_path / "a.png")))
    assert "out of range" in err
    err = _clean_error(run_cli("render", "--fap", str(tmp_path / "none.fap"), "--out", str(tmp_path / "a.png")))
    assert "not found" in err
    bad = tmp_path / "bad.fap"
    bad.write_text("2.1 bad 25 1\n0 0 1\n0 5\n")
    err = _clean_error(run_cli("render", "--fap", str(bad), "--out", str(tmp_path / "a.png")))
    assert f"{bad}:2:" in err
    empty = tmp_path / "empty.fap"
    empty.write_text("2.1 empty 25 0\n")
    err = _clean_error(run_cli("render", "--fap", str(empty), "--out", str(tmp_path / "a.png")))
    assert "no frames" in err
    _clean_error(run_cli("render", "--fap", smile, "--all-frames", "--out", str(tmp_path / "a.png")))
    _clean_error(run_cli("render", "--all-frames", "--out-dir", str(tmp_path / "d")))
    _clean_error(run_cli("render", "--fap", smile, "--all-frames", "--out-dir", str(tmp_path / "x" / "y")))
    assert not (tmp_path / "a.png").exists()


def test_export_obj_and_feature_points(tmp_path, head):
    from mpeg4face.decoder.face.rig import generic_rig
    from mpeg4face.decoder.fdp.obj import read_obj
    from mpeg4face.decoder.stream.fap_file import read_fap

    mesh, fpj = tmp_path / "m.obj", tmp_path / "fp.json"
    speech = os.path.join(SAMPLES, "speech.fap")
    r = run_cli("export", "--fap", speech, "--frame", "20", "--out", str(mesh), "--fp-json", str(fpj))
    assert r.returncode == 0, r.stderr
    obj = read_obj(mesh)
    assert list(obj.groups) == ["skin", "eye_l", "eye_r", "teeth_upper", "teeth_lower", "tongue"]
    assert len(obj.positions) == head.n_vertices
    assert sum(len(f) for f in obj.groups.values()) == len(head.triangles)
    for part, faces in obj.groups.items():
        a, b = head.part_ranges[part]
        used = np.unique(np.asarray(faces))
        assert used.min() >= a and used.max() < b
    pose = generic_rig().pose(read_fap(speech).held_values()[0][20])
    assert np.allclose(obj.positions, pose.positions, atol=2e-6)
    doc = json.loads(fpj.read_text())
    assert set(doc) == {"feature_points", "fapu"} and len(doc["feature_points"]) == 84
    fp = head.feature_points.as_dict(pose.positions)
    assert np.allclose(doc["feature_points"]["2.3"], fp["2.3"], atol=2e-6)
    assert doc["fapu"]["MNS"] == pytest.approx(head.fapu.MNS)
    # neutral export
    assert run_cli("export", "--out", str(mesh)).returncode == 0
    assert np.allclose(read_obj(mesh).positions, head.positions, atol=2e-6)
    _clean_error(run_cli("export", "--out", str(tmp_path / "m.stl")))
    _clean_error(run_cli("export", "--out", str(tmp_path / "no" / "m.obj")))


def test_samples_are_valid_and_move():
    from mpeg4face.decoder.stream.fap_file import read_fap

    names = sorted(p for p in os.listdir(SAMPLES) if p.endswith(".fap"))
    assert names == ["blink.fap", "head_turn.fap", "look_around.fap", "smile.fap", "speech.fap"]
    for name in names:
        s = read_fap(os.path.join(SAMPLES, name))
        assert s.warnings == [] and s.fps == 25 and s.duration >= 2.5, name
        assert np.abs(s.values).max() > 100, name


def test_fdp_on_every_command(tmp_path, head, xvfb):
    from conftest import run_cli_env
    from mpeg4face.decoder.fdp.obj import read_obj

    fdp = os.path.join(SAMPLES, "person.wrl")
    r = run_cli("model", "--fdp", fdp, "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    generic = json.loads(run_cli("model", "--json").stdout)
    assert set(d) == set(generic) and d["vertices"] == generic["vertices"]
    assert d["fapu0"]["ES0"] != pytest.approx(generic["fapu0"]["ES0"], rel=1e-3)
    assert not np.allclose(d["feature_points"]["2.1"], generic["feature_points"]["2.1"], atol=1e-3)
    mesh, fpj = tmp_path / "p.obj", tmp_path / "p.json"
    r = run_cli("export", "--fdp", fdp, "--out", str(mesh), "--fp-json", str(fpj))
    assert r.returncode == 0, r.stderr
    doc = json.loads(fpj.read_text())
    assert np.allclose(doc["feature_points"]["9.3"], d["feature_points"]["9.3"], atol=1e-5)
    assert doc["fapu"]["ES"] == pytest.approx(d["fapu"]["ES"], rel=1e-5)
    assert np.abs(read_obj(mesh).positions - head.positions).max() > 0.01
    partial = os.path.join(SAMPLES, "person_partial.json")
    r = run_cli("render", "--fdp", partial, "--fap", os.path.join(SAMPLES, "smile.fap"), "--frame", "30",
                "--out", str(tmp_path / "s.png"), "--size", "96x96")
    assert r.returncode == 0 and "were missing and taken from the fitted shape prior" in r.stderr, r.stderr
    r = run_cli_env("play", "--fdp", fdp, "--fap", os.path.join(SAMPLES, "blink.fap"), "--exit-after", "1",
                    "--size", "96x96", env={"DISPLAY": xvfb})
    assert r.returncode == 0, r.stderr


def test_bad_fdp_files_are_clear_errors(tmp_path):
    bad = tmp_path / "bad.wrl"
    bad.write_text("#VRML V2.0 utf8\nFDP {\n featurePointsCoord Coordinate { point [ 0 0 0, 1 0 0,\n 0 1 ] }\n}\n")
    err = _clean_error(run_cli("model", "--fdp", str(bad), "--json"))
    assert "bad.wrl:3:" in err and "multiple of 3" in err
    few = tmp_path / "few.json"
    few.write_text('{"feature_points": {"2.1": [0, 0, 0], "2.2": [1, 0, 0], "9.3": [0, 1, 0]}}')
    assert "at least 4" in _clean_error(run_cli("export", "--fdp", str(few), "--out", str(tmp_path / "x.obj")))
    assert not (tmp_path / "x.obj").exists()
    _clean_error(run_cli("render", "--fdp", str(tmp_path / "none.wrl"), "--out", str(tmp_path / "x.png")))


def test_textured_export_writes_the_atlas_and_material(tmp_path):
    from mpeg4face.decoder.fdp.surface import read_surface

    mesh = tmp_path / "astro.obj"
    r = run_cli("export", "--fdp", os.path.join(SAMPLES, "astronaut.wrl"), "--out", str(mesh))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "astro.png").exists() and (tmp_path / "astro.mtl").exists()
    assert "map_Kd astro.png" in (tmp_path / "astro.mtl").read_text()
    s = read_surface(mesh)                       # an OBJ viewer sees a textured mesh
    assert s.textured and s.image == str(tmp_path / "astro.png")
    assert s.corner_uv.min() >= 0 and s.corner_uv.max() <= 1
    png = load_png(tmp_path / "astro.png")
    assert png.shape[0] > 256 and png.shape[1] > 512           # photo part + eye and mouth pictures


def test_textured_render_and_bad_images(tmp_path):
    r = run_cli("render", "--fdp", os.path.join(SAMPLES, "astronaut.json"), "--out", str(tmp_path / "a.png"),
                "--size", "128x128")
    assert r.returncode == 0, r.stderr
    img = load_png(tmp_path / "a.png")
    assert img.shape == (128, 128, 3)
    doc = json.loads(open(os.path.join(SAMPLES, "astronaut.json")).read())
    doc["texture"]["image"] = "nope.png"
    (tmp_path / "f.json").write_text(json.dumps(doc))
    err = _clean_error(run_cli("render", "--fdp", str(tmp_path / "f.json"), "--out", str(tmp_path / "b.png")))
    assert "nope.png" in err and "not found" in err
    (tmp_path / "nope.png").write_text("hello")
    err = _clean_error(run_cli("export", "--fdp", str(tmp_path / "f.json"), "--out", str(tmp_path / "b.obj")))
    assert "not an image" in err
    assert not (tmp_path / "b.obj").exists() and not (tmp_path / "b.mtl").exists()


def test_cli_runs_blas_on_one_thread_unless_told_otherwise():
    """Threaded OpenBLAS spins on a loaded machine (texture fitting 80x slower with one
    of two cores busy): the command line asks for one thread before numpy loads, and a
    user's own setting wins."""
    import subprocess
    import sys

    probe = ("import mpeg4face.cli, numpy, os; "
             "print(os.environ['OPENBLAS_NUM_THREADS'], os.environ['MKL_NUM_THREADS'])")
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["1", "1"]
    env["OPENBLAS_NUM_THREADS"] = "2"
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["2", "1"]


def test_an_internal_error_is_one_line_without_a_traceback(monkeypatch, capsys):
    """A bug (not bad input) ends with exit status 1 and one line naming it; the
    traceback comes with MPEG4FACE_DEBUG=1."""
    from mpeg4face import cli

    def broken(args):
        raise ZeroDivisionError("division by zero")

    monkeypatch.delenv("MPEG4FACE_DEBUG", raising=False)
    parser = cli.build_parser
    monkeypatch.setattr(cli, "build_parser", lambda: _with_func(parser(), broken))
    assert cli.main(["model"]) == 1
    err = capsys.readouterr().err
    assert "internal error: ZeroDivisionError" in err and "Traceback" not in err and err.count("\n") == 1
    monkeypatch.setenv("MPEG4FACE_DEBUG", "1")
    with pytest.raises(ZeroDivisionError):
        cli.main(["model"])


def _with_func(parser, func):
    for action in parser._subparsers._group_actions:
        for sub in action.choices.values():
            sub.set_defaults(func=func)
    return parser
