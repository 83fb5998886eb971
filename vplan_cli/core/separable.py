"""Homogeneous linear systems with per-point unknowns, solved in O(N) (eq. 18, 23, 24).

The systems of §2.1–2.3 have, for every feature ``i``, three rows ``M_i m + Q_i x_i = 0``:
``m`` (k unknowns) is shared by all features (``G``, ``b`` or ``g``), ``x_i`` (p ≤ 2
unknowns) belongs to feature ``i`` alone (its depths). The paper takes the right singular
vector of the smallest singular value of the whole ``3N × (k + pN)`` matrix ``A``; a dense
SVD of it costs O(N³) time and O(N²) memory. :func:`null_vector` computes the *same*
vector (the minimiser of ``|A v|`` over unit ``v``) and the singular values that the
degeneracy checks use, in O(N k²):

Per feature, an orthogonal change of its three rows (``U_iᵀ``, from the SVD
``Q_i = U_i Σ_i V_iᵀ``) leaves ``p`` rows ``f_ijᵀ m + σ_ij y_ij`` that hold its own unknowns
``y_i = V_iᵀ x_i`` and ``3 - p`` rows ``R_i m`` that do not. Eliminating ``y`` from the normal
equations ``(AᵀA - λ) v = 0`` gives the secular equation

    ``S(λ) m = 0``,  ``S(λ) = RᵀR - λ (I + Σ_ij f_ij f_ijᵀ / (σ_ij² - λ))``,

whose roots below ``min σ_ij²`` are exactly the eigenvalues ``λ = s²`` of ``AᵀA`` there
(at most ``k`` of them, by interlacing); the ``j``-th is the fixed point of ``λ ↦`` the
``j``-th eigenvalue of the pencil ``(RᵀR, W(λ))``, ``W(λ) = I + Σ f fᵀ / (σ² - λ)``, computed
without squaring the condition number as a singular value of ``R L⁻ᵀ`` (``W = L Lᵀ``).
Then ``y_ij = -σ_ij f_ijᵀ m / (σ_ij² - λ)``. The largest singular value is the root of
the same equation above ``max σ_ij²`` (its largest eigenvalue crosses zero once there).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.optimize import brentq

SMALLEST_COUNT = 3
"""How many of the smallest singular values are computed (the checks use the last two)."""

_MAX_FIXED_POINT_STEPS = 60


class SeparableSolution(NamedTuple):
    """The minimiser of ``|A v|`` over unit ``v = (m, x_1, ..., x_N)``.

    Attributes:
        m: (k,) the shared unknowns.
        x: (N, p) the per-point unknowns.
        singular_values: the largest singular value of ``A``, then its smallest ones
            (up to :data:`SMALLEST_COUNT`, those below ``min σ_ij``), descending; the last
            is the minimum of ``|A v|``.
    """

    m: np.ndarray
    x: np.ndarray
    singular_values: np.ndarray


def _pencil_value(
    R: np.ndarray, F: np.ndarray, sigma2: np.ndarray, lam: float, j: int
) -> tuple[float, np.ndarray]:
    """The ``j``-th smallest eigenvalue of ``(RᵀR, W(λ))`` and its vector ``m`` (unit)."""
    weights = 1.0 / (sigma2 - lam)
    W = np.eye(R.shape[1]) + (F.T * weights) @ F
    L = np.linalg.cholesky(W)
    RL = np.linalg.solve(L, R.T).T  # R L^-T
    _, s, Vt = np.linalg.svd(RL, full_matrices=False)
    m = np.linalg.solve(L.T, Vt[-1 - j])
    return float(s[-1 - j] ** 2), m / np.linalg.norm(m)


def _small_eigenvalue(
    R: np.ndarray, F: np.ndarray, sigma2: np.ndarray, j: int
) -> tuple[float, np.ndarray] | None:
    """The ``j``-th smallest eigenvalue of ``AᵀA`` when it lies below ``min σ²`` (else None)."""
    bound = float(sigma2.min())
    lam = _pencil_value(R, F, sigma2, 0.0, j)[0]
    for _ in range(_MAX_FIXED_POINT_STEPS):
        if lam >= bound:
            break
        new, m = _pencil_value(R, F, sigma2, lam, j)
        if abs(new - lam) <= 1e-15 * bound + 1e-13 * new:
            return new, m
        lam = new
    # slow or no convergence: the decreasing function φ(λ) - λ has one root below the bound
    top = bound * (1 - 1e-12)
    if _pencil_value(R, F, sigma2, top, j)[0] - top > 0:
        return None
    lam = brentq(
        lambda t: _pencil_value(R, F, sigma2, t, j)[0] - t, 0.0, top, xtol=1e-300, rtol=1e-15
    )
    return float(lam), _pencil_value(R, F, sigma2, float(lam), j)[1]


def _largest_eigenvalue(R: np.ndarray, F: np.ndarray, sigma2: np.ndarray) -> float:
    """The largest eigenvalue of ``AᵀA``: the root of ``μ_max(S(λ))`` above ``max σ²``."""
    k = R.shape[1]

    def mu(lam: float) -> float:
        S = R.T @ R - lam * (np.eye(k) + (F.T / (sigma2 - lam)) @ F)
        return float(np.linalg.eigvalsh(S)[-1])

    lo = float(sigma2.max())
    hi = float(np.sum(R**2) + np.sum(F**2) + sigma2.sum())  # = |A|_F² ≥ λ_max
    lo_eval = lo * (1 + 1e-12) + np.finfo(float).tiny
    if hi <= lo_eval or mu(lo_eval) <= 0:
        return lo_eval
    return float(brentq(mu, lo_eval, hi, rtol=1e-14))


def null_vector(M: np.ndarray, Q: np.ndarray) -> SeparableSolution:
    """Smallest right singular vector of the stacked rows ``[M_i | 0 .. Q_i .. 0]`` (O(N)).

    Args:
        M: (N, 3, k) the rows' coefficients of the shared unknowns.
        Q: (N, 3, p) the rows' coefficients of each point's own unknowns, ``p ≤ 2``, each
            of full column rank (the caller refuses points whose ``Q_i`` is not).
    """
    U, sigma, Vt = np.linalg.svd(Q)  # U: (N, 3, 3), sigma: (N, p), Vt: (N, p, p)
    p = Q.shape[2]
    rotated = np.einsum("nri,nrk->nik", U, M)  # U_i^T M_i
    F = rotated[:, :p].reshape(-1, M.shape[2])
    # only RᵀR matters: its triangular factor (same singular values, k × k) stands in for R
    R: np.ndarray = np.linalg.qr(rotated[:, p:].reshape(-1, M.shape[2]), mode="r")  # type: ignore[assignment]
    sigma2 = (sigma**2).ravel()
    small: list[tuple[float, np.ndarray]] = []
    for j in range(SMALLEST_COUNT):
        found = _small_eigenvalue(R, F, sigma2, j)
        if found is None:
            break
        small.append(found)
    if not small:  # cannot happen with k ≥ 1 and full-rank Q_i (interlacing), but be exact
        msg = "no singular value below the per-point bound"
        raise ArithmeticError(msg)
    lam, m = small[0]
    y = -(sigma * (F @ m).reshape(sigma.shape)) / (sigma**2 - lam)
    x = np.einsum("nji,nj->ni", Vt, y)  # x_i = V_i y_i
    norm = np.sqrt(m @ m + np.sum(x**2))
    largest = _largest_eigenvalue(R, F, sigma2)
    values = np.sqrt(np.maximum([largest, *[s for s, _ in reversed(small)]], 0.0))
    return SeparableSolution(m=m / norm, x=x / norm, singular_values=values)
