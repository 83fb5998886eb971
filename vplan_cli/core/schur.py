"""Levenberg–Marquardt on arrow-structured least squares, by a Schur complement (issue 9).

The refinement's unknowns are a few global ones (camera, motions, lens terms) and one
3-vector per feature (its camera-aligned point). Each feature's residuals depend on the
globals and on its own 3-vector only, so the normal matrix ``JᵀJ`` is an arrow: a small
global block, a border, and 3x3 blocks on the diagonal. A few *dense rows* (the gauges,
which touch every feature) are carried as auxiliary unknowns ``ν = E x`` so that the
arrow stays intact::

    [ A   B   Egᵀ ] [x_g]   [r_g]
    [ Bᵀ  C   Epᵀ ] [x_p] = [r_p]      (eliminating ν gives (JᵀJ) x = r)
    [ Eg  Ep  -I  ] [ ν ]   [ 0 ]

The per-feature blocks ``C_i`` are inverted all at once (stacked 3x3), which leaves a
reduced system in the globals and ``ν`` (the Schur complement, bundle adjustment's
"reduced camera system", Triggs et al. 2000). Time and memory are linear in the number
of features.

:func:`levenberg_marquardt` is MINPACK's ``lmder`` (the trust-region Levenberg–Marquardt
that scipy's ``least_squares(method="lm")`` calls, Moré 1978) with its linear algebra on
this structure: the same scaling (``x_scale="jac"``: the running maximum of the column
norms), the same step bound and parameter iteration (``lmpar``), the same convergence
tests and status codes (scipy's: 1 gtol, 2 ftol, 3 xtol, 4 both, 0 evaluations
exhausted). Where ``lmder`` solves by a QR factorisation of ``J``, this solves the
damped normal equations; the iterates agree to rounding.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Protocol

import numpy as np
from scipy.optimize import OptimizeResult

FACTOR = 100.0
"""MINPACK's initial step bound, in units of the scaled norm of the start (scipy's choice)."""

PARAMETER_ITERATIONS = 10
"""Iterations of MINPACK's ``lmpar`` for the Levenberg–Marquardt parameter."""

MESSAGES = {
    0: "The maximum number of function evaluations is exceeded.",
    1: "`gtol` termination condition is satisfied.",
    2: "`ftol` termination condition is satisfied.",
    3: "`xtol` termination condition is satisfied.",
    4: "Both `ftol` and `xtol` termination conditions are satisfied.",
}
"""scipy's messages for the statuses (``least_squares``), so that reports read the same."""

_FROM_MINPACK = {1: 2, 2: 3, 3: 4, 4: 1, 5: 0, 6: 2, 7: 3, 8: 1}
"""MINPACK's ``info`` to scipy's status (6-8: the tolerances reached machine precision)."""


@dataclass(frozen=True)
class ArrowJacobian:
    """A Jacobian whose rows are grouped by feature, plus a few dense rows.

    Attributes:
        Jg: (N, R, G) each feature's R residual rows against the G global unknowns.
        Jp: (N, R, P) the same rows against the feature's own P unknowns.
        Eg: (E, G) the dense rows (gauges) against the globals.
        Ep: (E, N, P) the dense rows against every feature's unknowns.
    """

    Jg: np.ndarray
    Jp: np.ndarray
    Eg: np.ndarray
    Ep: np.ndarray

    @property
    def shape(self) -> tuple[int, int, int, int]:
        """(N, G, P, E)."""
        return self.Jp.shape[0], self.Jg.shape[2], self.Jp.shape[2], self.Eg.shape[0]

    def matvec(self, xg: np.ndarray, xp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``J x``: the feature rows (N, R) and the dense rows (E,)."""
        rows = self.Jg @ xg + (self.Jp @ xp[:, :, None])[:, :, 0]
        dense = self.Eg @ xg + np.einsum("enp,np->e", self.Ep, xp)
        return rows, dense

    def rmatvec(self, rows: np.ndarray, dense: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``Jᵀ r`` of feature rows (N, R) and dense rows (E,): globals (G,), features (N, P)."""
        G = self.Jg.shape[2]
        g = self.Jg.reshape(-1, G).T @ rows.ravel() + self.Eg.T @ dense
        p = (rows[:, None, :] @ self.Jp)[:, 0, :] + np.einsum("enp,e->np", self.Ep, dense)
        return g, p

    def column_norms(self) -> tuple[np.ndarray, np.ndarray]:
        """Euclidean norms of ``J``'s columns: globals (G,), features (N, P)."""
        g = np.sqrt(np.einsum("nrg,nrg->g", self.Jg, self.Jg) + np.sum(self.Eg**2, axis=0))
        p = np.sqrt(np.einsum("nrp,nrp->np", self.Jp, self.Jp) + np.sum(self.Ep**2, axis=0))
        return g, p

    def scaled(self, dg: np.ndarray, dp: np.ndarray) -> ArrowJacobian:
        """``J D⁻¹``: the columns divided by ``dg`` (G,) and ``dp`` (N, P) (Jacobi scaling)."""
        return ArrowJacobian(
            self.Jg / dg, self.Jp / dp[:, None, :], self.Eg / dg, self.Ep / dp[None, :, :]
        )

    def with_rows(self, Eg: np.ndarray, Ep: np.ndarray) -> ArrowJacobian:
        """The same Jacobian with more dense rows appended."""
        return ArrowJacobian(self.Jg, self.Jp, np.vstack([self.Eg, Eg]), np.vstack([self.Ep, Ep]))

    @cached_property
    def normal_blocks(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``JᵀJ`` by blocks, undamped: ``C_i`` (N, P, P), ``K_i`` (N, P, G + E), ``A`` (G + E)²."""
        n, G, P, E = self.shape
        JpT = self.Jp.transpose(0, 2, 1)
        C = JpT @ self.Jp
        K = np.empty((n, P, G + E))  # coupling of each feature with (globals, ν)
        K[:, :, :G] = JpT @ self.Jg
        K[:, :, G:] = self.Ep.transpose(1, 2, 0)
        A = np.zeros((G + E, G + E))
        Jg2 = self.Jg.reshape(-1, G)
        A[:G, :G] = Jg2.T @ Jg2
        A[G:, :G] = self.Eg
        A[:G, G:] = self.Eg.T
        A[G:, G:] = -np.eye(E)
        return C, K, A

    def factor(self, damp_g: np.ndarray | float, damp_p: np.ndarray | float) -> ArrowFactor:
        """The factorisation of ``JᵀJ + diag(damp)`` through the Schur complement."""
        _, G, P, E = self.shape
        C0, K, A0 = self.normal_blocks
        C = C0.copy()
        C[:, np.arange(P), np.arange(P)] += damp_p
        singular = False
        try:
            Cinv = np.linalg.inv(C)
        except np.linalg.LinAlgError:
            Cinv, singular = np.linalg.pinv(C), True
        U = Cinv @ K
        A = A0.copy()
        A[np.arange(G), np.arange(G)] += damp_g
        S = A - K.reshape(-1, G + E).T @ U.reshape(-1, G + E)
        return ArrowFactor(G=G, Cinv=Cinv, U=U, S=0.5 * (S + S.T), singular=singular)

    def factor_qr(self) -> ArrowFactor:
        """``JᵀJ`` factored in square-root form (no damping; the dense rows must be global-only).

        Each feature's rows are rotated by the QR factorisation of its ``Jp_i``: three rows
        ``R_i`` for its point and the rest against the globals alone; all those, with the
        dense rows, give the globals' triangular factor ``R_g`` (``R_gᵀ R_g`` is the Schur
        complement). Orthogonal transformations keep the conditioning of ``J``, not its
        square (for the uncertainty, which needs the inverse itself).
        """
        _, G, P, _ = self.shape
        assert not np.any(self.Ep), "factor_qr: the dense rows must not touch the features"
        Q, R = np.linalg.qr(self.Jp, mode="complete")  # (N, R, R), (N, R, P)
        T = Q.transpose(0, 2, 1) @ self.Jg  # (N, R, G)
        Rp = R[:, :P, :]
        B = T[:, :P, :]
        rest = np.vstack([T[:, P:, :].reshape(-1, G), self.Eg])
        Rg = np.asarray(np.linalg.qr(rest, mode="r"))[:G]
        Rp_inv = np.linalg.inv(Rp)
        Cinv = Rp_inv @ Rp_inv.transpose(0, 2, 1)
        U = Rp_inv @ B
        return ArrowFactor(G=G, Cinv=Cinv, U=U, S=Rg.T @ Rg, singular=False, R=Rg)


@dataclass(frozen=True)
class ArrowFactor:
    """``JᵀJ + diag(damp)`` factored: ``C_i⁻¹``, ``U_i = C_i⁻¹ K_i`` and the Schur complement ``S``.

    ``(JᵀJ + diag)⁻¹ = blockdiag(0, C⁻¹) + V S⁻¹ Vᵀ`` with ``V = [[I_G, 0]; [-U_i]]``
    (rows: globals, then each feature; columns: globals and ``ν``).
    """

    G: int
    Cinv: np.ndarray
    U: np.ndarray
    S: np.ndarray
    singular: bool
    R: np.ndarray | None = None
    """``S = Rᵀ R`` when factored in square-root form (:meth:`ArrowJacobian.factor_qr`)."""

    def solve_reduced(self, rhs: np.ndarray) -> tuple[np.ndarray, bool]:
        """``S⁻¹ rhs`` (least squares when ``S`` is singular) and whether it was exact."""
        if self.R is not None:
            from scipy.linalg import solve_triangular

            y = solve_triangular(self.R, rhs, trans="T")
            return np.asarray(solve_triangular(self.R, y)), True
        try:
            z = np.linalg.solve(self.S, rhs)
            if np.all(np.isfinite(z)):
                return z, not self.singular
        except np.linalg.LinAlgError:
            pass
        return np.linalg.lstsq(self.S, rhs, rcond=None)[0], False

    def solve(self, rg: np.ndarray, rp: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        """``(JᵀJ + diag)⁻¹ r`` for ``r`` = globals (G[, k]) and features (N, P[, k]).

        Returns the globals, the features and whether the system was regular.
        """
        E = self.S.shape[0] - self.G
        tail = rg.shape[1:]
        rz = np.concatenate([rg, np.zeros((E, *tail))])
        n, P, Z = self.U.shape
        flat = rp.reshape(n * P, -1)
        rz = rz - (self.U.reshape(n * P, Z).T @ flat).reshape(rz.shape)
        z, regular = self.solve_reduced(rz)
        zk = z.reshape(Z, -1)
        xp = self.Cinv @ rp.reshape(n, P, -1) - self.U @ zk
        xp = xp.reshape(rp.shape)
        return z[: self.G], xp, regular

    def inverse_reduced(self) -> np.ndarray:
        """``S⁻¹`` (pseudo-inverse when singular)."""
        z, _ = self.solve_reduced(np.eye(len(self.S)))
        return z

    def point_blocks(self, Sinv: np.ndarray) -> np.ndarray:
        """(N, P, P): the diagonal blocks ``C_i⁻¹ + U_i S⁻¹ U_iᵀ`` of the inverse."""
        return np.asarray(self.Cinv + np.einsum("npz,zy,nqy->npq", self.U, Sinv, self.U))


class ArrowProblem(Protocol):
    """A least-squares problem with an arrow-structured Jacobian (see :class:`ArrowJacobian`)."""

    @property
    def global_index(self) -> np.ndarray:
        """(G,) positions of the global unknowns in the packed vector."""
        ...

    @property
    def point_index(self) -> np.ndarray:
        """(N, P) positions of each feature's unknowns in the packed vector."""
        ...

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """The residual vector."""
        ...

    def arrow_jacobian(self, x: np.ndarray) -> ArrowJacobian:
        """The Jacobian at ``x``."""
        ...

    def split_residuals(self, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The residual vector as feature rows (N, R) and dense rows (E,)."""
        ...


def _norm(v: np.ndarray) -> float:
    return float(np.sqrt(np.sum(v * v)))


@dataclass
class _Step:
    """``lmpar``: the Levenberg–Marquardt parameter and step for a trust-region radius."""

    J: ArrowJacobian
    diag_g: np.ndarray
    diag_p: np.ndarray
    g_g: np.ndarray
    g_p: np.ndarray

    def _solve(self, par: float) -> tuple[np.ndarray, np.ndarray, ArrowFactor, bool]:
        F = self.J.factor(par * self.diag_g**2, par * self.diag_p**2)
        xg, xp, regular = F.solve(self.g_g, self.g_p)
        return xg, xp, F, regular

    def _qHq(self, F: ArrowFactor, xg: np.ndarray, xp: np.ndarray, dxnorm: float) -> float:
        qg, qp = self.diag_g**2 * xg / dxnorm, self.diag_p**2 * xp / dxnorm
        hg, hp, _ = F.solve(qg, qp)
        return float(qg @ hg + np.sum(qp * hp))

    def __call__(self, delta: float, par: float) -> tuple[float, np.ndarray, np.ndarray]:
        """MINPACK's ``lmpar``: (par, step globals, step features)."""
        dwarf = np.finfo(float).tiny
        xg, xp, F, regular = self._solve(0.0)
        dxnorm = np.hypot(_norm(self.diag_g * xg), _norm(self.diag_p * xp))
        fp = dxnorm - delta
        if fp <= 0.1 * delta:
            return 0.0, -xg, -xp
        parl = 0.0
        if regular:  # a non-positive qᵀH⁻¹q: H is singular to rounding (lmpar's nsing < n)
            t = self._qHq(F, xg, xp, dxnorm)
            parl = fp / delta / t if t > 0 and np.isfinite(t) else 0.0
        gnorm = np.hypot(_norm(self.g_g / self.diag_g), _norm(self.g_p / self.diag_p))
        paru = gnorm / delta
        if paru == 0:
            paru = dwarf / min(delta, 0.1)
        par = min(max(par, parl), paru)
        if par == 0:
            par = gnorm / dxnorm
        for it in range(1, PARAMETER_ITERATIONS + 1):
            if par == 0:
                par = max(dwarf, 0.001 * paru)
            xg, xp, F, _ = self._solve(par)
            dxnorm = np.hypot(_norm(self.diag_g * xg), _norm(self.diag_p * xp))
            previous, fp = fp, dxnorm - delta
            if (
                abs(fp) <= 0.1 * delta
                or (parl == 0 and fp <= previous and previous < 0)
                or it == PARAMETER_ITERATIONS
            ):
                break
            t = self._qHq(F, xg, xp, dxnorm)  # positive for a regular H + par D²
            parc = fp / delta / t if t > 0 and np.isfinite(t) else (par if fp > 0 else -0.5 * par)
            if fp > 0:
                parl = max(parl, par)
            if fp < 0:
                paru = min(paru, par)
            par = max(parl, par + parc)
        return par, -xg, -xp


def levenberg_marquardt(
    problem: ArrowProblem,
    x0: np.ndarray,
    max_nfev: int,
    ftol: float,
    xtol: float,
    gtol: float,
    residuals: Callable[[np.ndarray], np.ndarray] | None = None,
) -> OptimizeResult:
    """MINPACK's ``lmder`` (``x_scale="jac"``) on an arrow-structured problem.

    Returns an ``OptimizeResult`` as ``scipy.optimize.least_squares`` does: ``x``, ``cost``
    (half the sum of squares), ``fun``, ``nfev``, ``njev``, ``status``, ``message``.
    """
    fun = residuals or problem.residuals
    eps = np.finfo(float).eps
    gi, pi = problem.global_index, problem.point_index
    x = np.asarray(x0, dtype=float).copy()
    f = fun(x)
    nfev, njev, it, info = 1, 0, 1, 0
    fnorm = _norm(f)
    par = delta = xnorm = 0.0
    diag_g = diag_p = np.zeros(0)
    while True:
        J = problem.arrow_jacobian(x)
        njev += 1
        ng, np_ = J.column_norms()
        if it == 1:
            diag_g, diag_p = np.where(ng == 0, 1.0, ng), np.where(np_ == 0, 1.0, np_)
            xnorm = np.hypot(_norm(diag_g * x[gi]), _norm(diag_p * x[pi]))
            delta = FACTOR * xnorm or FACTOR
        rows, dense = problem.split_residuals(f)
        g_g, g_p = J.rmatvec(rows, dense)
        gnorm = 0.0
        if fnorm != 0:
            with np.errstate(divide="ignore", invalid="ignore"):
                cos_g = np.where(ng != 0, np.abs(g_g) / (fnorm * ng), 0.0)
                cos_p = np.where(np_ != 0, np.abs(g_p) / (fnorm * np_), 0.0)
            gnorm = float(max(cos_g.max(initial=0.0), cos_p.max(initial=0.0)))
        if gnorm <= gtol:
            info = 4
            break
        diag_g, diag_p = np.maximum(diag_g, ng), np.maximum(diag_p, np_)
        step = _Step(J, diag_g, diag_p, g_g, g_p)
        while True:
            par, sg, sp = step(delta, par)
            pnorm = np.hypot(_norm(diag_g * sg), _norm(diag_p * sp))
            if it == 1:
                delta = min(delta, pnorm)
            x_new = x.copy()
            x_new[gi] += sg
            x_new[pi] += sp
            f_new = fun(x_new)
            nfev += 1
            fnorm1 = _norm(f_new)
            actred = 1.0 - (fnorm1 / fnorm) ** 2 if 0.1 * fnorm1 < fnorm else -1.0
            Jr, Jd = J.matvec(sg, sp)
            temp1 = np.hypot(_norm(Jr), _norm(Jd)) / fnorm
            temp2 = np.sqrt(par) * pnorm / fnorm
            prered = temp1**2 + temp2**2 / 0.5
            dirder = -(temp1**2 + temp2**2)
            ratio = actred / prered if prered != 0 else 0.0
            if ratio <= 0.25:
                temp = 0.5 if actred >= 0 else 0.5 * dirder / (dirder + 0.5 * actred)
                if 0.1 * fnorm1 >= fnorm or temp < 0.1:
                    temp = 0.1
                delta = temp * min(delta, pnorm / 0.1)
                par = par / temp
            elif par == 0 or ratio >= 0.75:
                delta = pnorm / 0.5
                par = 0.5 * par
            if ratio >= 1e-4:
                x, f, fnorm = x_new, f_new, fnorm1
                xnorm = np.hypot(_norm(diag_g * x[gi]), _norm(diag_p * x[pi]))
                it += 1
            reduced = abs(actred) <= ftol and prered <= ftol and 0.5 * ratio <= 1
            if reduced:
                info = 1
            if delta <= xtol * xnorm:
                info = 3 if reduced else 2
            if info:
                break
            if nfev >= max_nfev:
                info = 5
            if abs(actred) <= eps and prered <= eps and 0.5 * ratio <= 1:
                info = 6
            if delta <= eps * xnorm:
                info = 7
            if gnorm <= eps:
                info = 8
            if info or ratio >= 1e-4:
                break
        if info:
            break
    status = _FROM_MINPACK[info]
    return OptimizeResult(
        x=x,
        cost=0.5 * float(f @ f),
        fun=f,
        nfev=nfev,
        njev=njev,
        status=status,
        message=MESSAGES[status],
        success=status > 0,
    )
