"""How far image points are from a rigid motion of a known model: the error of a plan.

A planned waypoint is correct when it is the projection (eq. 1) of a rigid motion of the
feature model. Given the true intrinsics ``K`` and model points (which the method never
sees), the nearest rigid motion is the pose minimising the pixel reprojection error; its
residual is the waypoint's distance from rigidity (0 for an exact plan, docs/pitfalls.md).

The fit is batched over images: a calibrated DLT on ``K^-1``-normalised points starts a
Levenberg–Marquardt on pixel residuals with the analytic Jacobian of the projection (skew
included). Pure numpy: no OpenCV (which ignores skew) and no per-image solver loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vplan_cli.core.geometry import skew

MAX_ITERATIONS = 50
"""Levenberg–Marquardt iterations per start, at most (a handful are used)."""

COST_TOL = 1e-12
"""Stop when a full Gauss–Newton step would lower no image's squared residual by more than
this fraction of it (its minimum is reached to ~1e-12 relative)."""

MAX_PASSES = 64
"""Passes of restarts from the neighbouring images' poses, at most (see fit_rigid_motions)."""


@dataclass(frozen=True)
class RigidFit:
    """The nearest rigid motions of a model to a stack of B images of N points.

    Attributes:
        cTe: (B, 4, 4) fitted poses of the model frame in the camera frame.
        residual_px: (B, N) pixel distance of every point from its fitted projection.
    """

    cTe: np.ndarray
    residual_px: np.ndarray

    @property
    def rms_px(self) -> np.ndarray:
        """(B,) RMS over the points of each image's residual (px)."""
        return np.asarray(np.sqrt(np.mean(self.residual_px**2, axis=1)))


def rodrigues(rotvec: np.ndarray) -> np.ndarray:
    """(B, 3, 3) rotation matrices of (B, 3) rotation vectors."""
    theta = np.linalg.norm(rotvec, axis=1)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(theta) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(theta)) / safe**2)
    S = skew(rotvec)
    return np.asarray(np.eye(3) + a[:, None, None] * S + b[:, None, None] * (S @ S))


def _dlt_poses(
    K: np.ndarray, model: np.ndarray, uv: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Calibrated DLT of every image: (B, 3, 3) rotations and (B, 3) translations.

    The DLT fixes the camera matrix up to sign. The sign putting most points in front of
    the camera (cheirality) is returned first; where ``det(P[:, :3]) > 0`` picks the other
    one (points behind the camera project to the same pixels: pixels cannot tell), that
    pose is returned too: ``(R, t, other, R_other, t_other)`` with ``other`` a (B,) mask.
    """
    x = np.concatenate([uv, np.ones((*uv.shape[:-1], 1))], axis=-1) @ np.linalg.inv(K).T
    x = x[..., :2] / x[..., 2:]
    centre = model.mean(axis=0)
    scale = float(np.sqrt(np.mean(np.sum((model - centre) ** 2, axis=1)))) or 1.0
    Xh = np.c_[(model - centre) / scale, np.ones(len(model))]  # (N, 4), conditioned
    B, N = uv.shape[:2]
    A = np.zeros((B, 2 * N, 12))
    A[:, 0::2, 0:4] = Xh
    A[:, 0::2, 8:12] = -x[..., 0:1] * Xh
    A[:, 1::2, 4:8] = Xh
    A[:, 1::2, 8:12] = -x[..., 1:2] * Xh
    P = np.linalg.svd(A)[2][:, -1].reshape(B, 3, 4)
    depth = np.einsum("bj,nj->bn", P[:, 2], Xh)
    P[np.sum(depth > 0, axis=1) < N / 2] *= -1.0
    other = np.linalg.det(P[:, :, :3]) < 0

    def pose(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        U, s, Vt = np.linalg.svd(P[:, :, :3])
        U[np.linalg.det(U @ Vt) < 0, :, -1] *= -1.0  # the nearest proper rotation
        R = U @ Vt
        t = P[:, :, 3] / s.mean(axis=1, keepdims=True)
        # undo the conditioning: X' = (X - c)/scale  =>  R X' + t = (R X + scale t - R c)/scale
        return R, scale * t - R @ centre

    R, t = pose(P)
    R_other, t_other = pose(-P[other])
    return R, t, other, R_other, t_other


def _residuals(
    K: np.ndarray, model: np.ndarray, uv: np.ndarray, R: np.ndarray, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel residuals (B, N, 2), rotated model points (B, N, 3), camera points (B, N, 3)."""
    RX = model @ R.transpose(0, 2, 1)
    Xc = RX + t[:, None, :]
    w = Xc @ K.T
    return w[..., :2] / w[..., 2:] - uv, RX, Xc


def _levenberg_marquardt(
    K: np.ndarray, model: np.ndarray, uv: np.ndarray, R: np.ndarray, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimise each image's squared pixel residual from the poses ``R``, ``t`` (copied).

    Returns the poses and the (B, N, 2) residuals.
    """
    R, t = R.copy(), t.copy()
    B, N = uv.shape[:2]
    r, RX, Xc = _residuals(K, model, uv, R, t)
    cost = np.sum(r**2, axis=(1, 2))
    lam = np.full(B, 1e-6)
    eye6 = np.eye(6)
    for _ in range(MAX_ITERATIONS):
        # d(u, v)/dXc = (K[:2] - (u, v) K[2]) / w3; dXc/d(omega, t) = [-[R X]x | I] (left update)
        w3 = (Xc @ K[2])[..., None, None]
        uvp = r + uv
        D = (K[:2][None, None] - uvp[..., :, None] * K[2][None, None, None]) / w3  # (B,N,2,3)
        J = np.concatenate([D @ -skew(RX), D], axis=-1).reshape(B, 2 * N, 6)
        JtJ = J.transpose(0, 2, 1) @ J
        g = np.einsum("bki,bk->bi", J, r.reshape(B, -1))
        diag = np.einsum("bii->bi", JtJ)
        A = JtJ + lam[:, None, None] * (diag[:, :, None] * eye6 + 1e-12 * eye6)
        step = -np.linalg.solve(A, g[..., None])[..., 0]
        # what a full Gauss-Newton step would gain: |r|^2 - min |r + J d|^2 = g^T (J^T J)^-1 g
        gn = np.linalg.solve(JtJ + 1e-12 * diag[:, :, None] * eye6, g[..., None])[..., 0]
        flat = np.einsum("bi,bi->b", g, gn) <= COST_TOL * cost
        R_new = rodrigues(step[:, :3]) @ R
        t_new = t + step[:, 3:]
        r_new, RX_new, Xc_new = _residuals(K, model, uv, R_new, t_new)
        cost_new = np.sum(r_new**2, axis=(1, 2))
        better = np.isfinite(cost_new) & (cost_new < cost)
        R[better], t[better], cost[better] = R_new[better], t_new[better], cost_new[better]
        r[better], RX[better], Xc[better] = r_new[better], RX_new[better], Xc_new[better]
        lam = np.where(better, np.maximum(lam / 10.0, 1e-12), lam * 10.0)
        if np.all(flat | (cost < 1e-24) | (lam > 1e12)):
            break
    return R, t, r


def fit_rigid_motions(K: np.ndarray, model: np.ndarray, uv: np.ndarray) -> RigidFit:
    """The pose of ``model`` (N, 3) nearest each of the (B, N, 2) images, with the true ``K``.

    Minimises the pixel reprojection error (eq. 1, skew included) per image, from the DLT
    pose (both of its signs where they are in doubt: the nearest rigid motion of a bad plan
    may put features behind the camera, which pixels cannot tell); then, as long as it
    helps, restarts every image from the poses of its neighbours in the stack (the
    waypoints of a plan are neighbouring poses: a DLT start that fell in another basin,
    which happens for small noisy images, is pulled out of it).
    """
    K = np.asarray(K, dtype=float)
    model = np.asarray(model, dtype=float)
    uv = np.asarray(uv, dtype=float)
    B = len(uv)
    R0, t0, other, R1, t1 = _dlt_poses(K, model, uv)
    R, t, r = _levenberg_marquardt(K, model, uv, R0, t0)
    cost = np.sum(r**2, axis=(1, 2))
    if other.any():  # the DLT's other sign, where its two rules disagree
        R1, t1, r1 = _levenberg_marquardt(K, model, uv[other], R1, t1)
        cost1 = np.sum(r1**2, axis=(1, 2))
        index = np.flatnonzero(other)[cost1 < cost[other]]
        keep = cost1 < cost[other]
        R[index], t[index], r[index], cost[index] = R1[keep], t1[keep], r1[keep], cost1[keep]
    active = np.ones(B, dtype=bool)  # images whose neighbours' poses are new to them
    for _ in range(MAX_PASSES if B > 1 else 0):
        images = np.flatnonzero(active)
        starts = np.r_[np.maximum(images - 1, 0), np.minimum(images + 1, B - 1)]
        targets = np.r_[images, images]
        R2, t2, r2 = _levenberg_marquardt(K, model, uv[targets], R[starts], t[starts])
        cost2 = np.sum(r2**2, axis=(1, 2))
        improved = np.zeros(B, dtype=bool)
        for k in np.argsort(-cost2):  # the lowest cost per image is written last
            b = targets[k]
            if cost2[k] < cost[b] * (1.0 - 1e-9) - 1e-24:
                R[b], t[b], r[b], cost[b] = R2[k], t2[k], r2[k], cost2[k]
                improved[b] = True
        if not improved.any():
            break
        active = np.r_[improved[1:], False] | np.r_[False, improved[:-1]]
    cTe = np.tile(np.eye(4), (B, 1, 1))
    cTe[:, :3, :3], cTe[:, :3, 3] = R, t
    return RigidFit(cTe=cTe, residual_px=np.linalg.norm(r, axis=-1))


def distance_from_rigid_motion(
    K: np.ndarray, model: np.ndarray, uv: np.ndarray
) -> tuple[float, float]:
    """The error of a planned trajectory against the truth.

    Max and RMS over the (B, N, 2) images of their RMS distance to the nearest rigid motion
    of the true model (px).
    """
    per_image = fit_rigid_motions(K, model, uv).rms_px
    return float(per_image.max()), float(np.sqrt(np.mean(per_image**2)))
