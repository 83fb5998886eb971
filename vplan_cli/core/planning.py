"""Image trajectories that a rigid motion can follow (paper §2.4–2.5)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm, logm

from vplan_cli.core.geometry import dehomogenise, homogeneous
from vplan_cli.errors import DegenerateGeometryError

MAX_ANGLE_RAD = np.pi - 1e-6
"""At θ = π the geodesic between the two orientations is not unique."""


@dataclass(frozen=True)
class ImageTrajectory:
    """Planned image points: ``uv[s, i]`` of feature ``ids[i]`` at ``sigmas[s]``."""

    sigmas: np.ndarray
    ids: np.ndarray
    uv: np.ndarray
    depths: np.ndarray
    end_correction_px: float


def sigmas_for(points: int) -> np.ndarray:
    """σ = step / (N + 1) for steps 0..N+1 (``--points N``, CONTRACT.md)."""
    if points < 0:
        msg = f"--points must be >= 0, got {points}"
        raise ValueError(msg)
    return np.arange(points + 2) / (points + 1)


def projective_rotation_path(G01: np.ndarray, sigmas: np.ndarray) -> np.ndarray:
    """``G0^σ = V Λ(σθ) V^-1`` (eq. 28) for every σ at once: ``expm(σ logm(G01))``.

    The principal logarithm of a matrix similar to a rotation by θ ∈ (-π, π) is
    ``V diag(0, jθ, -jθ) V^-1``, so its scaled exponential is the geodesic of eq. (28).
    """
    L = logm(G01)
    if np.iscomplexobj(L):
        if np.abs(L.imag).max() > 1e-9 * max(1.0, np.abs(L.real).max()):
            msg = "G01 has no real logarithm (is it similar to a rotation?)"
            raise DegenerateGeometryError(msg)
        L = L.real
    return np.asarray(expm(sigmas[:, None, None] * L[None]))


def plan_image_trajectory(
    G01: np.ndarray,
    g0: np.ndarray,
    g01: np.ndarray,
    initial_points: np.ndarray,
    initial_depths: np.ndarray,
    sigmas: np.ndarray,
    normalisation: np.ndarray | None = None,
    desired_points: np.ndarray | None = None,
) -> np.ndarray:
    """Image points along the plan, eq. (14), (17), (28), (29).

    ``w_i^σ = G0^σ (z_i^0 p_i^0 - g0) + g0 + σ g01`` and ``(u, v) = (w1/w3, w2/w3)``.

    Args:
        G01, g0, g01: the projective parameters in pixels (eq. 11–13, scaled).
        initial_points: (N, 2) observed initial pixels; initial_depths: (N,) scaled depths.
        sigmas: (S,) values in [0, 1].
        normalisation: the conditioning similarity T; the power is taken of ``T G01 T^-1``.
        desired_points: (N, 2) observed desired pixels; when given, the residual of the
            fit at σ = 1 is blended in as ``σ r`` so that the plan ends exactly on the
            observation (a no-op on noise-free data).

    Returns:
        (S, N, 3): ``u, v`` and the scaled depth ``w3`` of every point at every σ.
    """
    T = np.eye(3) if normalisation is None else normalisation
    T_inv = np.linalg.inv(T)
    G = T @ G01 @ T_inv
    theta = float(np.max(np.abs(np.angle(np.linalg.eigvals(G)))))
    if theta > MAX_ANGLE_RAD:
        msg = "the desired rotation is 180 deg: its geodesic is not unique; add a waypoint pose"
        raise DegenerateGeometryError(msg)
    a, b = T @ g0, T @ g01
    w0 = initial_depths[:, None] * homogeneous(initial_points) @ T.T
    Gs = projective_rotation_path(G, sigmas)
    w = np.einsum("sij,nj->sni", Gs, w0 - a) + a + sigmas[:, None, None] * b
    w = w @ T_inv.T
    out = np.empty_like(w)
    out[..., :2] = dehomogenise(w)
    out[..., 2] = w[..., 2]
    if desired_points is not None:
        end = plan_image_trajectory(G01, g0, g01, initial_points, initial_depths, np.ones(1), T)
        out[..., :2] += sigmas[:, None, None] * (desired_points - end[0, :, :2])
    return out
