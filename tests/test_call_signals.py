"""`serve --nats` stops cleanly: SIGTERM or SIGINT ends it within 2 s with status 0 in
every state of its bus (up, frozen, killed, reconnecting, never reached), and a lost bus is
logged once per reconnection attempt with a back-off, never as a traceback."""
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from callkit import SAMPLES, free_port
from test_call_nats import NatsServer

#: what "exits within 2 s" allows
STOP_WITHIN = 2.0


class ServeProcess:
    """`mpeg4face serve` as a subprocess, its stderr lines read (with their time) as
    they come."""

    def __init__(self, nats_url, *extra, wait_url=True):
        # --no-viewer: the browser viewer's warm-up (a glTF export in a worker thread,
        # net/watch.py) holds the exit until it is done, seconds on a loaded machine;
        # these tests are about the bus
        self.proc = subprocess.Popen([sys.executable, "-m", "mpeg4face", "serve", "--listen", "127.0.0.1:0",
                                      "--nats", nats_url, "--no-viewer", *extra], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        self.lines: list[tuple[float, str]] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self.url = None
        if wait_url:
            line = self.proc.stdout.readline().strip()
            assert line.startswith("ws://"), self.text()
            self.url = line

    def _read(self):
        for line in self.proc.stderr:
            self.lines.append((time.monotonic(), line.rstrip("\n")))

    def text(self) -> str:
        return "\n".join(line for _, line in self.lines)

    def wait_for_line(self, words: str, timeout: float = 15.0) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if any(words in line for _, line in self.lines):
                return
            assert self.proc.poll() is None, self.text()
            time.sleep(0.02)
        raise AssertionError(f"no line with {words!r} within {timeout} s:\n{self.text()}")

    def stop_with(self, sig) -> float:
        """Send ``sig``; the seconds until the process had exited (asserted within
        STOP_WITHIN) and its status 0."""
        t0 = time.monotonic()
        self.proc.send_signal(sig)
        try:
            rc = self.proc.wait(STOP_WITHIN + 3)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise AssertionError(f"still running {STOP_WITHIN + 3} s after {sig!r}:\n{self.text()}") from None
        took = time.monotonic() - t0
        self._reader.join(2)
        assert took < STOP_WITHIN, (took, self.text())
        assert rc == 0, (rc, self.text())
        assert "Traceback" not in self.text(), self.text()
        return took

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def _sender(url, name="alice"):
    """A `send --loop` process: traffic for serve to publish while its bus is away."""
    return subprocess.Popen([sys.executable, "-m", "mpeg4face", "send", f"{url}/r/{name}", "--fdp",
                             os.path.join(SAMPLES, "person.wrl"), "--fap", os.path.join(SAMPLES, "speech.fap"),
                             "--loop", "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _stop(proc):
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _lines_between(serve, t0, t1):
    return [line for t, line in serve.lines if t0 <= t <= t1]


def test_sigterm_with_the_bus_up(tmp_path):
    nats = NatsServer(tmp_path)
    serve = ServeProcess(nats.url)
    tx = _sender(serve.url)
    try:
        time.sleep(2.0)                       # a call in progress
        serve.stop_with(signal.SIGTERM)
    finally:
        _stop(tx)
        serve.kill()
        nats.kill()


def test_sigterm_with_the_bus_frozen(tmp_path):
    """NATS stopped answering (SIGSTOP) but its connection still open: closing does not
    wait for it."""
    nats = NatsServer(tmp_path)
    serve = ServeProcess(nats.url)
    tx = _sender(serve.url)
    try:
        time.sleep(2.0)
        os.kill(nats.proc.pid, signal.SIGSTOP)
        time.sleep(1.5)                       # planes published meanwhile wait in the buffers
        serve.stop_with(signal.SIGTERM)
    finally:
        _stop(tx)
        if nats.proc.poll() is None:
            os.kill(nats.proc.pid, signal.SIGCONT)
        serve.kill()
        nats.kill()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_killed_bus_is_logged_with_a_back_off_and_a_signal_still_stops(tmp_path, sig):
    nats = NatsServer(tmp_path)
    serve = ServeProcess(nats.url)
    tx = _sender(serve.url)
    try:
        time.sleep(1.5)
        killed = time.monotonic()
        nats.kill()
        serve.wait_for_line("connection lost")
        outage = 6.0 if sig == signal.SIGTERM else 3.0      # SIGINT: while the attempts are still close
        time.sleep(outage)
        end = time.monotonic()
        serve.stop_with(sig)
        during = _lines_between(serve, killed, end)
        # one "connection lost" line, then one per attempt: 0.2, 0.4, 0.8, 1.6, 3.2, 5 s apart
        attempts = [line for line in during if "reconnection attempt" in line]
        assert 2 <= len(attempts) <= 7, during
        assert len(during) <= 3 + len(attempts), during
        assert len(during) / (end - killed) <= 3.0, during
        assert not any("Traceback" in line or line.startswith("  File") for line in during), during
    finally:
        _stop(tx)
        serve.kill()
        nats.kill()


def test_sigint_after_the_bus_came_back(tmp_path):
    """The bus comes back on its port, but as an empty server: serve reconnects (the
    attempts' lines stop) and writes its kept state again; a signal stops it at once."""
    nats = NatsServer(tmp_path)
    port = nats.port
    serve = ServeProcess(nats.url)
    tx = _sender(serve.url)
    try:
        time.sleep(1.5)
        nats.kill()
        serve.wait_for_line("reconnection attempt 2")
        nats = NatsServer(tmp_path, port=port)
        serve.wait_for_line("reconnected after", timeout=10)
        time.sleep(0.5)
        serve.stop_with(signal.SIGINT)
    finally:
        _stop(tx)
        serve.kill()
        nats.kill()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_while_the_first_connection_is_still_tried(tmp_path, sig):
    nowhere = f"nats://127.0.0.1:{free_port()}"
    serve = ServeProcess(nowhere, wait_url=False)
    try:
        serve.wait_for_line("not reachable")
        serve.wait_for_line("attempt 3")          # 0.2 then 0.4 s: backing off
        serve.stop_with(sig)
        tries = [line for _, line in serve.lines if "not reachable" in line]
        assert len(tries) <= 6, serve.text()
        assert "stopped before NATS answered" in serve.text()
    finally:
        serve.kill()
