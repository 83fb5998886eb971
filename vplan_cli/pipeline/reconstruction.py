"""Stage ``reconstruct``: the projective motion parameters of eq. (10) from a features file
(paper §2.1–2.3), optionally refined by maximum likelihood over the rigid model."""

from __future__ import annotations

from vplan_cli.core.reconstruction import DEFAULT_CENTER, Center
from vplan_cli.io.features import Features
from vplan_cli.io.params import Params, RefinementReport


def reconstruct(
    features: Features, center: Center = DEFAULT_CENTER, refine: bool = False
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

    Raises:
        InputError: a needed image is missing, the ids differ, or the geometry is degenerate.
        StageError: the refinement did not converge.
    """
    images = {role: img.as_dict() for role, img in features.roles().items()}
    if not refine:
        from vplan_cli.core.reconstruction import reconstruct as linear

        rec = linear(images, center)
        return Params.of(rec).model_copy(update={"image_size": features.image_size})
    from vplan_cli.core.refinement import refined_reconstruction

    rec, report = refined_reconstruction(images, center)
    return Params.of(rec).model_copy(
        update={
            "refined": True,
            "refinement": RefinementReport.of(report),
            "image_size": features.image_size,
        }
    )
