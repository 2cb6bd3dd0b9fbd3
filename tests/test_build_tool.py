"""The generic head is reproducible from the CC0 source in assets/ by the documented
build tool (run here without the slow ambient-occlusion bake)."""
import json
import os
import subprocess
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DATA = os.path.join(ROOT, "decoder", "face", "data", "head")


def test_build_tool_reproduces_the_packaged_head(tmp_path):
    r = subprocess.run([sys.executable, os.path.join(ROOT, "tools", "build_generic_head.py"), "--no-ao",
                        "--out-dir", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "lips closed" in r.stdout and "eyes raised" in r.stdout
    new = np.load(tmp_path / "generic_head.npz")
    old = np.load(os.path.join(DATA, "generic_head.npz"))
    assert set(new.files) == set(old.files)
    for key in old.files:
        if key == "ao":
            assert np.all(new[key] == 1.0)        # skipped in this run
            continue
        if old[key].dtype.kind in "fc":
            assert np.allclose(new[key], old[key], atol=1e-5), key
        else:
            assert np.array_equal(new[key], old[key]), key
    a = json.loads((tmp_path / "feature_points.json").read_text())["points"]
    b = json.loads(open(os.path.join(DATA, "feature_points.json")).read())["points"]
    assert a.keys() == b.keys()
    for k in a:
        assert a[k]["vertices"] == b[k]["vertices"], k
        assert np.allclose(a[k]["position"], b[k]["position"], atol=1e-5), k
