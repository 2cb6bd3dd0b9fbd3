"""``mpeg4face bench``: the project's speed measurements (medians over repeated runs).

Rows (later issues add theirs):

* model load: reading the generic head from the package data (uncached);
* first frame: creating an EGL context, the scene and the framebuffers, and rendering
  and reading back the first frame;
* shell to PNG: ``mpeg4face render --out neutral.png`` as a fresh process;
* normals: recomputing the vertex normals of a deformed head (numpy);
* steady frames/s: per frame, a new pose (positions changed), normals, upload, draw
  with multisampling, resolve and read-back of the pixels; once with the head moving
  and the lips sealed (the mouth interior is skipped), once with every part drawn.
"""
from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np


def _median_time(fn, repeat: int) -> tuple[float, list[float]]:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def _head_motion_poses(head, count: int) -> list[np.ndarray]:
    """Rigid nods and turns of the whole head about feature point 7.1 (up to 0.1 rad)."""
    pivot = head.feature_point_positions()["7.1"]
    poses = []
    for k in range(count):
        a = 0.1 * np.sin(2 * np.pi * k / count)
        b = 0.07 * np.cos(2 * np.pi * k / count)
        ca, sa, cb, sb = np.cos(a), np.sin(a), np.cos(b), np.sin(b)
        yaw = np.array([[ca, 0, sa], [0, 1, 0], [-sa, 0, ca]])
        pitch = np.array([[1, 0, 0], [0, cb, -sb], [0, sb, cb]])
        poses.append((head.positions - pivot) @ (yaw @ pitch).T + pivot)
    return poses


def _row(name: str, value: float, unit: str, target: str = "", samples: list[float] | None = None) -> dict:
    return {"metric": name, "median": value, "unit": unit, "target": target,
            "runs": len(samples) if samples else 1}


def run_benchmarks(size=(512, 512), repeat: int = 5, frames: int = 120) -> list[dict]:
    from .decoder.head import load_generic_head
    from .render.offscreen import OffscreenRenderer

    rows = []
    med, s = _median_time(load_generic_head.__wrapped__, repeat)
    rows.append(_row("model load (generic head)", med * 1e3, "ms", "", s))

    def first_frame():
        r = OffscreenRenderer(size, samples=4)
        r.render()
        r.release()
        r.ctx.release()

    med, s = _median_time(first_frame, repeat)
    rows.append(_row(f"first frame {size[0]}x{size[1]} (context + scene + frame)", med * 1e3, "ms", "", s))

    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "neutral.png")
        cmd = [sys.executable, "-m", "mpeg4face", "render", "--out", out]

        def shell():
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)

        med, s = _median_time(shell, repeat)
    rows.append(_row("shell to neutral.png (512x512, fresh process)", med, "s", "<= 1.5 s", s))

    head = load_generic_head()
    poses = _head_motion_poses(head, 8)
    normals = head.normals
    med, s = _median_time(lambda: [normals(p) for p in poses], repeat)
    rows.append(_row("vertex normals per pose (9.5k vertices)", med / len(poses) * 1e3, "ms", "", s))

    r = OffscreenRenderer(size, samples=4)
    r.render()
    cam = r.camera("front")

    def steady(pose_list):
        rates = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            for k in range(frames):
                r.render(positions=pose_list[k % len(pose_list)], camera=cam)
            rates.append(frames / (time.perf_counter() - t0))
        return rates

    rates = steady(poses)
    rows.append(_row(f"steady headless frames/s {size[0]}x{size[1]} 4x MSAA, head moving, lips sealed "
                     "(pose+draw+read)", statistics.median(rates), "frames/s", ">= 60", rates))
    rng = np.random.default_rng(1)
    rough = [p + rng.normal(0.0, 0.002, p.shape) for p in poses]
    rates = steady(rough)
    rows.append(_row(f"steady headless frames/s {size[0]}x{size[1]} 4x MSAA, every part drawn "
                     "(lips apart; pose+draw+read)", statistics.median(rates), "frames/s", "", rates))
    rates = []
    r.scene.set_positions(poses[0])
    for _ in range(repeat):
        t0 = time.perf_counter()
        for k in range(frames):
            r._fbo_ms.use()
            r.scene.draw(cam, r.size)
        r.ctx.finish()
        rates.append(frames / (time.perf_counter() - t0))
    rows.append(_row(f"draw only frames/s {size[0]}x{size[1]} 4x MSAA (no pose, no read-back)",
                     statistics.median(rates), "frames/s", "", rates))
    renderer = r.ctx.info.get("GL_RENDERER", "?")
    rows.append({"metric": "OpenGL renderer", "median": renderer, "unit": "", "target": "", "runs": 0})
    r.release()
    return rows


def format_table(rows: list[dict]) -> str:
    lines = ["| metric | median | unit | target | runs |", "|---|---:|---|---|---:|"]
    for row in rows:
        v = row["median"]
        text = f"{v:.3g}" if isinstance(v, float) and v < 10 else (f"{v:.1f}" if isinstance(v, float) else str(v))
        lines.append(f"| {row['metric']} | {text} | {row['unit']} | {row['target']} | {row['runs']} |")
    return "\n".join(lines)
