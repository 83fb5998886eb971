"""Stage ``reconstruct``: the projective motion parameters of eq. (10) from a features file.

Paper §2.1–2.3, optionally refined by maximum likelihood over the rigid model.

A features file with the camera's lens (its ``camera``) is undistorted first: the method's
pinhole model holds for the ideal pixels, and the params record the lens so that ``plan``
writes real pixels. Without it, the refinement can estimate radial terms (``distortion``).
"""

from __future__ import annotations

from vplan_cli.core.lens import DistortionTerms
from vplan_cli.core.reconstruction import DEFAULT_CENTER, Center
from vplan_cli.errors import DegenerateGeometryError, InputError, Remedy
from vplan_cli.io.features import Features
from vplan_cli.io.lens import CameraLens
from vplan_cli.io.params import Params, RefinementReport


def reconstruct(
    features: Features,
    center: Center = DEFAULT_CENTER,
    refine: bool = False,
    distortion: DistortionTerms | None = None,
) -> Params:
    """Recover ``G01``, ``g0``, ``g01`` and the depths of the learning images: a params file.

    Args:
        features: the learning images (roles beyond those ``center`` needs are ignored by
            the linear solution; the refinement uses every image showing the same ids).
        center: the point of the end-effector moved in a straight line (see
            :func:`vplan_cli.core.reconstruction.reconstruct`).
        refine: refine by maximum likelihood (pixel reprojection error in every image);
            the params then carry the refinement report. It does not need the linear
            method to succeed: where that refuses for conditioning (pixel noise) the
            refinement starts from an affine factorisation and re-checks the geometry.
        distortion: with ``refine``, also estimate these radial lens terms (``k1`` or
            ``k1k2``) about the estimated principal point; only for features without a
            ``camera`` lens.

    With ``distortion``, when the linear steps refuse the distorted points, they are retried
    on points undistorted by a guessed lens (``core.lens_refinement.linear_through_guess``),
    the refinement's start.

    Raises:
        InputError: a needed image is missing, the ids differ, or the geometry is degenerate;
            ``distortion`` without ``refine`` or with a known lens (about that setting); a
            point beyond the lens model's valid region; lens terms the images do not
            constrain.
        StageError: the refinement did not converge.
    """
    center = Center(center)  # a plain string names the same centre
    images = {role: img.as_dict() for role, img in features.roles().items()}
    lens = None if features.camera is None else features.camera.lens()
    if distortion is not None and not refine:
        msg = "the lens terms are estimated by the refinement, which is off"
        raise InputError(msg, setting="distortion", remedy=Remedy.refine)
    if distortion is not None and lens is not None:
        msg = (
            "the features file gives the lens (its camera key): nothing to estimate; leave "
            "distortion unset, or drop the camera key to estimate the lens from the images"
        )
        raise InputError(msg, setting="distortion")
    if lens is not None:
        from vplan_cli.core.lens import undistort_images

        images = undistort_images(lens, images)
    source = None if lens is None else "features"
    report = None
    if not refine:
        from vplan_cli.core.reconstruction import reconstruct as linear

        rec = linear(images, center)
    elif distortion is None:
        from vplan_cli.core.refinement import refined_reconstruction

        rec, report = refined_reconstruction(images, center)
    else:
        from vplan_cli.core.lens_refinement import (
            RADIAL_TERMS,
            linear_through_guess,
            refine_with_distortion,
        )
        from vplan_cli.core.reconstruction import reconstruct as linear
        from vplan_cli.core.refinement import usable_images

        start = None
        try:
            rec = linear(images, center)
        except DegenerateGeometryError:
            rec, start = linear_through_guess(images, center)  # the distortion may be to blame
        px = usable_images(images, rec.ids)
        rec, report, lens = refine_with_distortion(
            rec.ids, px, rec, RADIAL_TERMS[distortion], start=start
        )
        source = "estimated"
    params = Params.of(rec).model_copy(update={"image_size": features.image_size})
    if report is not None:
        params = params.model_copy(
            update={"refined": True, "refinement": RefinementReport.of(report)}
        )
    if lens is not None:
        params = params.model_copy(update={"lens": CameraLens.of(lens), "lens_source": source})
    return params
