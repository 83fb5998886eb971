"""Stage ``plan``: the image trajectory of a params file (eq. 14, 17, 28, 29)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from vplan_cli.errors import InputError, StageError
from vplan_cli.io.params import Params
from vplan_cli.io.trajectory import Trajectory

if TYPE_CHECKING:
    from vplan_cli.io.inview import PlanRecord


def plan(params: Params, points: int) -> Trajectory:
    """Plan ``points`` intermediate images between the initial and desired images.

    Args:
        params: the projective motion parameters (``reconstruct``).
        points: intermediate points N: steps 0..N+1 at σ = step / (N + 1).

    Returns:
        The trajectory: pixels (S, N, 2) and scaled depths (S, N) (mean initial depth 1),
        step 0 the observed initial image, step N+1 the observed desired image; with a
        lens in the params, in the camera's real (distorted) pixels.

    Raises:
        InputError: ``points`` negative.
        DegenerateGeometryError: the geodesic of ``G01`` does not exist (θ near π), or a
            waypoint puts a feature behind the camera, or (with a lens) lies beyond the
            lens model's valid radius.

    With a refined params file (it records the covariance of what ``plan`` reads) the
    trajectory carries ``std_px``, each planned point's first-order standard deviation.
    """
    from vplan_cli.core.planning import plan_image_trajectory, sigmas_for

    sigmas = sigmas_for(points)
    ids = np.asarray(params.ids)
    arrays = params.arrays()
    planned = plan_image_trajectory(sigmas=sigmas, ids=ids, center=params.center, **arrays)
    std = None
    covariance = (
        None if params.refinement is None else params.refinement.plan_covariance_for(len(ids))
    )
    if covariance is not None:
        from vplan_cli.core.planning import plan_std_px

        std = plan_std_px(arrays, sigmas, covariance)
    if params.lens is not None:  # planned in the lens's ideal pixels: back to real ones
        from vplan_cli.core.lens import distort_path

        lens = params.lens.lens()
        if std is not None:  # first order: the lens's 2x2 Jacobian scales each point's spread
            J = lens.pixel_jacobian(planned[..., :2].reshape(-1, 2))
            std = std * np.sqrt(np.sum(J**2, axis=(1, 2)) / 2).reshape(std.shape)
        planned[..., :2] = distort_path(lens, planned[..., :2])
    return Trajectory(
        sigmas=sigmas, ids=ids, uv=planned[..., :2], depths=planned[..., 2], std_px=std
    )


@dataclass(frozen=True)
class KeptInView:
    """``plan --keep-in-view``: the trajectory and its sidecar (``TRAJ.plan.json``)."""

    trajectory: Trajectory
    record: PlanRecord


def plan_in_view(
    params: Params,
    points: int,
    image_size: tuple[int, int] | None = None,
    margin_px: float = 0.0,
    trajectory_name: str = "trajectory.csv",
) -> KeptInView:
    """The default plan if every feature stays in the image, else the shortest one that does.

    The shortest rigid plan in view: centre, timing and via pose searched
    (:func:`vplan_cli.core.visibility.plan_in_view`).

    Args:
        params: the projective motion parameters (``reconstruct``).
        points: intermediate points N.
        image_size: (width, height) in px; None: the size the params record (from the images).
        margin_px: stay this far inside the image's edge.
        trajectory_name: the trajectory file's name, recorded in the sidecar.

    With a lens in the params the search runs in its ideal pixels and the waypoints are
    distorted back and checked against the image (the sidecar's margins are ideal pixels).

    Raises:
        InputError: no image size given or recorded; a bad size or margin.
        StageError: no plan of the family stays in view (how close the best came), or the
            lens takes one out of the image.
    """
    from vplan_cli.core.planning import sigmas_for
    from vplan_cli.core.visibility import ImageRectangle
    from vplan_cli.io.inview import PlanRecord, plan_params_in_view

    if image_size is None:
        if params.image_size is None:
            msg = "the params record no image size (features not from images): give it"
            raise InputError(msg, setting="image_size")
        image_size = (params.image_size.width, params.image_size.height)
    rect = ImageRectangle(image_size[0], image_size[1], margin_px)
    sigmas = sigmas_for(points)
    result = plan_params_in_view(params, sigmas, rect)
    ids = np.asarray(params.ids)
    planned = result.planned.copy()
    if params.lens is not None:
        # the search ran in the lens's ideal pixels (for barrel lenses a conservative stand-in
        # for the real image); the waypoints go back to real pixels, checked there
        from vplan_cli.core.lens import distort_path

        planned[..., :2] = distort_path(params.lens.lens(), planned[..., :2])
        u_min, u_max, v_min, v_max = rect.bounds
        uv = planned[..., :2]
        outside = (uv[..., 0] < u_min) | (uv[..., 0] > u_max)
        outside |= (uv[..., 1] < v_min) | (uv[..., 1] > v_max)
        if outside.any():
            step, k = (int(i[0]) for i in np.nonzero(outside))
            msg = (
                f"through the lens, feature {int(ids[k])} leaves the {rect.width}x{rect.height} "
                f"image at step {step} (the search kept it inside in the ideal pixels)"
            )
            raise StageError(msg)
    traj = Trajectory(sigmas=sigmas, ids=ids, uv=planned[..., :2], depths=planned[..., 2])
    return KeptInView(traj, PlanRecord.of(result, rect, ids, trajectory_name))
