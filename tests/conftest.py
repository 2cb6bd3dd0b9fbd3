"""Shared fixtures.  GL fixtures render for real through EGL (Mesa llvmpipe on CI) and
check that OpenGL recorded no error after each test that used them."""
from __future__ import annotations

import os
import subprocess
import sys

import mpeg4face.cli  # noqa: F401,E402  (first: it sets one BLAS thread before numpy loads)
import numpy as np  # noqa: E402
import pytest  # noqa: E402

DATA = os.path.join(os.path.dirname(__file__), "data")


@pytest.fixture(scope="session")
def head():
    from mpeg4face.decoder.face.head import load_generic_head

    return load_generic_head()


@pytest.fixture(scope="session")
def fp(head):
    return head.feature_point_positions()


@pytest.fixture(scope="session")
def gl_context():
    from mpeg4face.render.context import create_headless_context

    ctx = create_headless_context()
    yield ctx
    ctx.release()


@pytest.fixture()
def ctx(gl_context):
    """The session's EGL context; fails the test if OpenGL recorded an error."""
    gl_context.error  # reset any stale flag
    yield gl_context
    err = gl_context.error
    assert err == "GL_NO_ERROR", f"OpenGL error after the test: {err}"


@pytest.fixture(scope="session")
def _renderer_256(gl_context):
    from mpeg4face.render.offscreen import OffscreenRenderer

    return OffscreenRenderer((256, 256), samples=4, ctx=gl_context)


@pytest.fixture()
def renderer(ctx, _renderer_256):
    """A 256x256, 4x MSAA offscreen renderer of the generic head (neutral pose)."""
    _renderer_256.scene.set_positions(_renderer_256.head.positions)
    return _renderer_256


def run_cli(*args, timeout=120):
    """Run ``python -m mpeg4face ARGS`` as a user would; returns CompletedProcess."""
    return subprocess.run([sys.executable, "-m", "mpeg4face", *args], capture_output=True, text=True,
                          timeout=timeout)


def load_png(path):
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


@pytest.fixture(scope="session")
def xvfb():
    """A private X server (Xvfb) for window tests; yields the DISPLAY string."""
    import shutil

    exe = shutil.which("Xvfb")
    assert exe, "Xvfb is needed for the window tests (scripts/setup.sh installs it)"
    r, w = os.pipe()
    proc = subprocess.Popen([exe, "-displayfd", str(w), "-screen", "0", "1280x1024x24", "-nolisten", "tcp"],
                            pass_fds=(w,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(w)
    with os.fdopen(r) as fh:
        number = fh.readline().strip()
    assert number, "Xvfb did not start"
    yield f":{number}"
    proc.terminate()
    proc.wait(timeout=10)


def run_cli_env(*args, env=None, timeout=120):
    e = dict(os.environ)
    e.update(env or {})
    return subprocess.run([sys.executable, "-m", "mpeg4face", *args], capture_output=True, text=True,
                          timeout=timeout, env=e)


@pytest.fixture(scope="session", autouse=True)
def _private_cache(tmp_path_factory):
    """Tests use their own Sibson-weight cache (computed once per test session)."""
    os.environ["MPEG4FACE_CACHE"] = str(tmp_path_factory.mktemp("cache"))
    yield


@pytest.fixture(scope="session")
def identities():
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tools"))
    import identities as ids

    return ids
