import math

import numpy as np
import pytest
from mpeg4face.decoder.personalise.cylindrical import Cylinder, head_cylinder


def test_projection_unrolls_angles_and_keeps_height():
    cyl = Cylinder((1.0, 2.0), 0.5)
    pts = np.array([[1.0, 3.0, 3.0],       # straight ahead
                    [2.0, -1.0, 2.0],      # the face's own left: +90 degrees
                    [0.0, 0.0, 2.0],       # right: -90 degrees
                    [1.0, 7.0, 1.0]])      # behind
    uv = cyl.project(pts)
    assert uv[:, 1] == pytest.approx(pts[:, 1])
    assert uv[:, 0] == pytest.approx([0.0, 0.5 * math.pi / 2, -0.5 * math.pi / 2, 0.5 * math.pi])
    assert cyl.angle(pts)[:3] == pytest.approx([0.0, math.pi / 2, -math.pi / 2])


def test_head_cylinder_is_centred_on_the_head(head):
    cyl = head_cylinder(head.positions)
    lo, hi = head.positions.min(0), head.positions.max(0)
    assert cyl.axis_xz == pytest.approx(((lo[0] + hi[0]) / 2, (lo[2] + hi[2]) / 2))
    assert 0.2 * (hi[0] - lo[0]) < cyl.radius < hi[0] - lo[0]
    # the face is in front: the nose tip projects near u = 0, the ears to either side
    fp = head.feature_point_positions()
    uv = cyl.project(np.array([fp["9.3"], fp["10.9"], fp["10.10"]]))
    assert abs(uv[0, 0]) < 0.05 * cyl.radius
    assert uv[1, 0] > 0.8 * cyl.radius and uv[2, 0] < -0.8 * cyl.radius
