"""glTF 2.0 export (issue 18, first part): the head with FAP morph targets and joints,
checked by the Khronos validator, and played back from the file alone (tests/gltfkit.py)
against the project's rig."""
import json
import os
import shutil
import subprocess
from pathlib import Path

import gltfkit
import numpy as np
import pygltflib
import pytest
from conftest import run_cli
from mpeg4face.decoder.face import tables
from mpeg4face.decoder.face.rig import generic_rig
from mpeg4face.decoder.stream.fap_file import read_fap
from mpeg4face.decoder.stream.high_level import resolve_sequence

from mpeg4face.gltf_export import LINEAR_WEIGHT_SCALE, build_gltf, gltf_bytes

ROOT = Path(__file__).parents[1]
SAMPLES = ROOT / "samples"
VALIDATOR = ROOT / ".node" / "node_modules"


def validate(path) -> dict:
    """The Khronos validator's report (scripts/test.sh installs it into .node/)."""
    assert shutil.which("node") and (VALIDATOR / "gltf-validator").is_dir(), \
        "the glTF validator is missing: run scripts/test.sh (it installs Node.js and gltf-validator)"
    r = subprocess.run(["node", str(ROOT / "tests" / "gltf_validate.js"), str(path)], capture_output=True, text=True,
                       env={**os.environ, "NODE_PATH": str(VALIDATOR)}, timeout=120, check=False)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


@pytest.fixture(scope="module")
def speech_glb(tmp_path_factory):
    rig = generic_rig()
    values = resolve_sequence(read_fap(SAMPLES / "speech.fap"))
    path = tmp_path_factory.mktemp("gltf") / "speech.glb"
    path.write_bytes(gltf_bytes(build_gltf(rig.head, rig, values, 25.0)))
    return path, values


def _height(rig):
    return float(np.ptp(rig.head.positions[:, 1]))


def test_the_glb_passes_the_khronos_validator(speech_glb):
    report = validate(speech_glb[0])
    assert report["issues"]["numErrors"] == 0 and report["issues"]["numWarnings"] == 0, report["issues"]["messages"]
    info = report["info"]
    assert info["hasMorphTargets"] and info["hasSkins"] and info["animationCount"] == 1
    assert info["totalVertexCount"] == generic_rig().head.n_vertices


def test_morph_targets_are_named_by_the_standard(speech_glb):
    doc = pygltflib.GLTF2().load(str(speech_glb[0]))
    mesh = doc.meshes[0]
    names = mesh.extras["targetNames"]
    assert len(names) == len(mesh.primitives[0].targets) == len(mesh.extras["mpeg4face"]["targets"])
    for name in ("raise_b_midlip", "stretch_l_cornerlip", "raise_l_i_eyebrow", "puff_r_cheek", "raise_nose",
                 "pull_l_ear"):
        assert name in names
    # nonlinear FAPs come as intervals, named by FAP and borders
    assert any(n.startswith("close_t_l_eyelid[") for n in names)
    assert any(n.startswith("open_jaw[") for n in names)
    fap_names = {f.name for f in tables.faps()}
    assert all(n.split("[")[0] in fap_names for n in names[:-52])       # then ARKit's 52
    assert [doc.nodes[j].name for j in doc.skins[0].joints] == ["root", "head_yaw", "head_pitch_roll", "eye_l",
                                                               "eye_r", "jaw"]


def test_translational_faps_are_reproduced_exactly():
    rig = generic_rig()
    linear = [f.number for f in tables.faps()[2:] if f.number in (4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 16, 17, 31, 32,
                                                                   33, 34, 35, 36, 37, 38, 39, 40, 61, 62, 63, 64)]
    rng = np.random.default_rng(8)
    values = np.zeros((6, 68))
    for k in range(6):
        for fap in linear:
            lo, hi = tables.fap(fap).intra_range
            values[k, fap - 1] = rng.uniform(0.3 * lo, 0.3 * hi)
    doc = build_gltf(rig.head, rig, values, 25.0)
    back = pygltflib.GLTF2.load_from_bytes(gltf_bytes(doc))
    names = back.meshes[0].extras["targetNames"]
    assert all(tables.fap(f).name in names for f in linear)             # each one target, not intervals
    for k in range(6):
        err = np.linalg.norm(gltfkit.pose(back, k) - rig.pose(values[k]).positions, axis=1).max()
        assert err <= 1e-5 * _height(rig), (k, err)
    # a weight is the FAP value over 1024
    w = gltfkit.accessor(back, back.animations[0].samplers[0].output).reshape(6, -1)
    j = names.index("raise_b_midlip")
    assert np.allclose(w[:, j], values[:, 4] / LINEAR_WEIGHT_SCALE, atol=1e-6)


@pytest.mark.parametrize("stream", sorted(p.name for p in SAMPLES.glob("*.fap")))
def test_the_sample_streams_play_from_the_file_as_on_the_rig(stream, tmp_path):
    rig = generic_rig()
    values = resolve_sequence(read_fap(SAMPLES / stream))
    path = tmp_path / "a.glb"
    path.write_bytes(gltf_bytes(build_gltf(rig.head, rig, values, 25.0)))
    doc = pygltflib.GLTF2().load(str(path))
    assert np.abs(gltfkit.pose(doc) - rig.head.positions).max() < 1e-5 * _height(rig)       # the rest pose
    e = np.stack([np.linalg.norm(gltfkit.pose(doc, i) - rig.pose(values[i]).positions, axis=1)
                  for i in range(0, len(values), 4)])
    print(f"{stream}: max {e.max() / _height(rig) * 100:.3f} %, mean {e.mean() / _height(rig) * 100:.5f} %")
    assert e.max() <= 0.005 * _height(rig)


def test_the_file_says_how_fap_values_drive_it(speech_glb):
    """mesh.extras.mpeg4face (target FAPs and intervals, joint axes and rates) lets a
    player drive the file with FAP values alone (the browser viewer does): the same
    poses as the animation the exporter wrote, and as the rig."""
    path, values = speech_glb
    doc = pygltflib.GLTF2().load(str(path))
    rig = generic_rig()
    ex = doc.meshes[0].extras["mpeg4face"]
    assert set(ex["joints"]) == {"head_yaw", "head_pitch_roll", "eye_l", "eye_r", "jaw"}
    assert [r[0] for r in ex["joints"]["head_pitch_roll"]["rotations"]] == [48, 50]
    turned = np.zeros(68)
    turned[[2, 22, 48]] = (300, 20000, -20000)           # jaw, eye yaw, head yaw
    for k in list(range(0, len(values), 10)) + [None]:
        v = rig.clamp(values[k]) if k is not None else rig.clamp(turned)
        got = gltfkit.pose(doc, values=v)
        if k is not None:
            assert np.abs(got - gltfkit.pose(doc, k)).max() < 1e-5 * _height(rig)
        assert np.linalg.norm(got - rig.pose(v).positions, axis=1).max() <= 0.005 * _height(rig)
    # the feature points on the file's vertices
    fp = ex["featurePoints"]
    assert len(fp) == 84
    base = gltfkit.accessor(doc, doc.meshes[0].primitives[0].attributes.POSITION)
    want = rig.head.feature_point_positions()
    for label in ("2.1", "8.3", "4.1", "3.5"):
        p = np.asarray(fp[label]["weights"]) @ base[fp[label]["vertices"]] + fp[label]["offset"]
        assert np.allclose(p, want[label], atol=1e-5 * _height(rig)), label


def test_a_textured_head_exports_as_gltf_with_its_atlas(tmp_path):
    out = tmp_path / "astro.gltf"
    r = run_cli("export", "--fdp", str(SAMPLES / "astronaut.json"), "--out", str(out), timeout=300)
    assert r.returncode == 0, r.stderr
    assert "morph targets" in r.stderr
    report = validate(out)
    assert report["issues"]["numErrors"] == 0 and report["info"]["hasTextures"]
    doc = pygltflib.GLTF2().load(str(out))
    assert doc.images and doc.materials[0].pbrMetallicRoughness.baseColorTexture is not None
    uv = gltfkit.accessor(doc, doc.meshes[0].primitives[0].attributes.TEXCOORD_0)
    assert uv.min() >= 0 and uv.max() <= 1


def test_cli_gltf_export_and_its_errors(tmp_path):
    glb = tmp_path / "anim.glb"
    r = run_cli("export", "--fap", str(SAMPLES / "blink.fap"), "--out", str(glb), timeout=300)
    assert r.returncode == 0, r.stderr
    assert "an animation of" in r.stderr and glb.read_bytes()[:4] == b"glTF"
    r = run_cli("export", "--out", str(tmp_path / "x.stl"))
    assert r.returncode == 2 and ".glb" in r.stderr and "Traceback" not in r.stderr


def test_the_arkit_blendshapes_are_a_second_morph_set(speech_glb):
    doc = pygltflib.GLTF2().load(str(speech_glb[0]))
    names = doc.meshes[0].extras["targetNames"]
    assert names[-52:] == list(tables.ARKIT_NAMES)
    rig = generic_rig()
    prim = doc.meshes[0].primitives[0]
    base = gltfkit.accessor(doc, prim.attributes.POSITION)
    k = names.index("jawOpen")
    jaw = gltfkit.accessor(doc, prim.targets[k]["POSITION"] if isinstance(prim.targets[k], dict)
                           else prim.targets[k].POSITION)
    want = rig.pose(tables.arkit_faps()[tables.ARKIT_NAMES.index("jawOpen")]).positions
    assert np.abs(base + jaw - want).max() < 1e-5 * _height(rig)
    # the FAP animation leaves them at 0
    w = gltfkit.accessor(doc, doc.animations[0].samplers[0].output).reshape(-1, len(names))
    assert not w[:, -52:].any() and w[:, :-52].any()


def test_the_hair_brows_and_lashes_export_and_follow(tmp_path):
    """With a look, the glTF carries each proxy as a primitive of the head's mesh with the
    head's morph targets and joint: driven by FAP values from the file alone, the brows
    rise with a brow FAP, the lashes close with the lid and the hair turns with the head,
    where the renderer's binding (``ProxySet.pose`` on the rig's pose) puts them; and the
    file passes the Khronos validator."""
    from mpeg4face.decoder.face.proxies import Look, ProxySet
    from mpeg4face.decoder.face.rig import fap_vector

    rig = generic_rig()
    look = Look()
    doc = build_gltf(rig.head, rig, look=look)
    path = tmp_path / "hair.glb"
    path.write_bytes(gltf_bytes(doc))
    report = validate(path)
    assert report["issues"]["numErrors"] == 0, report["issues"]["messages"][:5]
    doc = pygltflib.GLTF2().load(str(path))
    prims = doc.meshes[0].primitives
    proxies = look.proxies(rig.head)
    assert [p.extras["proxy"] for p in prims[1:]] == [p.name for p in proxies]
    assert len({len(p.targets) for p in prims}) == 1
    for p in prims[1:]:
        m = doc.materials[p.material]
        assert m.alphaMode == "MASK" and m.pbrMetallicRoughness.baseColorTexture is not None
    pset = ProxySet(proxies)
    H = _height(rig)
    for faps in ({"raise_l_i_eyebrow": 200, "raise_r_o_eyebrow": -150}, {"close_t_l_eyelid": 600},
                 {"head_yaw": 25000, "head_pitch": -15000, "open_jaw": 500}):
        values = fap_vector(faps)
        want = pset.pose(rig.pose(values).positions.astype(float))[0]
        rest = pset.pose(rig.head.positions)[0]
        for k, (p, rng) in enumerate(zip(proxies, pset.ranges), start=1):
            got = gltfkit.pose(doc, values=rig.clamp(values), primitive=k)
            err = np.abs(got - want[rng]).max() / H
            moved = np.abs(want[rng] - rest[rng]).max() / H
            print(f"{faps}: {p.name} moved {100 * moved:.2f} % H, glTF off by {100 * err:.3f} % H")
            assert err < 0.002 + 0.02 * moved
