"""A headless Chromium driven over the DevTools protocol: open a page, run JavaScript in
it, take a screenshot.  For the browser viewer's tests and benchmark row (no Selenium or
Playwright: Debian's ``chromium`` and a WebSocket are all it needs).

    with HeadlessBrowser((512, 512)) as b:
        b.open("http://127.0.0.1:8765/room")
        b.wait_for("window.mpeg4face && window.mpeg4face.faces().length > 0")
        rgb = b.screenshot()                    # (512, 512, 3) uint8

WebGL runs on SwiftShader (software), as on a machine without a GPU.
"""
from __future__ import annotations

import io
import itertools
import json
import os
import shutil
import subprocess
import tempfile
import time
import urllib.request

import numpy as np

from .decoder.errors import InputError

__all__ = ["HeadlessBrowser", "find_chromium"]

#: seconds Chromium may take to start and open its DevTools port
START_TIMEOUT = 30.0


def find_chromium() -> str | None:
    """The Chromium (or Chrome) executable: ``$MPEG4FACE_CHROMIUM``, else the first on PATH."""
    env = os.environ.get("MPEG4FACE_CHROMIUM")
    if env:
        return env if shutil.which(env) else None
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        found = shutil.which(name)
        if found:
            return found
    return None


class HeadlessBrowser:
    """One headless Chromium with one page (``size``: its viewport, CSS pixels at scale 1)."""

    def __init__(self, size: tuple[int, int] = (512, 512), executable: str | None = None):
        self.size = (int(size[0]), int(size[1]))
        self.executable = executable or find_chromium()
        if self.executable is None:
            raise InputError("no Chromium found (apt install chromium, or set MPEG4FACE_CHROMIUM)", "the browser")
        self._ids = itertools.count(1)
        self._proc = None
        self._ws = None
        self._dir = None
        self.console: list[str] = []

    def __enter__(self) -> HeadlessBrowser:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self) -> None:
        from websockets.sync.client import connect

        self._dir = tempfile.mkdtemp(prefix="mpeg4face-chromium-")
        w, h = self.size
        self._proc = subprocess.Popen(
            [self.executable, "--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
             "--ignore-gpu-blocklist", "--remote-debugging-port=0", "--remote-allow-origins=*",
             f"--user-data-dir={self._dir}", f"--window-size={w},{h}", "--force-device-scale-factor=1",
             "--no-first-run", "--no-default-browser-check", "--disable-extensions", "--mute-audio",
             "--disable-background-timer-throttling", "--disable-renderer-backgrounding", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        port_file = os.path.join(self._dir, "DevToolsActivePort")
        end = time.monotonic() + START_TIMEOUT
        while not _read(port_file).strip():
            if self._proc.poll() is not None or time.monotonic() > end:
                self.close()
                raise InputError("Chromium did not start", self.executable)
            time.sleep(0.05)
        port = int(_read(port_file).split()[0])
        targets = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10).read())
        page = next(t for t in targets if t.get("type") == "page")
        self._ws = connect(page["webSocketDebuggerUrl"], max_size=None, open_timeout=10, proxy=None).__enter__()
        self.call("Runtime.enable")
        self.call("Page.enable")
        self.call("Emulation.setDeviceMetricsOverride", width=w, height=h, deviceScaleFactor=1, mobile=False)

    def close(self) -> None:
        if self._ws is not None:
            try:
                self._ws.close()
            except Exception:                          # noqa: BLE001
                pass
            self._ws = None
        if self._proc is not None:
            self._proc.terminate()
            try:
                self._proc.wait(10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
            self._proc = None
        if self._dir is not None:
            shutil.rmtree(self._dir, ignore_errors=True)
            self._dir = None

    def call(self, method: str, timeout: float = 60.0, **params):
        """One DevTools command's result (events that arrive meanwhile are noted)."""
        k = next(self._ids)
        self._ws.send(json.dumps({"id": k, "method": method, "params": params}))
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"{method}: no answer within {timeout:g} s")
            msg = json.loads(self._ws.recv(timeout=left))
            if msg.get("id") == k:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error'].get('message')}")
                return msg.get("result", {})
            if msg.get("method") == "Runtime.consoleAPICalled":
                args = msg["params"].get("args", [])
                self.console.append(" ".join(str(a.get("value", a.get("description", ""))) for a in args))
            elif msg.get("method") == "Runtime.exceptionThrown":
                d = msg["params"]["exceptionDetails"]
                self.console.append("exception: " + str(d.get("exception", {}).get("description", d.get("text"))))

    def open(self, url: str) -> None:
        self.call("Page.navigate", url=url)

    def evaluate(self, expression: str, timeout: float = 60.0):
        """The value of a JavaScript expression (promises awaited; returned by value)."""
        r = self.call("Runtime.evaluate", timeout=timeout, expression=expression, awaitPromise=True,
                      returnByValue=True)
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expression[:80]}: {r['exceptionDetails'].get('text')} "
                               f"{r['exceptionDetails'].get('exception', {}).get('description', '')}")
        return r.get("result", {}).get("value")

    def wait_for(self, expression: str, timeout: float = 60.0, every: float = 0.1):
        """Poll a JavaScript expression until it is truthy; returns its value."""
        end = time.monotonic() + timeout
        while True:
            try:
                value = self.evaluate(expression)
            except RuntimeError:
                value = None
            if value:
                return value
            if time.monotonic() > end:
                raise TimeoutError(f"{expression[:120]} was not true within {timeout:g} s; console: "
                                   + " | ".join(self.console[-5:]))
            time.sleep(every)

    def screenshot(self) -> np.ndarray:
        """The page as an ``(H, W, 3)`` uint8 array."""
        import base64

        from PIL import Image

        data = self.call("Page.captureScreenshot", format="png")["data"]
        return np.asarray(Image.open(io.BytesIO(base64.b64decode(data))).convert("RGB"))


def _read(path: str) -> str:
    try:
        with open(path) as fh:
            return fh.read()
    except OSError:
        return ""
