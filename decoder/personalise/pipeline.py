"""Personalising the generic head from an FDP: :func:`personalise`, the stage's entry.

A :class:`~..fdp.definition.FaceDefinition` and the generic :class:`HeadModel` go in; a
personalised :class:`HeadModel` (same mesh, new positions, feature points and FAPUs,
perhaps a texture) comes out.  Following Escher, Pandzic & Magnenat-Thalmann, "Facial
deformations for MPEG-4":

1. **Align** (:mod:`.feature_points`). The sender's points are in arbitrary units, position and orientation: a
   similarity transform (scale, rotation, translation; least squares, no reflection)
   maps them onto the generic head's corresponding feature points.  Everything below
   happens in the generic head's frame; the personalised head is returned in it.
2. **The shape prior** (:mod:`.prior`, on by default): the ICT Face Model's identity
   modes are fitted to the given points together with the alignment; the head takes
   that shape, and the missing points come from it.  Without it (``prior=False``,
   ``--no-prior``), the seed's method:
   **missing points** (:mod:`.feature_points`, section 3.1.1): the generic feature points are projected on a
   vertical cylinder around the head; the projections of the given points are
   Delaunay-triangulated; a missing point takes the displacement of the triangle that
   encloses its projection, blended by barycentric weights:
   ``Xf = Xi + sum_k w_k (Xf_k - Xi_k)``.  A missing point outside every triangle (ears
   when no ear point is given, the back of the head) takes the displacement of the
   nearest point of the triangulation's boundary (the closest point of the nearest
   boundary edge, blended between its two ends), so it moves with its neighbourhood
   instead of being extrapolated.
3. **DFFD** (:mod:`.dffd`): the head's vertices move by the Sibson-interpolated
   feature-point displacements (with the prior: what is left between its shape and
   the given points).  The eyeballs, teeth and tongue move with the same field
   and stay rigid: each eyeball translates so that its pupil point lands on the target;
   teeth and tongue follow the similarity transform that best fits the field over them.
   Feature points that are not single vertices are then snapped exactly onto their
   targets by moving their anchor vertices by the (small) remaining residual
   (:mod:`.repair`).
4. The FAPUs are measured again on the new neutral face, and the FAP rig is carried
   over: its fields are unitless weights on the same mesh.
5. With a calibration mesh, the head is then fitted onto it (:mod:`.calibration`); with
   texture coordinates and an image, it is textured (:mod:`.texture_fit`), or a textured
   calibration mesh hands its texture over.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import InputError
from ..face import tables
from ..face.head import HeadModel
from ..fdp.definition import FaceDefinition
from .cylindrical import head_cylinder
from .dffd import DffdWeights, dffd_weights
from .degenerate import DegenerateFit
from .feature_points import Similarity, check_outlying_points, fit_similarity, interpolate_missing
from .prior import identity_prior
from .repair import (
    correct_residual_smoothly,
    keep_lids_off_the_eyes,
    read_only,
    retarget_feature_points,
    snap_feature_points,
    unfold,
)

__all__ = ["personalise", "Personalisation", "Calibration"]


@dataclass
class Personalisation:
    head: HeadModel
    transform: Similarity                   # sender's frame -> generic frame
    targets: np.ndarray                     # (84, 3) feature points of the new head (generic frame)
    interpolated: list[str]                 # labels that were missing from the FDP
    seconds: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)   # what the texture fit decided, for the user
    calibration: object = None              # Calibration, when the FDP had a calibration mesh
    prior: object = None                    # prior.PriorFit, when the shape prior was fitted


def personalise(head: HeadModel, fdp: FaceDefinition, weights: DffdWeights | None = None,
                prior: bool = True) -> Personalisation:
    """Turn ``head`` (the generic head) into the FDP's face; see the module docstring.
    ``prior``: fit the statistical shape prior first (:mod:`.prior`; heads of the
    generic topology, FDPs without a calibration mesh), else the seed's method alone
    (cylindrical interpolation of the missing points, then the DFFD).  Whatever the
    FDP, the result is a finite head or an :class:`InputError` naming the FDP (a fit
    that has too little to go on included: :class:`~.degenerate.DegenerateFit`)."""
    try:
        return _personalise(head, fdp, weights, prior)
    except DegenerateFit as exc:
        raise InputError(exc.message, fdp.source) from None


def _personalise(head: HeadModel, fdp: FaceDefinition, weights: DffdWeights | None, prior: bool) -> Personalisation:
    t0 = time.perf_counter()
    labels_all = tables.feature_point_labels()
    fps = head.feature_points
    generic = fps.positions(head.positions)
    labels, pts = fdp.array()
    index = [labels_all.index(k) for k in labels]
    if len(index) < 4:
        raise InputError(f"only {len(index)} usable feature points; at least 4 are needed", fdp.source)
    check_outlying_points(labels, pts, fdp.source)
    sim = fit_similarity(pts, generic[index], "the feature points")
    if not (np.isfinite(sim.scale) and sim.scale > 0):
        raise InputError("the feature points cannot be aligned to a face (degenerate)", fdp.source)
    # with a calibration mesh the scan gives the shape, and the fit to it starts from the
    # seed's deformation (a prior-shaped start puts ears on the wrong layer of the scan)
    shape_prior = identity_prior(head) if prior and not fdp.has_calibration_mesh() else None
    prior_fit = None
    base, base_fp = head.positions, generic
    if shape_prior is not None:
        # the prior's shape fitted with the alignment; missing points come from it
        prior_fit = shape_prior.fit(pts, index, generic)
        if np.isfinite(prior_fit.weights).all() and np.isfinite(prior_fit.transform.scale) \
                and prior_fit.transform.scale > 0:
            sim = prior_fit.transform
            base = head.positions + shape_prior.shape(prior_fit.weights)
            base_fp = fps.positions(base)
        else:
            prior_fit = None
    aligned = sim.apply(pts)
    if prior_fit is not None:
        targets = base_fp.copy()
        targets[index] = aligned
        missing = sorted(set(range(len(labels_all))) - set(index))
    else:
        cyl = head_cylinder(head.positions)
        targets, missing = interpolate_missing(generic, dict(zip(index, aligned)), cyl.axis_xz, cyl.radius)
    t1 = time.perf_counter()
    if weights is None:
        weights = dffd_weights(head.positions, generic)
    t2 = time.perf_counter()
    # the DFFD takes what is left (all of it without the prior): the given points exact
    delta = targets - base_fp
    pos = base + weights.displacement(delta)
    new_eye_centres = np.array(head.eye_centres, float)
    # rigid parts
    for k, (part, pupil) in enumerate((("eye_l", "3.5"), ("eye_r", "3.6"))):
        sl = head.part(part)
        i = labels_all.index(pupil)
        shift = targets[i] - generic[i]
        pos[sl] = head.positions[sl] + shift
        new_eye_centres[k] = head.eye_centres[k] + shift
    for part in ("teeth_upper", "teeth_lower", "tongue"):
        sl = head.part(part)
        s = fit_similarity(head.positions[sl], pos[sl], f"the deformed {part}")
        pos[sl] = s.apply(head.positions[sl])
    keep_lids_off_the_eyes(head, pos, new_eye_centres)
    correct_residual_smoothly(head, weights, pos, targets)
    snap_feature_points(fps, pos, targets)
    new_fps = fps
    unfold(head, pos, new_fps)
    new_fps = retarget_feature_points(new_fps, pos, targets, head)
    if not np.all(np.isfinite(pos)):
        raise InputError("the feature points deform the head into something that is not finite", fdp.source)
    new_irisd = abs(targets[labels_all.index("3.1"), 1] - targets[labels_all.index("3.3"), 1])
    iris = float(np.clip(new_irisd / 2, 0.7 * head.iris_radius, 1.3 * head.iris_radius))
    new_head = replace(head, positions=read_only(pos), eye_centres=read_only(new_eye_centres), iris_radius=iris,
                       pupil_radius=iris / 3, feature_points=new_fps, _cache={})
    t3 = time.perf_counter()
    new_head.fapu                          # measured now (and checked)
    notes = []
    calibration = None
    if fdp.has_calibration_mesh():
        new_head, calibration = _calibrate(new_head, head, fdp, sim, targets, weights,
                                           identity_prior(head) if prior else None, index)
        notes.append(f"calibration mesh: {int(calibration.fit.placed.sum())} vertices placed on it, "
                     f"{int(calibration.fit.resolved.sum())} of them by the fold fallback, "
                     f"{int(calibration.fit.filled.sum())} interpolated")
    # the neck ends in a planar, smooth cut whatever the points or the scan did to it
    from .neck import clean_neck_cut

    new_head = replace(new_head, positions=read_only(clean_neck_cut(head, new_head.positions)), _cache={})
    t4 = time.perf_counter()
    if calibration is not None and calibration.surface.textured:
        from .calibration import transfer_texture

        if fdp.calibration_texture is None:
            raise InputError(f"the calibration mesh's texture {calibration.surface.image} has not been read "
                             "(read_fdp or load_references reads it)", fdp.source)
        new_head.texture = transfer_texture(new_head, calibration.fit, calibration.surface,
                                            fdp.calibration_texture, calibration.surface.image)
        notes += list(new_head.texture.notes)
    elif fdp.texture_coords:
        new_head.texture = _texture(new_head, fdp)
        notes += list(new_head.texture.notes)
    new_head.look = fdp.look                # the FDP's hair, brows and lashes travel with the head
    t5 = time.perf_counter()
    return Personalisation(new_head, sim, targets, [labels_all[i] for i in missing],
                           {"interpolation": t1 - t0, "weights": t2 - t1, "deformation": t3 - t2,
                            "calibration": t4 - t3, "texture": t5 - t4, "total": time.perf_counter() - t0}, notes,
                           calibration, prior_fit)


@dataclass
class Calibration:
    surface: object            # the calibration Surface, moved into the head's frame
    fit: object                # calibration.CalibrationFit


def _calibrate(new_head: HeadModel, generic: HeadModel, fdp: FaceDefinition, sim: Similarity, targets, weights,
               shape_prior=None, given=None):
    """Fit the personalised head to the FDP's calibration mesh (see :mod:`.calibration`;
    ``shape_prior`` completes a partial one)."""
    from ..fdp.surface import Surface
    from .calibration import fit_to_surface

    surface = fdp.calibration_surface()
    moved = Surface(sim.apply(surface.positions), surface.triangles, surface.corner_uv, surface.image, surface.source)
    fit = fit_to_surface(new_head, moved, targets, weights, shape_prior, generic.positions, given)
    pos = fit.positions
    if not np.all(np.isfinite(pos)):
        raise InputError("fitting the calibration mesh gave a mesh that is not finite", surface.source)
    fps = retarget_feature_points(new_head.feature_points, pos, targets, generic)
    head = replace(new_head, positions=read_only(pos), feature_points=fps, _cache={})
    head.fapu
    return head, Calibration(moved, fit)


def _texture(head: HeadModel, fdp: FaceDefinition):
    from .texture_fit import fit_texture

    image = fdp.texture_pixels()
    return fit_texture(head, fdp.texture_coords, image, ortho=fdp.use_ortho_texture, source=fdp.texture_image,
                       coords_source=fdp.source)
