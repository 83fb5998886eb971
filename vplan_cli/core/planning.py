"""Image trajectories that a rigid motion can follow (paper §2.4–2.5)."""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise
from typing import TypedDict

import numpy as np

from vplan_cli.core.geometry import dehomogenise, homogeneous, rotation_angle_from_eigenvalues
from vplan_cli.core.reconstruction import ProjectiveReconstruction
from vplan_cli.errors import DegenerateGeometryError, InputError

MAX_ANGLE_RAD = np.pi - 1e-6
"""At θ = π the geodesic between the two orientations is not unique."""

MIN_DEPTH = 1e-2
"""Smallest scaled depth ``w3`` a waypoint may give a feature (the mean initial depth is 1):
at or below it the feature is behind, or so near, the camera that its image explodes."""

EIG_COND_MAX = 1e8
"""Above this condition number of the eigenvectors, fall back to scipy's Schur–Padé power."""


def sigmas_for(points: int) -> np.ndarray:
    """σ = step / (N + 1) for steps 0..N+1 (N intermediate points, docs/contract.md).

    Raises:
        InputError: ``points`` negative.
    """
    if points < 0:
        msg = f"must be >= 0, got {points}"
        raise InputError(msg, setting="points")
    return np.arange(points + 2) / (points + 1)


def projective_rotation_path(G01: np.ndarray, sigmas: np.ndarray) -> np.ndarray:
    """``G0^σ = V Λ(σθ) V^-1`` (eq. 27–28) for every σ at once.

    ``G01`` is similar to a rotation (eq. 11), so LAPACK's eigen-decomposition gives
    ``V`` and ``Λ(θ)`` directly and the principal powers ``λ^σ`` of its eigenvalues give
    the geodesic; all σ are evaluated in one vectorised product. Where ``V`` is
    ill-conditioned (a rotation angle near zero under noise), scipy's
    ``fractional_matrix_power`` (Schur–Padé) is used for every σ instead.
    """
    lam, V = np.linalg.eig(G01)
    if np.linalg.cond(V) > EIG_COND_MAX:
        from scipy.linalg import fractional_matrix_power  # lazy: only this rare path needs scipy

        return np.stack([np.real(fractional_matrix_power(G01, float(s))) for s in sigmas])
    V_inv = np.linalg.inv(V)
    powers = np.exp(sigmas[:, None] * np.log(lam.astype(complex))[None, :])
    Gs = (V[None] * powers[:, None, :]) @ V_inv
    if np.abs(Gs.imag).max() > 1e-9 * max(1.0, np.abs(Gs.real).max()):
        msg = "G01 has no real geodesic (is it similar to a rotation?)"
        raise DegenerateGeometryError(msg)
    return np.asarray(Gs.real)


def plan_image_trajectory(
    G01: np.ndarray,
    g0: np.ndarray,
    g01: np.ndarray,
    initial_points: np.ndarray,
    initial_depths: np.ndarray,
    sigmas: np.ndarray,
    normalisation: np.ndarray | None = None,
    desired_points: np.ndarray | None = None,
    ids: np.ndarray | None = None,
    center: str | None = None,
) -> np.ndarray:
    """Image points along the plan, eq. (14), (17), (28), (29).

    ``w_i^σ = G0^σ (z_i^0 p_i^0 - g0) + g0 + σ g01`` and ``(u, v) = (w1/w3, w2/w3)``.

    Args:
        G01: the projective rotation in pixels (eq. 11, scaled).
        g0: the virtual image point in pixels (eq. 12, scaled).
        g01: the virtual epipole in pixels (eq. 13, scaled).
        initial_points: (N, 2) observed initial pixels.
        initial_depths: (N,) scaled depths of the initial points.
        sigmas: (S,) values in [0, 1].
        normalisation: the conditioning similarity T; the power is taken of ``T G01 T^-1``.
        desired_points: (N, 2) observed desired pixels; when given, the residual of the
            fit at σ = 1 is blended in as ``σ r`` so that the plan ends exactly on the
            observation (a no-op on noise-free data).
        ids: the feature ids, for messages only.
        center: the centre's name, for messages only.

    Returns:
        (S, N, 3): ``u, v`` and the scaled depth ``w3`` of every point at every σ.

    Raises:
        DegenerateGeometryError: the desired rotation is 180 deg, or a waypoint puts a
            feature behind (or at the centre of) the camera, ``w3 <= MIN_DEPTH``.
    """
    T = np.eye(3) if normalisation is None else normalisation
    T_inv = np.linalg.inv(T)
    G = T @ G01 @ T_inv
    theta = rotation_angle_from_eigenvalues(np.linalg.eigvals(G))
    if theta > MAX_ANGLE_RAD:
        msg = "the desired rotation is 180 deg: its geodesic is not unique; add a waypoint pose"
        raise DegenerateGeometryError(msg)
    a, b = T @ g0, T @ g01
    w0 = initial_depths[:, None] * homogeneous(initial_points) @ T.T
    blend = desired_points is not None
    s_all = np.append(sigmas, 1.0) if blend else sigmas
    Gs = projective_rotation_path(G, s_all)
    w = (w0 - a) @ Gs.transpose(0, 2, 1) + a + s_all[:, None, None] * b
    w = w @ T_inv.T
    check_in_front(w[: len(sigmas)][..., 2], sigmas, ids, center)
    out = np.empty_like(w)
    out[..., :2] = dehomogenise(w)
    out[..., 2] = w[..., 2]
    if desired_points is not None:
        out = out[:-1]
        out[..., :2] += sigmas[:, None, None] * (desired_points - dehomogenise(w[-1]))
    return np.asarray(out)


def check_in_front(
    depths: np.ndarray,
    sigmas: np.ndarray,
    ids: np.ndarray | None = None,
    center: str | None = None,
) -> None:
    """Refuse a plan whose scaled depths ``w3`` (S, N) reach ``MIN_DEPTH`` at any step.

    A rigidity check cannot see this (a pose fit accepts negative depths,
    docs/pitfalls.md): the depths are checked directly.
    """
    bad = ~(depths > MIN_DEPTH)
    if not bad.any():
        return
    worst = np.where(np.isnan(depths), -np.inf, depths)
    s, i = (int(k) for k in np.unravel_index(np.argmin(worst), depths.shape))
    name = f"feature {int(ids[i])}" if ids is not None else f"feature #{i}"
    about = f"the {center} centre" if center is not None else "this centre"
    msg = (
        f"step {s} (sigma {float(sigmas[s]):.3g}) puts {name} at scaled depth "
        f"{float(depths[s, i]):.3g} (mean initial depth 1): the planned motion about {about} "
        "passes behind the camera or through its centre; plan about another centre (the "
        "centroid centre moves the features' centroid in a straight line)"
    )
    raise DegenerateGeometryError(msg)


class PlanArrays(TypedDict):
    """What a plan is computed from (pixels): :func:`plan_image_trajectory`'s arrays.

    ``Params.arrays()`` of a params file, :func:`plan_arrays` of a reconstruction.
    """

    G01: np.ndarray
    g0: np.ndarray
    g01: np.ndarray
    initial_points: np.ndarray
    initial_depths: np.ndarray
    normalisation: np.ndarray
    desired_points: np.ndarray


def plan_arrays(rec: ProjectiveReconstruction) -> PlanArrays:
    """The :class:`PlanArrays` of a reconstruction (the arrays themselves, not copies)."""
    return PlanArrays(
        G01=rec.G01,
        g0=rec.g0,
        g01=rec.g01,
        initial_points=rec.initial_points,
        initial_depths=rec.initial_depths,
        normalisation=rec.normalisation,
        desired_points=rec.desired_points,
    )


def plan_reconstruction(rec: ProjectiveReconstruction, sigmas: np.ndarray) -> np.ndarray:
    """:func:`plan_image_trajectory` of a reconstruction, ending on its observed desired image."""
    return plan_image_trajectory(sigmas=sigmas, ids=rec.ids, center=rec.center, **plan_arrays(rec))


GLOBAL_PLAN_PARAMETERS = 15
"""``G01`` (9, row-major), ``g0`` (3), ``g01`` (3): what every waypoint depends on."""

FEATURE_PLAN_PARAMETERS = 5
"""Per feature: its initial depth, initial ``u, v`` and desired ``u, v``."""


@dataclass(frozen=True)
class PlanCovariance:
    """The covariance of what ``plan`` reads, by blocks (O(N)).

    Each waypoint depends on the globals and its own feature only, so the blocks between two
    features are never needed.

    Attributes:
        global_block: (15, 15) of ``G01`` (9, row-major), ``g0``, ``g01``.
        cross: (N, 15, 5) between the globals and each feature's ``z, u0, v0, u1, v1``.
        features: (N, 5, 5) of each feature's ``z, u0, v0, u1, v1``.
    """

    global_block: np.ndarray
    cross: np.ndarray
    features: np.ndarray

    @classmethod
    def of_dense(cls, covariance: np.ndarray, n: int) -> PlanCovariance:
        """The blocks of the dense layout.

        ``G01``, ``g0``, ``g01``, depths, initial points, desired points
        (refinement.PLAN_PARAMETER_LAYOUT).
        """
        g = GLOBAL_PLAN_PARAMETERS
        k = np.arange(n)
        idx = np.column_stack(
            [g + k, g + n + 2 * k, g + n + 2 * k + 1, g + 3 * n + 2 * k, g + 3 * n + 2 * k + 1]
        )
        return cls(
            global_block=covariance[:g, :g],
            cross=covariance[:g][:, idx].transpose(1, 0, 2),
            features=covariance[idx[:, :, None], idx[:, None, :]],
        )


def plan_std_px(
    arrays: PlanArrays, sigmas: np.ndarray, covariance: np.ndarray | PlanCovariance
) -> np.ndarray:
    """(S, N) first-order standard deviation (px, RMS over u and v) of every planned point.

    ``covariance`` is that of ``G01`` (9, row-major), ``g0``, ``g01``, the initial depths,
    the initial points (2N) and the desired points (2N), as the refinement records it
    (dense, or by blocks: :class:`PlanCovariance`); the plan (eq. 14, 28, 29 and the end
    blend) is differentiated by central differences. Feature ``i``'s waypoints depend on
    the 15 globals and its own 5 parameters only, so every feature's parameter is moved
    at once: 40 plans in all, linear in N.
    """
    n = len(arrays["initial_depths"])
    blocks = covariance if isinstance(covariance, PlanCovariance) else None
    if blocks is None:
        blocks = PlanCovariance.of_dense(np.asarray(covariance), n)
    glob = np.concatenate([arrays["G01"].ravel(), arrays["g0"], arrays["g01"]])
    own = np.column_stack(
        [arrays["initial_depths"], arrays["initial_points"], arrays["desired_points"]]
    )  # (N, 5)

    def plan(t: np.ndarray, f: np.ndarray) -> np.ndarray:
        out = plan_image_trajectory(
            t[:9].reshape(3, 3),
            t[9:12],
            t[12:15],
            f[:, 1:3],
            f[:, 0],
            sigmas,
            arrays["normalisation"],
            f[:, 3:5],
        )
        return np.asarray(out[..., :2])

    edges = [0, 9, 12, 15]
    scale = np.concatenate([np.full(b - a, np.abs(glob[a:b]).max()) for a, b in pairwise(edges)])
    Dg = np.empty((len(sigmas), n, 2, GLOBAL_PLAN_PARAMETERS))
    for j in range(GLOBAL_PLAN_PARAMETERS):
        h = 1e-6 * max(abs(float(glob[j])), 1e-3 * float(scale[j]), 1e-12)
        tp, tm = glob.copy(), glob.copy()
        tp[j] += h
        tm[j] -= h
        Dg[..., j] = (plan(tp, own) - plan(tm, own)) / (2 * h)
    own_scale = np.concatenate(
        [
            np.full((n, 1), np.abs(own[:, :1]).max()),
            np.full((n, 2), np.abs(own[:, 1:3]).max()),
            np.full((n, 2), np.abs(own[:, 3:]).max()),
        ],
        axis=1,
    )
    Df = np.empty((len(sigmas), n, 2, FEATURE_PLAN_PARAMETERS))
    for j in range(FEATURE_PLAN_PARAMETERS):
        h = 1e-6 * np.maximum(np.maximum(np.abs(own[:, j]), 1e-3 * own_scale[:, j]), 1e-12)
        fp, fm = own.copy(), own.copy()
        fp[:, j] += h
        fm[:, j] -= h
        Df[..., j] = (plan(glob, fp) - plan(glob, fm)) / (2 * h[None, :, None])
    var = (
        np.einsum("sncj,jk,snck->snc", Dg, blocks.global_block, Dg)
        + 2.0 * np.einsum("sncj,njk,snck->snc", Dg, blocks.cross, Df)
        + np.einsum("sncj,njk,snck->snc", Df, blocks.features, Df)
    )
    return np.asarray(np.sqrt(np.maximum(var, 0.0).mean(axis=2)))
