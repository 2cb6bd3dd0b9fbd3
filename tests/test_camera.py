"""The camera's view matrix: kept for a camera asked again, never shared mutable."""
import math

import numpy as np
from pyrr import matrix44


def test_the_view_matrix_is_the_look_at_matrix_and_safe_to_change():
    from mpeg4face.render.camera import Camera

    cam = Camera((0.1, 7.2, 0.4), 3.5, yaw=math.radians(35.0), pitch=0.2)
    want = np.asarray(matrix44.create_look_at(cam.position, np.array([0.1, 7.2, 0.4]), np.array([0.0, 1.0, 0.0])),
                      float).T
    got = cam.view_matrix()
    assert np.allclose(got, want, atol=1e-12)
    # an eye at the view's origin, looking down -z at the target
    assert np.allclose(got @ np.r_[cam.position, 1.0], [0, 0, 0, 1], atol=1e-9)
    got[:] = 0.0                                          # a caller's change stays its own
    assert np.allclose(cam.view_matrix(), want, atol=1e-12)
    other = Camera(np.array([0.1, 7.2, 0.4]), 3.5, yaw=0.0)   # a target given as an array
    assert not np.allclose(other.view_matrix(), want)
