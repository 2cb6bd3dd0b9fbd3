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


def test_bench_prints_its_table():
    r = run_cli("bench", "--repeat", "1", "--frames", "3", "--size", "128x128", timeout=300)
    assert r.returncode == 0, r.stderr
    for words in ("model load", "first frame", "shell to neutral.png", "steady headless frames/s"):
        assert words in r.stdout
    _clean_error(run_cli("bench", "--repeat", "0"))
