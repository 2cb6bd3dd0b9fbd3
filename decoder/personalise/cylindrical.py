"""Cylindrical projection of a head (Escher, Pandzic & Magnenat-Thalmann, section 3.1).

The head is unrolled onto a vertical cylinder (axis along +y) through the centre of its
bounding box: a point maps to ``(u, v) = (radius * angle, y)`` in model units, the angle
(radians) being 0 straight ahead (+z), positive towards the face's own left (+x) and
+-pi behind the head.  Missing-point interpolation triangulates feature points in this
plane; the texture and calibration modes project every vertex with it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Cylinder", "head_cylinder", "cylindrical_projection"]


@dataclass(frozen=True)
class Cylinder:
    """A vertical projection cylinder: axis through ``(x, z) = axis_xz``, ``radius`` in
    model units (the unrolled ``u`` is arc length on it)."""

    axis_xz: tuple[float, float]
    radius: float

    def project(self, points: np.ndarray) -> np.ndarray:
        """``(N, 3)`` model-unit points -> ``(N, 2)`` ``(u, v)`` on the unrolled cylinder."""
        return cylindrical_projection(points, self.axis_xz, self.radius)

    def angle(self, points: np.ndarray) -> np.ndarray:
        """Azimuth of each point in radians, 0 in front (+z), in (-pi, pi]."""
        p = np.asarray(points, float)
        return np.arctan2(p[:, 0] - self.axis_xz[0], p[:, 2] - self.axis_xz[1])


def head_cylinder(positions: np.ndarray) -> Cylinder:
    """The cylinder of a head: axis through its bounding-box centre (in x and z), radius
    the median horizontal distance of its vertices from that axis."""
    p = np.asarray(positions, float)
    lo, hi = p.min(0), p.max(0)
    axis = (float(lo[0] + hi[0]) / 2, float(lo[2] + hi[2]) / 2)
    radius = float(np.median(np.hypot(p[:, 0] - axis[0], p[:, 2] - axis[1])))
    return Cylinder(axis, max(radius, 1e-12))


def cylindrical_projection(points: np.ndarray, axis_xz: tuple[float, float], radius: float) -> np.ndarray:
    """``(radius * angle, y)`` on a vertical cylinder whose axis passes through
    ``axis_xz``; the angle is 0 in front (+z) and +-pi behind."""
    p = np.asarray(points, float)
    ang = np.arctan2(p[:, 0] - axis_xz[0], p[:, 2] - axis_xz[1])
    return np.c_[radius * ang, p[:, 1]]
