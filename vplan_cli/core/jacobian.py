"""The image Jacobian of the fixed camera (paper §3, eq. 30–44) and its estimate (eq. 46).

Frames: ``b`` the robot base, ``c`` the camera, ``e`` the end-effector. The chain is
``ḟ = J_img J_cst J_s(q) q̇`` (eq. 35–44) where

- ``J_img`` (eq. 35, and the ``v`` rows with ``k2`` where the paper prints ``k1``, docs/pitfalls.md)
  maps the camera-frame twist ``[cV; cΩ]`` to pixel velocities;
- ``J_cst`` (eq. 36) maps a base-frame twist to the camera frame;
- ``J_s(q)`` is the manipulator Jacobian of eq. (38) *as eq. (33) needs it*: eq. (33)
  ``cẊ = cΩ × cX + cV`` takes ``cV`` as the velocity of the body point at the camera
  origin, so eq. (36) transforms a twist referred to the base origin. roboticstoolbox's
  ``jacob0`` (like Corke's 1996 toolbox) gives the velocity of the end-effector origin
  ``v_e``; the base-origin twist is ``[v_e + [bt_e]× ω; ω]`` (:func:`spatial_jacobian`).
  With ``jacob0`` fed straight into eq. (36) the chain is wrong by ``ω × bt_e``.

:class:`FeatureJacobian` evaluates the whole chain for all N points at once; the
per-equation functions below it are the literal transcription (used by tests).
"""

from __future__ import annotations

from enum import StrEnum

import numpy as np

from vplan_cli.core.geometry import homogeneous, invert, rotation_matrix, skew
from vplan_cli.core.lens import Lens

_SKEW_BASIS = skew(np.eye(3))
"""``[e_l]×`` for l = 0, 1, 2: ``[a]× = Σ_l a_l [e_l]×``."""


def interaction_rows(K: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """``k1ᵀ - u_i k3ᵀ`` and ``k2ᵀ - v_i k3ᵀ`` (eq. 32 and its v twin), interleaved: (2N, 3)."""
    rows = np.empty((2 * len(uv), 3))
    rows[0::2] = K[0] - uv[:, :1] * K[2]
    rows[1::2] = K[1] - uv[:, 1:] * K[2]
    return rows


def image_jacobian(K: np.ndarray, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
    """``J_img`` of eq. (35) for every point, rows ``u0, v0, u1, v1, ...``: (2N, 6).

    ``J_img,u_i = [(k1ᵀ - u_i k3ᵀ)/z_i, -(k1ᵀ - u_i k3ᵀ)[K⁻¹p_i]×]``; the ``v`` rows use
    ``k2`` (the paper's ``J_img,v`` repeats ``k1``: a typo). Columns act on ``[cV; cΩ]``.
    """
    rows = interaction_rows(K, uv)
    m = homogeneous(uv) @ np.linalg.inv(K).T
    J = np.empty((len(rows), 6))
    J[:, :3] = rows / np.repeat(z, 2)[:, None]
    J[:, 3:] = -np.einsum("ri,rij->rj", rows, skew(np.repeat(m, 2, axis=0)))
    return J


def twist_transform(cTb: np.ndarray) -> np.ndarray:
    """``J_cst = [[cR_b, [ct_b]× cR_b], [0, cR_b]]`` of eq. (36): (6, 6)."""
    R, t = cTb[:3, :3], cTb[:3, 3]
    J = np.zeros((6, 6))
    J[:3, :3] = R
    J[:3, 3:] = skew(t) @ R
    J[3:, 3:] = R
    return J


def spatial_jacobian(J0: np.ndarray, bt_e: np.ndarray) -> np.ndarray:
    """The base-origin twist Jacobian ``[[I, [bt_e]×], [0, I]] J0`` from ``jacob0``'s ``J0``.

    ``J0`` gives the velocity ``v_e`` of the end-effector origin at ``bt_e``; eq. (33)/(36)
    need the velocity of the body point at the base origin, ``v_e - ω × bt_e``.
    """
    Js = J0.copy()
    Js[:3] += skew(bt_e) @ J0[3:]
    return Js


def feature_jacobian_literal(
    K: np.ndarray, cTb: np.ndarray, uv: np.ndarray, z: np.ndarray, J0: np.ndarray, bt_e: np.ndarray
) -> np.ndarray:
    """``J = J_img J_cst J_s(q)`` of eq. (40), (42)–(44), product by product: (2N, n)."""
    return np.asarray(image_jacobian(K, uv, z) @ twist_transform(cTb) @ spatial_jacobian(J0, bt_e))


class FeatureJacobian:
    """The overall image Jacobian ``J(p, z, q)`` of eq. (44), vectorised over all points.

        Built once per camera model (true, or estimated ``K̂, ĉT_b`` for eq. 46); each call
        takes the current pixels, the (true or estimated) depths and the manipulator
        Jacobian. Algebraically the same as :func:`feature_jacobian_literal`, regrouped so
        that one evaluation is two small matrix products and a few element-wise ops.

        With ``a_r = k_r - u_r k3`` (eq. 32), ``[v; ω] = J0 q̇`` (end-effector origin
        velocity) and ``ct_e`` the end-effector origin in the camera frame, eq. (33)–(38) give
        ``z_i ṙ_i = a_rᵀ cẊ_i`` with ``cẊ_i = cR_b v + (cR_b ω) × (cX_i - ct_e)`` and
    ``cX_i = z_i K⁻¹p_i``, for a pixel coordinate ``r_i``.
        Each of ``k1ᵀ cR_b(...)``, ``k2ᵀ cR_b(...)``, ``k3ᵀ cR_b(...)`` is linear in
        ``[z_i p_iᵀ, 1]``: ``[z_i p_iᵀ, 1] Ψ_r`` with
        ``Ψ_r = [[K⁻ᵀ[k_r]× cR_b J0_ω], [k_rᵀ cR_b J0_v - ct_eᵀ [k_r]× cR_b J0_ω]]`` (4 x n),
        and ``J_u = (α - u γ)/z``, ``J_v = (β - v γ)/z`` with ``α, β, γ`` from ``Ψ_1, Ψ_2, Ψ_3``.
        The three ``Ψ_r`` are one product of a (12, 6) matrix with ``J0``; only its last
        three rows depend on ``ct_e`` (updated in place: an instance is not thread-safe).
    """

    def __init__(self, K: np.ndarray, cTb: np.ndarray) -> None:
        self.K = np.asarray(K, dtype=float)
        self.cTb = np.asarray(cTb, dtype=float)
        R = self.cTb[:3, :3]
        K_inv = np.linalg.inv(self.K)
        skR = np.stack([skew(k) @ R for k in self.K])  # [k_r]× cR_b, (3, 3, 3)
        C = np.zeros((4, 3, 6))  # row (j, r) of the product, j < 3: K⁻ᵀ [k_r]× R
        C[:3, :, 3:] = np.einsum("lj,rlc->jrc", K_inv, skR)
        C[3, :, :3] = self.K @ R
        self._C = C.reshape(12, 6)  # rows 9..11, columns 3..5 are filled per call
        self._last3 = self._C[9:, 3:]
        self._neg_skR = -skR.transpose(1, 0, 2).reshape(3, 9)  # c @ this = [-cᵀ[k_r]× R]_r
        self._cTb34 = self.cTb[:3].copy()

    @classmethod
    def from_pose(cls, K: np.ndarray, bTc: np.ndarray) -> FeatureJacobian:
        """From the camera pose in the base frame, ``bT_c`` (as scene files hold it)."""
        return cls(K, invert(bTc))

    def __call__(
        self, uv: np.ndarray, z: np.ndarray, J0: np.ndarray, bT_e: np.ndarray
    ) -> np.ndarray:
        """``J(p, z, q)``: (2N, n), rows ``u0, v0, u1, v1, ...``.

        Args:
            uv: (N, 2) current pixels.
            z: (N,) depths ``z_i = k3ᵀ cX_i`` (true, or estimated for eq. 46).
            J0: (6, n) ``jacob0(q)``: end-effector origin velocity and ω, base frame.
            bT_e: (4, 4) end-effector pose (only its origin is used).
        """
        p1z = np.empty((len(z), 4))
        p1z[:, :2] = uv
        p1z[:, 2] = 1.0
        p1z[:, 3] = 1.0 / z
        return self.evaluate(p1z, J0, bT_e)

    def evaluate(self, p1z: np.ndarray, J0: np.ndarray, bT_e: np.ndarray) -> np.ndarray:
        """As :meth:`__call__`, given ``p1z = [u_i, v_i, 1, 1/z_i]`` (N, 4).

        ``[z_i p_iᵀ, 1] Ψ_r / z_i = p1z_i Ψ_r``. With the true depths ``p1z`` is the
        projection ``[K cX_i; 1]`` divided by its third row, which the servo loop has
        at hand.
        """
        N, n = len(p1z), J0.shape[1]
        c = self._cTb34 @ bT_e[:, 3]
        self._last3[...] = (c @ self._neg_skR).reshape(3, 3)
        abg = (p1z @ (self._C @ J0).reshape(4, 3 * n)).reshape(N, 3, n)
        J: np.ndarray = abg[:, :2] - p1z[:, :2, None] * abg[:, 2:]
        return J.reshape(2 * N, n)


class JacobianSource(StrEnum):
    """Which Jacobian the controller uses: the true J (eq. 45) or an estimate (eq. 46)."""

    true = "true"
    estimated = "estimated"


class DepthSource(StrEnum):
    """The depths ``ẑ`` of the estimated Jacobian (eq. 46).

    ``planned``: the trajectory's scaled depths times the depth scale; ``constant``: that
    scale for every feature; ``true``: the plant's current depths.
    """

    true = "true"
    planned = "planned"
    constant = "constant"


def depth_scale(bTc_hat: np.ndarray, bTe: np.ndarray) -> float:
    """Metres per unit of the plan's scaled depths (mean initial depth 1) for eq. (46).

    The plan knows depths up to scale only; the metric scale is the depth of the
    end-effector origin ``bTe`` in the estimated camera ``bT̂_c`` (no calibration of the
    features needed). Not positive when that camera sees the end-effector behind it.
    """
    return float((invert(bTc_hat) @ bTe)[2, 3])


def through_lens(J: np.ndarray, lens: Lens, uv: np.ndarray) -> np.ndarray:
    """The image Jacobian of the real (distorted) pixels: ``∂p_d/∂p · J`` for every point.

    ``J`` (2N, n) is the pinhole Jacobian (eq. 44) at the ideal pixels ``uv`` (N, 2); each
    point's pair of rows is multiplied by the lens's 2x2 Jacobian there
    (:meth:`Lens.pixel_jacobian`, ``A J_d A⁻¹``, ``A`` the affine part of ``K``).
    """
    N = len(uv)
    Jp = J.reshape(N, 2, -1)
    out: np.ndarray = np.einsum("nij,njk->nik", lens.pixel_jacobian(uv), Jp)
    return out.reshape(2 * N, -1)


def perturbed_intrinsics(K: np.ndarray, rel: float) -> np.ndarray:
    """``K̂`` for eq. (46): focal lengths and skew times ``1 + rel``, principal point ``1 - rel``."""
    Kh = np.asarray(K, dtype=float).copy()
    Kh[0, 0] *= 1.0 + rel
    Kh[1, 1] *= 1.0 + rel
    Kh[0, 1] *= 1.0 + rel
    Kh[0, 2] *= 1.0 - rel
    Kh[1, 2] *= 1.0 - rel
    return Kh


POSE_ERROR_AXIS = np.array([1.0, -2.0, 3.0]) / np.sqrt(14.0)
"""Fixed, generic direction of the camera-pose errors of :func:`perturbed_pose`."""


def perturbed_pose(bTc: np.ndarray, angle_rad: float, offset_m: float) -> np.ndarray:
    """``bT̂_c`` for eq. (46): the camera pose with a calibration error.

    Rotated by ``angle_rad`` about, and shifted ``offset_m`` along, the fixed direction
    :data:`POSE_ERROR_AXIS` (base frame).
    """
    T = np.asarray(bTc, dtype=float).copy()
    T[:3, :3] = rotation_matrix(POSE_ERROR_AXIS * angle_rad) @ T[:3, :3]
    T[:3, 3] = T[:3, 3] + POSE_ERROR_AXIS * offset_m
    return T
