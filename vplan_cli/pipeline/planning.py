"""Stage ``plan``: the image trajectory of a params file (eq. 14, 17, 28, 29)."""

from __future__ import annotations

import numpy as np

from vplan_cli.io.params import Params
from vplan_cli.io.trajectory import Trajectory


def plan(params: Params, points: int) -> Trajectory:
    """Plan ``points`` intermediate images between the initial and desired images.

    Args:
        params: the projective motion parameters (``reconstruct``).
        points: intermediate points N: steps 0..N+1 at σ = step / (N + 1).

    Returns:
        The trajectory: pixels (S, N, 2) and scaled depths (S, N) (mean initial depth 1),
        step 0 the observed initial image, step N+1 the observed desired image.

    Raises:
        InputError: ``points`` negative.
        DegenerateGeometryError: the geodesic of ``G01`` does not exist (θ near π).
    """
    from vplan_cli.core.planning import plan_image_trajectory, sigmas_for

    sigmas = sigmas_for(points)
    planned = plan_image_trajectory(sigmas=sigmas, **params.arrays())
    return Trajectory(
        sigmas=sigmas, ids=np.asarray(params.ids), uv=planned[..., :2], depths=planned[..., 2]
    )
