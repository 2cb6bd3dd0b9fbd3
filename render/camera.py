"""Cameras that frame a head: view presets, orbiting, projection of points to pixels.

Matrices are numpy ``(4, 4)`` arrays in the column-vector convention
(``clip = proj @ view @ [x, y, z, 1]``); :meth:`Camera.gl_bytes` gives what GLSL
``mat4`` uniforms expect.  Angles are radians unless a name says degrees.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import numpy as np
from pyrr import matrix44

from ..decoder.errors import InputError

#: View presets: yaw of the camera around the head (radians, +x = the face's left).
VIEWS = {
    "front": 0.0,
    "left": math.pi / 2,            # camera on the face's own left: the left profile
    "right": -math.pi / 2,          # camera on the face's own right
    "three-quarter": math.radians(35.0),  # between front and left
}


@dataclass(frozen=True)
class Camera:
    target: tuple[float, float, float]   # model units
    distance: float                      # model units
    yaw: float = 0.0                     # radians, about +y; 0 looks at the face from +z
    pitch: float = 0.0                   # radians, + = camera above the target
    fov_y_deg: float = 20.0

    @property
    def position(self) -> np.ndarray:
        cp = math.cos(self.pitch)
        d = np.array([math.sin(self.yaw) * cp, math.sin(self.pitch), math.cos(self.yaw) * cp])
        return np.asarray(self.target) + self.distance * d

    def view_matrix(self) -> np.ndarray:
        t = np.asarray(self.target, float)
        return _look_at(float(t[0]), float(t[1]), float(t[2]), float(self.distance), float(self.yaw),
                        float(self.pitch)).copy()

    def projection_matrix(self, aspect: float) -> np.ndarray:
        near = max(self.distance * 0.05, 1e-3)
        far = self.distance * 4.0
        m = matrix44.create_perspective_projection(self.fov_y_deg, aspect, near, far)
        return np.asarray(m, dtype=np.float64).T

    def orbit(self, d_yaw: float, d_pitch: float) -> "Camera":
        pitch = max(-1.45, min(1.45, self.pitch + d_pitch))
        return replace(self, yaw=self.yaw + d_yaw, pitch=pitch)

    def zoom(self, factor: float) -> "Camera":
        return replace(self, distance=max(0.2, self.distance * factor))

    def project(self, points: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        """Pixel coordinates ``(x, y, depth)`` of model-space points; y grows downwards,
        depth is the window depth in [0, 1]."""
        w, h = size
        p = np.c_[np.asarray(points, float), np.ones(len(points))]
        clip = (self.projection_matrix(w / h) @ self.view_matrix() @ p.T).T
        ndc = clip[:, :3] / clip[:, 3:4]
        return np.c_[(ndc[:, 0] + 1) * 0.5 * w, (1 - ndc[:, 1]) * 0.5 * h, (ndc[:, 2] + 1) * 0.5]


@functools.lru_cache(maxsize=256)
def _look_at(tx: float, ty: float, tz: float, distance: float, yaw: float, pitch: float) -> np.ndarray:
    """The view matrix of a camera (a render loop asks for the same one every frame)."""
    cam = Camera((tx, ty, tz), distance, yaw, pitch)
    m = matrix44.create_look_at(cam.position, np.array([tx, ty, tz]), np.array([0.0, 1.0, 0.0]))
    return np.asarray(m, dtype=np.float64).T


def gl_bytes(m: np.ndarray) -> bytes:
    """A column-vector matrix as the column-major bytes a GLSL ``mat4`` expects."""
    return np.ascontiguousarray(m.T, dtype="f4").tobytes()


def frame_head(positions: np.ndarray, view: str = "front", fov_y_deg: float = 20.0,
               margin: float = 1.08) -> Camera:
    """A camera that shows the whole head from a preset ``view`` (see :data:`VIEWS`)."""
    if view not in VIEWS:
        raise InputError(f"unknown view {view!r} (choose from {', '.join(VIEWS)})", "--view")
    lo, hi = positions.min(0), positions.max(0)
    centre = (lo + hi) / 2
    radius = float(np.linalg.norm(hi - lo)) / 2
    # fit the bounding sphere vertically (and horizontally, the image is usually square)
    half = math.radians(fov_y_deg) / 2
    distance = radius * margin / math.sin(half) * 0.78
    return Camera(target=tuple(float(c) for c in centre), distance=distance, yaw=VIEWS[view], fov_y_deg=fov_y_deg)
