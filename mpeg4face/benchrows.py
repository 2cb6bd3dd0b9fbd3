"""One benchmark result row, the format every benchmark module returns."""
from __future__ import annotations

import statistics
import subprocess
import sys
import time

import numpy as np


def row(name: str, value: float, unit: str, target: str = "", samples: list[float] | None = None) -> dict:
    """``{"metric", "median", "unit", "target", "runs"}``: ``value`` is the median of
    ``samples`` (or the one measurement)."""
    return {"metric": name, "median": value, "unit": unit, "target": target,
            "runs": len(samples) if samples else 1}


def median_time(fn, repeat: int) -> tuple[float, list[float]]:
    """``fn()`` run ``repeat`` times: the median and every time (seconds)."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def synthetic_fap_stream(frames: int, seed: int = 5) -> list[np.ndarray]:
    """``frames`` FAP vectors with all 66 low-level FAPs moving smoothly within moderate
    ranges (the lips apart, the eyes and head turning): a busy talking face."""
    from .decoder.face import tables

    rng = np.random.default_rng(seed)
    t = np.arange(frames) / 25.0
    out = np.zeros((frames, 68))
    for f in tables.faps()[2:]:
        amp = 20000.0 if f.is_rotation else 200.0
        if f.number in (48, 49, 50):
            amp = 8000.0
        phase, freq = rng.uniform(0, 2 * np.pi), rng.uniform(0.3, 2.0)
        wave = np.sin(2 * np.pi * freq * t + phase)
        out[:, f.number - 1] = amp * (np.abs(wave) if f.unidirectional else wave)
    out[:, 4] = -250 - 150 * np.abs(np.sin(2 * np.pi * 1.3 * t))     # lower lip down: lips apart
    return list(out)


def serve_process(*extra) -> tuple[subprocess.Popen, str]:
    """A ``mpeg4face serve`` process on a free loopback port (``extra``: its options)
    and its URL."""
    proc = subprocess.Popen([sys.executable, "-m", "mpeg4face", "serve", "--listen", "127.0.0.1:0", "--exit-after",
                             "900", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    url = proc.stdout.readline().strip()
    if not url.startswith("ws://"):
        proc.kill()
        raise RuntimeError(proc.stderr.read())
    return proc, url


def stop_process(proc) -> None:
    """Terminate ``proc`` (killed after 10 s)."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
