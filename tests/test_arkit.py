"""ARKit blendshapes -> FAPs: the table derived from the ICT Face Model, and Live Link
Face CSV recordings converted to .fap streams."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest
from conftest import run_cli
from mpeg4face.decoder.errors import InputError
from mpeg4face.decoder.face import tables
from mpeg4face.decoder.stream.fap_file import read_fap
from mpeg4face.encoder.arkit import parse_arkit_csv

ROOT = Path(__file__).parents[1]
SAMPLE = ROOT / "samples" / "arkit_sample.csv"
ICT = ROOT.parent / "shared" / "assets" / "ict_facekit" / "ict_face_light.npz"
#: FAPs that mirror onto themselves with the opposite sign, and the eyeball yaws, which swap and flip
FLIP = {"shift_jaw", "bend_nose", "shift_tongue_tip", "head_yaw", "head_roll", "yaw_l_eyeball", "yaw_r_eyeball"}


def _n(name):
    return tables.fap(name).number - 1


def mirror_fap(name: str) -> str:
    for a, b in (("_l_", "_r_"), ("_lm", "_rm")):
        if a in name:
            return name.replace(a, b)
        if b in name:
            return name.replace(b, a)
    return name


def test_the_table_has_apple_s_52_names():
    assert len(tables.ARKIT_NAMES) == 52 == len(set(tables.ARKIT_NAMES))
    for name in ("jawOpen", "eyeBlinkLeft", "mouthSmileRight", "browInnerUp", "cheekPuff", "tongueOut",
                 "mouthRollUpper", "noseSneerLeft"):
        assert name in tables.ARKIT_NAMES
    A = tables.arkit_faps()
    assert A.shape == (52, 68) and not A.flags.writeable
    assert not A[tables.ARKIT_NAMES.index("tongueOut")].any()          # no ICT shape: no FAPs
    fit = tables.arkit_fit()
    assert set(fit) == set(tables.ARKIT_NAMES) and fit["tongueOut"] is None
    assert all(0 <= r < 1 for n, r in fit.items() if r is not None)


def test_left_and_right_shapes_map_to_mirror_faps():
    A = tables.arkit_faps()
    names = [f.name for f in tables.faps()]
    pairs = [(n, n.replace("Left", "Right")) for n in tables.ARKIT_NAMES if n.endswith("Left")]
    assert len(pairs) == 20 and ("jawLeft", "jawRight") in pairs and ("mouthLeft", "mouthRight") in pairs
    for left, right in pairs:
        a, b = A[tables.ARKIT_NAMES.index(left)], A[tables.ARKIT_NAMES.index(right)]
        mirrored = np.zeros(68)
        for k, v in enumerate(a):
            m = mirror_fap(names[k])
            mirrored[names.index(m)] = -v if names[k] in FLIP else v
        # (within 8 FAP units, 1/128 of a FAPU: the ICT shapes are not quite mirror images, e.g. its
        # browDown_R moves the chin by 6)
        assert np.allclose(mirrored, b, atol=8), (left, right, np.abs(mirrored - b).max())


def test_the_shapes_move_the_faps_they_should():
    A = tables.arkit_faps()
    row = lambda n: A[tables.ARKIT_NAMES.index(n)]
    assert row("jawOpen")[_n("open_jaw")] > 500 and row("jawOpen")[_n("raise_b_midlip")] < -500
    blink = row("eyeBlinkLeft")
    assert blink[_n("close_t_l_eyelid")] > 600 and abs(blink[_n("close_t_r_eyelid")]) < 3
    smile = row("mouthSmileLeft")
    assert smile[_n("raise_l_cornerlip_o")] > 100 and smile[_n("raise_l_cornerlip_o")] > 5 * abs(
        smile[_n("raise_r_cornerlip_o")])
    brows = row("browInnerUp")
    assert brows[_n("raise_l_i_eyebrow")] > 50 and brows[_n("raise_r_i_eyebrow")] > 50
    assert row("browDownLeft")[_n("raise_l_m_eyebrow")] < 0


@pytest.mark.skipif(not ICT.exists(), reason="the ICT Face Model (../shared) is not here")
def test_the_shipped_table_is_what_the_ict_data_gives(tmp_path, monkeypatch):
    spec = importlib.util.spec_from_file_location("make_arkit_map", ROOT / "tools" / "make_arkit_map.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    out = tmp_path / "decoder" / "face" / "data" / "tables"
    out.mkdir(parents=True)
    monkeypatch.setattr(tool, "ROOT", str(tmp_path))
    monkeypatch.setattr(tool, "ICT", str(ICT))
    assert tool.main() == 0
    shipped = ROOT / "decoder" / "face" / "data" / "tables"
    assert (out / "arkit_faps.csv").read_text() == (shipped / "arkit_faps.csv").read_text()
    assert (out / "arkit_fit.csv").read_text() == (shipped / "arkit_fit.csv").read_text()


def test_convert_gives_the_expected_faps(tmp_path):
    out = tmp_path / "ark.fap"
    r = run_cli("convert", "--from", "arkit", str(SAMPLE), "--out", str(out))
    assert r.returncode == 0, r.stderr
    seq = read_fap(out)
    assert len(seq) == 180 and seq.fps == 60
    A = tables.arkit_faps()
    blink = int(A[tables.ARKIT_NAMES.index("eyeBlinkLeft")][_n("close_t_l_eyelid")])
    assert abs(seq.values[30, _n("close_t_l_eyelid")] - blink) <= 1            # the blink's peak at 0.5 s
    assert seq.values[0, _n("close_t_l_eyelid")] == 0
    # the head turn: 0.35 rad at 1.5 s, in AU
    assert abs(seq.values[90, _n("head_yaw")] - 35000) <= 1
    assert seq.values[130, _n("open_jaw")] > 100                             # the jaw opening
    assert seq.values[20, _n("open_jaw")] == 0


def _sample_lines():
    return SAMPLE.read_text().splitlines()


@pytest.mark.parametrize("change, message", [
    (lambda ls: [ls[0].replace("JawOpen,", "")] + [",".join(l.split(",")[:-1]) for l in ls[1:]], "lacks 1 of the 52"),
    (lambda ls: ls[:5] + [ls[5].replace("0.0000", "zero", 1)] + ls[6:], "is not a number"),
    (lambda ls: ls[:5] + [ls[7]] + ls[6:], "does not come after"),
    (lambda ls: ls[:3] + [ls[3] + ",1"] + ls[4:], "columns; the header has"),
    (lambda ls: [ls[0]], "no frames"),
    (lambda ls: [ls[0].replace("Timecode", "Time")] + ls[1:], "no Timecode"),
    (lambda ls: ls[:4] + ["10:20:30:xx" + ls[4][ls[4].index(","):]] + ls[5:], "timecode"),
])
def test_malformed_csvs_are_clear_errors(tmp_path, change, message):
    lines = change(_sample_lines())
    with pytest.raises(InputError, match=message):
        parse_arkit_csv("\n".join(lines) + "\n", "rec.csv")
    path = tmp_path / "bad.csv"
    path.write_text("\n".join(lines) + "\n")
    r = run_cli("convert", "--from", "arkit", str(path), "--out", str(tmp_path / "o.fap"))
    assert r.returncode == 2 and "bad.csv" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "o.fap").exists()


def test_rotation_units_and_clipping():
    lines = _sample_lines()
    deg = parse_arkit_csv("\n".join(lines), "rec.csv", rotation_units="degrees")
    rad = parse_arkit_csv("\n".join(lines), "rec.csv")
    assert abs(deg.values[90, _n("head_yaw")] - rad.values[90, _n("head_yaw")] * np.pi / 180) <= 1
    over = [lines[0], lines[1].replace("0.0000", "1.5000", 1)] + lines[2:]
    seq = parse_arkit_csv("\n".join(over), "rec.csv")
    assert seq.warnings and "clipped" in seq.warnings[0]
    with pytest.raises(InputError, match="within"):
        parse_arkit_csv("\n".join([lines[0], lines[1].rsplit(",", 9)[0] + ",9" + ",0" * 8] + lines[2:]), "r.csv")
