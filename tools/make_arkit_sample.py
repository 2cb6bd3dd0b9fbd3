#!/usr/bin/env python3
"""Write ``samples/arkit_sample.csv``: a synthetic three-second ARKit recording in Live
Link Face's CSV layout (header, timecodes HH:MM:SS:FF.fff at 60 fps, the 52 blendshapes
then the head and eye rotations in radians): a blink, a smile rising on the left, the
jaw opening and closing, the head turning to the left and back.  Made for the project
(no one's capture).  Run from the repository root."""
from __future__ import annotations

import os

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def main() -> None:
    import sys

    sys.path.insert(0, os.path.dirname(ROOT))
    from mpeg4face.decoder.face.tables import ARKIT_NAMES

    fps, n = 60, 180
    t = np.arange(n) / fps
    shapes = np.zeros((n, 52))
    col = {name: k for k, name in enumerate(ARKIT_NAMES)}
    blink = np.clip(1 - np.abs(t - 0.5) / 0.08, 0, 1)
    shapes[:, col["eyeBlinkLeft"]] = shapes[:, col["eyeBlinkRight"]] = blink
    shapes[:, col["mouthSmileLeft"]] = np.clip((t - 1.0) / 0.5, 0, 1) * 0.8
    shapes[:, col["jawOpen"]] = 0.5 * np.clip(np.sin(np.pi * (t - 1.6) / 1.0), 0, None) * (t > 1.6)
    yaw = 0.35 * np.sin(np.pi * t / 3.0)
    head = ["HeadYaw", "HeadPitch", "HeadRoll", "LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll", "RightEyeYaw",
            "RightEyePitch", "RightEyeRoll"]
    rot = np.zeros((n, 9))
    rot[:, 0] = yaw
    rot[:, 3] = rot[:, 6] = -0.5 * yaw                       # the eyes keep looking at the camera
    lines = [",".join(["Timecode", "BlendShapeCount", *[c[:1].upper() + c[1:] for c in ARKIT_NAMES], *head])]
    for i in range(n):
        s, f = divmod(i, fps)                                   # starts at 10:20:30:00
        tc = f"10:20:{30 + s:02d}:{f:02d}.000"
        lines.append(",".join([tc, "61", *(f"{v:.4f}" for v in shapes[i]), *(f"{v:.5f}" for v in rot[i])]))
    with open(os.path.join(ROOT, "samples", "arkit_sample.csv"), "w") as fh:
        fh.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
