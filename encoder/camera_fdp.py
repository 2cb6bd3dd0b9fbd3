"""The sender's FDP from a camera: feature points, a photo texture and a calibration mesh.

From the neutral frames that :mod:`.tracking` measured:

* **feature points**: the neutral face's tracked points (``data/mediapipe_feature_points.csv``),
  each moved by its landmark's offset to the MPEG-4 point (``data/mediapipe_offsets.csv``,
  measured on the generic head); the points the camera cannot see are left out, and the
  decoder interpolates them,
  in millimetres: monocular landmarks have no absolute scale, so the eye separation
  (pupil to pupil) is taken to be ``EYE_SEPARATION_MM``, the mean adult interpupillary
  distance;
* **texture**: the sharpest neutral frame (variance of the Laplacian over the face), with
  every seen feature point's texture coordinate (u right, v up, in [0, 1]);
* **calibration mesh**: the 468-point tracked face surface averaged over the neutral
  frames (the neutral face's own frame and scale), triangulated as MediaPipe's
  canonical mesh.  It is untextured: the photo reaches the head through the texture
  coordinates, which also cover the parts the face-only mesh lacks.

Together: feature points + texture + calibration mesh, the seed's fullest mode, read by
the existing personalisation.  :func:`write_camera_fdp` writes it as an FDP JSON with the
photo (PNG) and the mesh (OBJ) beside it.
"""
from __future__ import annotations

import json
import os

import numpy as np

from ..decoder.atomic import atomic_output
from ..decoder.errors import InputError
from ..decoder.face import tables
from ..decoder.fdp.definition import FaceDefinition
from ..decoder.fdp.surface import Surface
from .tracking import (
    SURFACE_LANDMARKS,
    Neutral,
    camera_points,
    canonical_triangles,
    head_pose,
)

__all__ = ["EYE_SEPARATION_MM", "camera_fdp", "write_camera_fdp"]

#: the assumed pupil-to-pupil distance: the mean adult interpupillary distance
#: (about 63 mm; Dodgson 2004 measured a mean of 63.4 mm over 3976 adults)
EYE_SEPARATION_MM = 63.0


def camera_fdp(neutral: Neutral, photo: np.ndarray, photo_landmarks: np.ndarray, size: tuple[int, int],
               source: str = "the camera") -> FaceDefinition:
    """The FDP (complete, in memory: photo pixels and calibration surface included)."""
    if photo is None or photo_landmarks is None:
        raise InputError("no neutral frame with a face to take the texture from", source)
    scale = EYE_SEPARATION_MM / neutral.fapu.ES0
    labels = list(neutral.fdp_points)
    points = {k: np.asarray(neutral.fdp_points[k], float) * scale for k in labels}
    # each point's texture coordinate: where it lies in the photo (its landmark, moved by
    # the same offset, under the photo frame's head pose)
    w, h = size
    pose = head_pose(neutral, camera_points(photo_landmarks, size))
    xy = pose.apply(np.array([neutral.fdp_points[k] for k in labels]))
    uv = np.clip(np.c_[xy[:, 0] / w, 1.0 + xy[:, 1] / h], 0.0, 1.0)
    coords = dict(zip(labels, uv))
    surface = Surface(np.asarray(neutral.reference[:SURFACE_LANDMARKS], float) * scale, canonical_triangles().copy(),
                      source=f"{source} (tracked face surface)")
    fdp = FaceDefinition(points, source, texture_coords=coords, texture_image="photo.png")
    fdp.texture = np.ascontiguousarray(photo[..., :3], np.uint8)
    fdp.calibration = surface
    return fdp


def _obj_text(surface: Surface) -> str:
    lines = ["# the tracked neutral face (MediaPipe FaceMesh topology), millimetres; mpeg4face track"]
    lines += [f"v {x:.4f} {y:.4f} {z:.4f}" for x, y, z in surface.positions]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in surface.triangles]
    return "\n".join(lines) + "\n"


def write_camera_fdp(fdp: FaceDefinition, path: str, about: str = "") -> list[str]:
    """Write ``fdp`` as ``path`` (JSON) with ``<stem>_photo.png`` and
    ``<stem>_calibration.obj`` beside it; returns the three paths.  Each is written
    atomically (the JSON last, so that it never names a file that is not there)."""
    from PIL import Image

    stem = os.path.splitext(os.path.basename(path))[0]
    folder = os.path.dirname(os.path.abspath(path))
    photo_name, mesh_name = f"{stem}_photo.png", f"{stem}_calibration.obj"
    order = tables.feature_point_labels()
    doc = {
        "about": about or f"made by mpeg4face track from {fdp.source}: feature points in mm (the eye "
                          f"separation taken as {EYE_SEPARATION_MM:g} mm), photo texture, tracked face surface",
        "feature_points": {k: [round(float(c), 4) for c in fdp.points[k]] for k in sorted(fdp.points, key=order.index)},
        "texture": {"image": photo_name,
                    "coords": {k: [round(float(c), 6) for c in fdp.texture_coords[k]]
                               for k in sorted(fdp.texture_coords, key=order.index)}},
        "calibration_mesh": mesh_name,
    }
    photo_path, mesh_path = os.path.join(folder, photo_name), os.path.join(folder, mesh_name)
    with atomic_output(photo_path, "wb") as fh:
        Image.fromarray(fdp.texture).save(fh, format="PNG", compress_level=6)
    with atomic_output(mesh_path, "w") as fh:
        fh.write(_obj_text(fdp.calibration))
    with atomic_output(path, "w") as fh:
        fh.write(json.dumps(doc, indent=1) + "\n")
    return [path, photo_path, mesh_path]
