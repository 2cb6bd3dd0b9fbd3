"""The head written as an FDP with Face Animation Tables (export --fdp-out), read back
as a substitute model and played: it must move as the project's own rig does."""
from pathlib import Path

import numpy as np
import pytest
from conftest import run_cli
from mpeg4face.decoder.face import tables
from mpeg4face.decoder.face.rig import generic_rig
from mpeg4face.decoder.fdp.definition import parse_fdp, read_fdp
from mpeg4face.decoder.personalise.fdp_export import HOLD_BORDER, export_fdp
from mpeg4face.decoder.personalise.substitute import substitute_model
from mpeg4face.decoder.stream.fap_file import read_fap
from mpeg4face.decoder.stream.high_level import resolve_for_rig, resolve_sequence

SAMPLES = Path(__file__).parents[1] / "samples"
STREAMS = sorted(SAMPLES.glob("*.fap"))


@pytest.fixture(scope="module")
def exported():
    rig = generic_rig()
    out = export_fdp(rig.head, rig)
    fdp = parse_fdp(out.text, "face.wrl")
    model, table_rig = substitute_model(fdp, rig.head)
    return rig, out, fdp, model, table_rig


def _errors(rig, other, values):
    h = float(np.ptp(rig.head.positions[:, 1]))
    e = np.stack([np.linalg.norm(rig.pose(v).positions.astype(np.float64) - other.pose(v).positions, axis=1)
                  for v in values])
    return e.max() / h, e.mean() / h


def test_the_exported_fdp_is_a_substitute_model_of_the_same_head(exported):
    rig, _, fdp, model, table_rig = exported
    assert fdp.is_substitute and fdp.fit is not None
    assert model.n_vertices == rig.head.n_vertices
    assert np.allclose(model.positions, rig.head.positions, atol=1e-6)
    assert np.array_equal(model.triangles, rig.head.triangles)
    for name, value in rig.fapu.reference().items():
        assert table_rig.fapu.reference()[name] == pytest.approx(value, rel=1e-6)
    fps = rig.head.feature_point_positions()
    assert all(np.allclose(fdp.points[k], fps[k], atol=1e-7) for k in tables.feature_point_labels())
    # every low-level FAP the rig moves has a table; the FIT is the default rules
    assert {t.fap for t in fdp.face_tables} >= set(range(3, 69)) - {29, 30}
    assert len(fdp.fit.rules) == 76


@pytest.mark.parametrize("path", STREAMS, ids=lambda p: p.name)
def test_the_sample_streams_play_on_the_export_as_on_the_rig(exported, path):
    rig, _, _, _, table_rig = exported
    seq = read_fap(path)
    values = resolve_sequence(seq)
    assert np.array_equal(values, resolve_for_rig(seq, table_rig))      # its FIT interpolates as the rules do
    worst, mean = _errors(rig, table_rig, values[::2])
    print(f"{path.name}: max {worst * 100:.3f} %, mean {mean * 100:.5f} % of the head's height")
    assert worst <= 0.005 and mean <= 0.001


def test_each_fap_alone_is_within_the_stated_bound_at_its_borders_and_between(exported):
    rig, out, _, _, table_rig = exported
    h = float(np.ptp(rig.head.positions[:, 1]))
    rng = np.random.default_rng(4)
    for fap, borders in out.borders.items():
        inner = [b for b in borders if abs(b) < HOLD_BORDER]
        for value in [*inner, *rng.uniform(min(inner), max(inner), 3)]:
            v = np.zeros(68)
            v[fap - 1] = value
            err = np.linalg.norm(rig.pose(v).positions - table_rig.pose(v).positions, axis=1).max() / h
            # exact at the borders (but for rounding); between them the bound (0.02 %), but for the
            # rig's own jumps (the lids' lift over the cornea) and the head turned beyond a radian
            bound = out.tolerance / h if value in inner else (0.004 if fap in (19, 20, 21, 22, 47, 48, 49, 50) else 0.0006)
            assert err <= bound, (fap, value, err)


def test_rigid_parts_move_by_transforms_only(exported):
    _, _, fdp, _, _ = exported
    by = {t.fap: t for t in fdp.face_tables}
    meshes = lambda fap: {m.node.name for m in by[fap].meshes}
    for fap in (48, 49, 50):
        assert meshes(fap) == {"Skin"}                    # the lower neck turns less than the head
        assert {d.node.name for d in by[fap].transforms} == {"HeadYaw" if fap == 49 else "HeadPitchRoll"}
    for fap, eye in ((23, "EyeLMesh"), (26, "EyeRMesh"), (27, "EyeLMesh")):
        assert eye not in meshes(fap)
    jaw = by[3]
    assert {d.node.name for d in jaw.transforms} == {"Jaw"}
    teeth = [m for m in jaw.meshes if m.node.name == "TeethLower"]
    # the lower teeth ride the Jaw transform: their table only undoes it for negative values
    assert teeth
    positive = np.asarray(teeth[0].borders[:-1]) >= 0
    assert np.abs(teeth[0].displacements[:, positive]).max() == 0
    assert np.abs(teeth[0].displacements[:, ~positive]).max() > 0


def test_the_export_renders_with_the_same_silhouette(ctx, exported):
    from mpeg4face.render.offscreen import OffscreenRenderer

    rig, _, _, model, table_rig = exported
    seq = read_fap(SAMPLES / "head_turn.fap")
    values = resolve_sequence(seq)
    frame = int(np.abs(values[:, 48]).argmax())
    own = OffscreenRenderer((160, 160), samples=0, ctx=ctx, head=rig.head)
    sub = OffscreenRenderer((160, 160), samples=0, ctx=ctx, head=model)
    try:
        cam = own.camera("three-quarter")
        far = rig.head.positions + 1000.0
        empty = own.render(positions=far, camera=cam).astype(int)
        a = own.render(positions=rig.pose(values[frame]).positions, camera=cam).astype(int)
        b = sub.render(positions=table_rig.pose(values[frame]).positions, camera=cam).astype(int)
    finally:
        own.release()
        sub.release()
    ma = np.abs(a - empty).sum(axis=2) > 12
    mb = np.abs(b - empty).sum(axis=2) > 12
    iou = (ma & mb).sum() / (ma | mb).sum()
    assert ma.sum() > 3000 and iou >= 0.99, iou
    # and it looks like the same face: colours close where both are drawn
    assert np.median(np.abs(a - b).sum(axis=2)[ma & mb]) < 40


def test_a_textured_personalised_head_round_trips(tmp_path):
    rig0 = generic_rig()
    fdp = read_fdp(str(SAMPLES / "astronaut.json"))
    from mpeg4face.decoder.face.rig import FaceRig
    from mpeg4face.decoder.personalise.pipeline import personalise

    head = personalise(rig0.head, fdp).head
    rig = FaceRig(head, template=rig0)
    out = export_fdp(head, rig, "astro.png")
    assert set(out.images) == {"astro.png"} and out.images["astro.png"].shape == head.texture.atlas.shape
    back = parse_fdp(out.text, str(tmp_path / "astro.wrl"))
    back.scene_images.update(out.images)
    model, table_rig = substitute_model(back, rig0.head)
    assert model.texture is not None and model.n_vertices == head.n_vertices
    values = resolve_sequence(read_fap(SAMPLES / "smile.fap"))[::3]
    worst, mean = _errors(rig, table_rig, values)
    assert worst <= 0.005 and mean <= 0.001


def test_cli_writes_the_fdp_and_plays_it(tmp_path):
    out = tmp_path / "face.wrl"
    r = run_cli("export", "--fdp-out", str(out), "--fdp-tolerance", "0.05", timeout=300)
    assert r.returncode == 0, r.stderr
    assert "Face Animation Tables" in r.stderr and " MB" in r.stderr
    assert out.stat().st_size > 1e6 and out.read_text().startswith("#VRML V2.0 utf8")
    obj = tmp_path / "moved.obj"
    r = run_cli("export", "--fdp", str(out), "--fap", str(SAMPLES / "speech.fap"), "--frame", "20",
                "--out", str(obj), timeout=300)
    assert r.returncode == 0, r.stderr
    assert "substitute model" in r.stderr
    # a substitute model is not exported again; a wrong name is refused before any work
    r = run_cli("export", "--fdp", str(out), "--fdp-out", str(tmp_path / "again.wrl"), timeout=300)
    assert r.returncode == 2 and "substitute model" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "again.wrl").exists()
    r = run_cli("export", "--fdp-out", str(tmp_path / "face.obj"))
    assert r.returncode == 2 and ".wrl" in r.stderr
    r = run_cli("export")
    assert r.returncode == 2 and "--fdp-out" in r.stderr
