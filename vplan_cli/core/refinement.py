"""Maximum-likelihood refinement of the projective reconstruction over the rigid model.

The linear steps of §2.1–2.3 fit every image on its own, by algebraic SVD fits;
under pixel noise they are badly conditioned (docs/pitfalls.md, Noise). Here all images
are fitted at once by the rigid model they come from, minimising the pixel
reprojection error (maximum likelihood under isotropic Gaussian pixel noise):

- ``w_i = M Y_i`` with ``M = K cR0`` taken upper triangular with ``M33 = 1`` (the
  RQ gauge: ``Y_i`` are then the features in a camera-aligned frame, eq. 8);
- translated: ``M (Y_i + t̄)`` (§2.1);
- rotated, rotated2: ``M (R_r (Y_i - o) + o)``, ``o`` the end-effector origin (§2.2);
- desired: ``M (R Y_i + b)`` with ``b = (I - R) o + t`` (§2.3; ``o`` and ``t`` enter
  the desired image only through ``b``).

Gauges: the metric scale (fixed by ``mean(Y_3) = 1``, i.e. ``mean(z0) = 1``); with a
single learning rotation, the position of ``o`` along its axis (the paper's κ, fixed
at its initial value); with no learning rotation, ``o`` does not enter at all and
``M`` keeps a one-parameter freedom (a stretch along the axis of ``R``) that leaves
every image and the plan unchanged. The first two are fixed by residual rows that
the data never oppose (zero at the optimum); the last is left to the damping of
Levenberg–Marquardt (MINPACK, analytic Jacobian).

The start is built from the linear solution: the absolute conic ``ω = M M^T`` from
``G ω G^T = ω`` for the projective rotations (``G01``, ``G0r``, ``G0r2``), ``Y = M^-1 w0``,
each motion aligned onto the linear depths or resected (see :func:`initial_model`).

The result is returned as the parameters of eq. (10) for the same centre, so
``vplan plan`` uses it unchanged: ``G01 = M R M^-1``, ``g0 = M c``, ``g01 = M (R c + b - c)``.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, replace
from itertools import combinations

import numpy as np
from scipy.optimize import OptimizeResult
from scipy.spatial.transform import Rotation

from vplan_cli.core.geometry import (
    homogeneous,
    homography_residual_px,
    normalising_similarity,
    rotation_angle_from_eigenvalues,
    rotation_matrix,
    skew,
)
from vplan_cli.core.memory import check_memory
from vplan_cli.core.planning import (
    GLOBAL_PLAN_PARAMETERS,
    PlanCovariance,
)
from vplan_cli.core.reconstruction import (
    COPLANAR_RESIDUAL_RATIO,
    COPLANAR_TOL,
    MIN_AXES_ANGLE_DEG,
    MIN_ROTATION_DEG,
    MIN_SIGNAL_TO_RESIDUAL,
    Center,
    LinearFit,
    ProjectiveReconstruction,
    RotationEstimate,
    checked_images,
    projective_motion,
    reconstruct,
    required_roles,
    virtual_image_point,
)
from vplan_cli.core.roles import ROLES, ROTATION_ROLES
from vplan_cli.core.schur import ArrowFactor, ArrowJacobian, levenberg_marquardt
from vplan_cli.errors import (
    ConditioningError,
    DegenerateGeometryError,
    InputError,
    Remedy,
    StageError,
)

LEARNING_ROLES = ROLES

MAX_EVALUATIONS = 5000
"""Residual evaluations allowed to Levenberg–Marquardt before the refinement counts as failed."""

TOLERANCE = 1e-10
"""``ftol``, ``xtol`` and ``gtol`` of Levenberg–Marquardt (MINPACK's meaning, core/schur.py)."""

GAUGE_WEIGHT = 1e3
"""Weight of the gauge rows (they are zero at the optimum; the weight only conditions)."""

MIN_CONIC_EIGENVALUE = 1e-9
"""Smallest eigenvalue, relative to the largest, of an acceptable absolute conic ``M M^T``."""

BEHIND_PENALTY = 1e3
"""Error (normalised units) counted for a point behind the camera when initial models compete."""

CONIC_CLIP = 1e-3
"""An indefinite conic has its eigenvalues raised to this fraction of the largest."""


@dataclass(frozen=True)
class RigidModel:
    """The rigid model of the learning images, in Hartley-normalised w-space (``T w``).

    Attributes:
        M: upper triangular, ``M33 = 1``: ``T K cR0`` up to the gauges.
        Y: (N, 3) features in the camera-aligned frame, ``mean(Y_3) = 1``.
        translation: ``t̄``, the learning translation.
        R: rotation from the initial to the desired pose, camera-aligned frame.
        b: ``(I - R) o + t``, so that the desired features are ``R Y + b``.
        origin: ``o``, the end-effector origin (None without a learning rotation).
        rotations: ``R_r`` of each learning rotation, by role.
    """

    M: np.ndarray
    Y: np.ndarray
    translation: np.ndarray
    R: np.ndarray
    b: np.ndarray
    origin: np.ndarray | None
    rotations: dict[str, np.ndarray]

    def points(self, role: str) -> np.ndarray:
        """(N, 3) features of one image in the camera-aligned frame."""
        if role == "initial":
            return self.Y
        if role == "translated":
            return np.asarray(self.Y + self.translation)
        if role == "desired":
            return np.asarray(self.Y @ self.R.T + self.b)
        assert self.origin is not None
        R = self.rotations[role]
        return np.asarray((self.Y - self.origin) @ R.T + self.origin)

    def w(self, role: str) -> np.ndarray:
        """(N, 3) scaled image points ``z p`` of one image (normalised w-space)."""
        return np.asarray(self.points(role) @ self.M.T)


# --------------------------------------------------------------------------- initialisation


def usable_images(
    images: dict[str, dict[int, tuple[float, float]]], ids: np.ndarray
) -> dict[str, np.ndarray]:
    """The learning images that show exactly ``ids``, as (N, 2) pixels in ids order.

    Images of other roles or with other ids are left out (the linear reconstruction
    did not need them either).
    """
    wanted = set(ids.tolist())
    return {
        role: np.array([images[role][i] for i in ids], dtype=float)
        for role in LEARNING_ROLES
        if role in images and set(images[role]) == wanted
    }


def _symmetric_basis() -> list[np.ndarray]:
    """The six unit symmetric 3x3 matrices, in ``triu_indices`` order."""
    iu = np.triu_indices(3)
    basis = []
    for k in range(6):
        E = np.zeros((3, 3))
        E[iu[0][k], iu[1][k]] = E[iu[1][k], iu[0][k]] = 1.0
        basis.append(E)
    return basis


_SYMMETRIC_BASIS = _symmetric_basis()


def _conic_constraints(G: np.ndarray) -> np.ndarray:
    """(6, 6) linear map of ``ω``'s six entries to the upper triangle of ``G ω G^T - ω``."""
    iu = np.triu_indices(3)
    return np.column_stack([(G @ E @ G.T - E)[iu] for E in _SYMMETRIC_BASIS])


def _symmetric(v: np.ndarray) -> np.ndarray:
    """The symmetric 3x3 matrix with the six entries ``v`` (``triu_indices`` order)."""
    out: np.ndarray = sum(
        (c * E for c, E in zip(v, _SYMMETRIC_BASIS, strict=True)), np.zeros((3, 3))
    )
    return out


def absolute_conic(Gs: list[np.ndarray]) -> np.ndarray:
    """``ω = M M^T`` from ``G ω G^T = ω`` for every projective rotation ``G = M R M^-1``.

    Each ``G`` gives linear equations in the six entries of ``ω``; one rotation leaves a
    two-dimensional solution space (``M M^T`` and ``M r r^T M^T``, ``r`` its axis), two
    rotations about different axes fix ``ω`` up to scale. Of the solutions (the least
    singular pair when under-determined or when noise makes the null vector indefinite)
    the best-conditioned positive definite one is returned.

    Raises:
        DegenerateGeometryError: no positive definite solution.
    """
    A = np.vstack([_conic_constraints(G) for G in Gs])
    _, _, Vt = np.linalg.svd(A)
    sym = _symmetric

    def conditioning(omega: np.ndarray) -> float:
        lam = np.linalg.eigvalsh(omega)
        return float(lam[0] / np.abs(lam).max())

    candidates: list[np.ndarray] = []
    if len(Gs) >= 2:
        omega = sym(Vt[-1])
        candidates.append(omega if np.trace(omega) > 0 else -omega)
    if not candidates or conditioning(candidates[0]) < MIN_CONIC_EIGENVALUE:
        angles = np.linspace(0.0, 2 * np.pi, 1440, endpoint=False)
        candidates.extend(sym(np.cos(a) * Vt[-1] + np.sin(a) * Vt[-2]) for a in angles)
    best = max(candidates, key=conditioning)
    if conditioning(best) < MIN_CONIC_EIGENVALUE:
        # noise made every solution indefinite: the nearest positive definite matrix
        lam, V = np.linalg.eigh(best)
        if lam[-1] <= 0:
            msg = (
                "the learning motions do not fit one camera (no positive definite absolute "
                "conic from the projective rotations); the linear reconstruction is too far off "
                "to refine"
            )
            raise DegenerateGeometryError(msg)
        best = (V * np.maximum(lam, CONIC_CLIP * lam[-1])) @ V.T
    return np.asarray(best)


def conic_pencil(G: np.ndarray, samples: int = 36) -> list[np.ndarray]:
    """Positive definite members of the pencil of conics ``ω`` with ``G ω G^T = ω`` (one rotation).

    Used as candidate cameras when the projective rotations disagree (one of them
    badly estimated): each is judged by the reprojection of the rigid model it gives.
    """
    Vt = np.linalg.svd(_conic_constraints(G))[2]
    return _definite_pencil(Vt[-1], Vt[-2], samples)


def _definite_pencil(v1: np.ndarray, v2: np.ndarray, samples: int) -> list[np.ndarray]:
    """The positive definite conics among ``samples`` of ``cos(a) v1 + sin(a) v2``."""
    out = []
    for a in np.linspace(0.0, 2 * np.pi, samples, endpoint=False):
        omega = _symmetric(np.cos(a) * v1 + np.sin(a) * v2)
        lam = np.linalg.eigvalsh(omega)
        if lam[0] > MIN_CONIC_EIGENVALUE * lam[-1] > 0:
            out.append(omega)
    return out


def upper_triangular_factor(omega: np.ndarray) -> np.ndarray:
    """The upper triangular ``M`` with ``M M^T ∝ ω`` and ``M33 = 1`` (positive diagonal)."""
    P = np.eye(3)[::-1]
    L = np.linalg.cholesky(P @ omega @ P)
    M = P @ L @ P
    return np.asarray(M / M[2, 2])


def _cross_lstsq(p: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The ``g`` minimising ``Σ |p_i × (w_i + g)|²``: a common offset between two images."""
    S = skew(p)
    A = S.reshape(-1, 3)
    rhs = -np.einsum("nij,nj->ni", S, w).reshape(-1)
    return np.asarray(np.linalg.lstsq(A, rhs, rcond=None)[0])


def rigid_alignment(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rotation ``R`` and offset ``c`` minimising ``Σ |R A_i + c - B_i|²`` (Kabsch)."""
    a, b = A.mean(axis=0), B.mean(axis=0)
    U, _, Vt = np.linalg.svd((B - b).T @ (A - a))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    return R, b - R @ a


def resection(M: np.ndarray, Y: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pose ``R, c`` with ``p ~ M (R Y + c)``: calibrated DLT on ``M^-1 p``, orthonormalised.

    Args:
        M: the current camera (normalised w-space).
        Y: (N, 3) model points.
        p: (N, 3) their homogeneous image.
    """
    x = p @ np.linalg.inv(M).T
    x = x[:, :2] / x[:, 2:3]
    centre = Y.mean(axis=0)
    spread = float(np.linalg.norm(Y - centre, axis=1).mean())
    Yc = np.c_[(Y - centre) / spread, np.ones(len(Y))]
    A = np.zeros((2 * len(Y), 12))
    A[0::2, 0:4], A[0::2, 8:12] = Yc, -x[:, :1] * Yc
    A[1::2, 4:8], A[1::2, 8:12] = Yc, -x[:, 1:] * Yc
    P = np.linalg.svd(A, full_matrices=False)[2][-1].reshape(3, 4)
    if np.linalg.det(P[:, :3]) < 0:
        P = -P
    U, sv, Vt = np.linalg.svd(P[:, :3])
    R = U @ Vt
    c = P[:, 3] / sv.mean() * spread
    return R, c - R @ centre


def _reprojection_rms(M: np.ndarray, X: np.ndarray, p: np.ndarray) -> float:
    """RMS distance (normalised units) between the projections of ``M X`` and ``p``.

    A point behind the camera counts as ``BEHIND_PENALTY`` away, so that poor
    candidates still compare.
    """
    w = X @ M.T
    with np.errstate(all="ignore"):
        err = np.sum((w[:, :2] / w[:, 2:3] - p[:, :2]) ** 2, axis=1)
    err = np.where((w[:, 2] > 0) & np.isfinite(err), err, BEHIND_PENALTY**2)
    return float(np.sqrt(np.mean(err)))


def _initial_pose(
    M: np.ndarray, Y: np.ndarray, p: np.ndarray, z: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The better of two rigid motions of ``Y`` into an image.

    Aligned onto the linear depths ``M^-1 z p`` (eq. 23/24), or resected from the image alone
    (when the linear fit is poor).
    """
    candidates = [rigid_alignment(Y, (z[:, None] * p) @ np.linalg.inv(M).T), resection(M, Y, p)]
    return min(candidates, key=lambda Rc: _reprojection_rms(M, Y @ Rc[0].T + Rc[1], p))


def initial_model(px: dict[str, np.ndarray], rec: ProjectiveReconstruction) -> RigidModel:
    """The rigid model nearest the linear reconstruction (normalised w-space).

    ``ω = M M^T`` from the projective rotations (all of them, and each pair when there
    are three: the camera whose model reprojects best is kept), ``M`` its triangular
    factor, ``Y = M^-1 w0``; each motion is the rigid alignment of ``Y`` onto the
    camera-aligned points ``M^-1 z p`` of its image (depths of eq. 23/24) or, when
    that reprojects worse, the pose resected from the image alone; ``o`` is the
    least-squares solution of ``(I - R_r) o = c_r`` (least norm with one rotation).
    Aligning the clouds keeps the images close where orthonormalising ``M^-1 G M``
    alone would not.

    Raises:
        DegenerateGeometryError: the linear solution fits no camera.
    """
    T = rec.normalisation
    T_inv = np.linalg.inv(T)
    p = {role: homogeneous(uv) @ T.T for role, uv in px.items()}
    w0 = rec.initial_depths[:, None] * p["initial"]
    G01 = T @ rec.G01 @ T_inv
    motions: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for role in ROTATION_ROLES:
        if role not in px:
            continue
        if role in rec.rotations:
            est = rec.rotations[role]
            motions[role] = (est.G, est.depths)
        else:
            try:
                motion = projective_motion(w0, p[role], role)
            except DegenerateGeometryError:
                continue
            motions[role] = (motion.G, motion.z)
    Gs = [G01, *(G for G, _ in motions.values())]
    subsets = [Gs] + ([list(pair) for pair in combinations(Gs, 2)] if len(Gs) > 2 else [])
    conics = []
    for subset in subsets:
        try:
            conics.append(absolute_conic(subset))
        except DegenerateGeometryError:
            continue
    if len(Gs) > 1:  # one projective rotation alone leaves a pencil of conics: sample it
        conics.extend(omega for G in Gs for omega in conic_pencil(G))
    models = []
    for omega in conics:
        try:
            M = upper_triangular_factor(omega)
        except np.linalg.LinAlgError:
            continue
        models.append(_model_for_camera(M, w0, p, rec.desired_depths, motions))
    if not models:
        msg = (
            "the learning motions do not fit one camera (no positive definite absolute conic "
            "from the projective rotations); the linear reconstruction is too far off to refine"
        )
        raise DegenerateGeometryError(msg)
    return min(models, key=lambda model: _model_rms(model, p))


def _model_rms(model: RigidModel, p: dict[str, np.ndarray]) -> float:
    """Reprojection RMS (normalised units) of a model over the images it explains."""
    roles = [r for r in p if r not in ROTATION_ROLES or r in model.rotations]
    return float(
        np.sqrt(np.mean([_reprojection_rms(model.M, model.points(r), p[r]) ** 2 for r in roles]))
    )


def _model_for_camera(
    M: np.ndarray,
    w0: np.ndarray,
    p: dict[str, np.ndarray],
    desired_depths: np.ndarray,
    motions: dict[str, tuple[np.ndarray, np.ndarray]],
) -> RigidModel:
    """The structure and motions of the rigid model for one camera ``M`` (see initial_model)."""
    M_inv = np.linalg.inv(M)
    Y = w0 @ M_inv.T
    R, b = _initial_pose(M, Y, p["desired"], desired_depths)
    origin = None
    rotations: dict[str, np.ndarray] = {}
    offsets = []
    for role, (_, z) in motions.items():
        rotations[role], c = _initial_pose(M, Y, p[role], z)
        offsets.append(c)
    if rotations:
        A = np.vstack([np.eye(3) - Rr for Rr in rotations.values()])
        origin = np.linalg.lstsq(A, np.concatenate(offsets), rcond=1e-8)[0]  # least norm: κ
    return RigidModel(
        M=M,
        Y=Y,
        translation=M_inv @ _cross_lstsq(p["translated"], w0),
        R=R,
        b=b,
        origin=origin,
        rotations=rotations,
    )


# --------------------------------------------------------------------------- the affine start

AFFINE_DISTANCES = (3.0, 6.0, 12.0, 25.0, 50.0, 100.0, 200.0)
"""Candidate distances of the features' centroid, in units of their RMS radius (affine start)."""

CONIC_SAMPLES = 24
"""Members of the least-singular pencil tried when the metric constraints are noisy."""


def _upper_cholesky_2(S: np.ndarray) -> np.ndarray:
    """The upper triangular ``L`` (positive diagonal) with ``L L^T = S`` (2x2)."""
    c = float(np.sqrt(S[1, 1]))
    b = S[0, 1] / c
    a = float(np.sqrt(max(S[0, 0] - b * b, 1e-300)))
    return np.array([[a, b], [0.0, c]])


def _rotation_from_rows(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """The rotation ``R`` nearest ``A R = B`` for two 2x3 affine cameras (rows and their cross)."""
    a = np.vstack([A, np.cross(A[0], A[1])])
    b = np.vstack([B, np.cross(B[0], B[1])])
    Rt = b.T @ np.linalg.inv(a.T)  # R^T a_k = b_k
    U, _, Vt = np.linalg.svd(Rt.T)
    R = U @ Vt
    if np.linalg.det(R) < 0:
        R = U @ np.diag([1.0, 1.0, -1.0]) @ Vt
    return np.asarray(R)


def _metric_constraints(Mhat: dict[str, np.ndarray], reference: str) -> np.ndarray:
    """Rows linear in ``Ω``'s six entries: ``M_f Ω M_f^T = M_0 Ω M_0^T`` (one fixed camera)."""
    iu = np.triu_indices(2)
    rows = []
    A0 = Mhat[reference]
    for role, Af in Mhat.items():
        if role in (reference, "translated"):
            continue
        rows.append(
            np.column_stack([(Af @ E @ Af.T - A0 @ E @ A0.T)[iu] for E in _SYMMETRIC_BASIS])
        )
    return np.vstack(rows) if rows else np.zeros((0, 6))


def _metric_conics(Mhat: dict[str, np.ndarray]) -> list[np.ndarray]:
    """Positive definite ``Ω = Q Q^T`` that make every image's affine camera one camera."""
    C = _metric_constraints(Mhat, "initial")
    if len(C) == 0:
        return []
    norms = np.linalg.norm(C, axis=1, keepdims=True)
    C = C[norms[:, 0] > 0] / norms[norms[:, 0] > 0]  # an image equal to the reference: no row
    if len(C) == 0:
        return []
    Vt = np.linalg.svd(np.vstack([C, np.zeros((max(0, 6 - len(C)), 6))]))[2]
    out = []
    for v in [Vt[-1], -Vt[-1]]:
        omega = _symmetric(v)
        if np.linalg.eigvalsh(omega)[0] > 0:
            out.append(omega)
    return out or _definite_pencil(Vt[-1], Vt[-2], CONIC_SAMPLES)


def _cross_solve(x: np.ndarray, A: np.ndarray, c: np.ndarray) -> np.ndarray:
    """The ``y`` minimising ``Σ |x_i × (A y + c_i)|²`` (x unit rays, A 3x3 or (N,3,3))."""
    S = skew(x)
    lhs = (S @ A).reshape(-1, A.shape[-1])
    rhs = -np.einsum("nij,nj->ni", S, c).reshape(-1)
    return np.asarray(np.linalg.lstsq(lhs, rhs, rcond=1e-10)[0])


def affine_models(p: dict[str, np.ndarray]) -> list[RigidModel]:
    """Candidate rigid models from an affine factorisation of every learning image.

    The centred images stack into a rank-3 matrix ``[A R_f] S`` (Tomasi–Kanade); the
    camera is fixed, so every image's affine camera ``A R_f`` has the same row Gram matrix
    ``A A^T``, which fixes the metric shape ``S`` and the rotations ``R_f``. Perspective
    is then put back with the features' centroid on the optical axis at several distances
    (and both depth orderings, the affine Necker ambiguity); translations and the
    rotation centre follow linearly from the rays. Needs no depth sign and no linear step.

    Args:
        p: per role, (N, 3) normalised homogeneous image points.
    """
    roles: list[str] = [r for r in LEARNING_ROLES if r in p]
    uv = {r: p[r][:, :2] / p[r][:, 2:3] for r in roles}
    W = np.vstack([(uv[r] - uv[r].mean(axis=0)).T for r in roles])
    U_, s, Vt = np.linalg.svd(W, full_matrices=False)
    Mstack = U_[:, :3] * np.sqrt(s[:3])
    Shat = np.sqrt(s[:3])[:, None] * Vt[:3]
    Mhat = {r: Mstack[2 * k : 2 * k + 2] for k, r in enumerate(roles)}
    models = []
    centre = uv["initial"].mean(axis=0)
    for omega in _metric_conics(Mhat):
        try:
            Q = np.linalg.cholesky(omega)
        except np.linalg.LinAlgError:
            continue
        S = np.linalg.solve(Q, Shat).T  # (N, 3), centred
        A = Mhat["initial"] @ Q
        radius = float(np.sqrt(np.mean(np.sum(S**2, axis=1))))
        S, A = S / radius, A * radius
        rot = {r: _rotation_from_rows(A, Mhat[r] @ Q * radius) for r in roles}
        L = _upper_cholesky_2(A @ A.T)
        U2 = np.linalg.solve(L, A)
        U = np.vstack([U2, np.cross(U2[0], U2[1])])
        U, _, V2 = np.linalg.svd(U)
        U = U @ V2
        for flip in (1.0, -1.0):
            D = np.diag([1.0, 1.0, flip])
            F = D @ U
            rotations = {r: F @ R @ F.T for r, R in rot.items()}
            for Z in AFFINE_DISTANCES:
                M = np.eye(3)
                M[:2, :2] = Z * L
                M[:2, 2] = centre
                Y = S @ F.T + np.array([0.0, 0.0, Z])
                models.append(_affine_model(M, Y, p, rotations))
    return models


def _affine_model(
    M: np.ndarray, Y: np.ndarray, p: dict[str, np.ndarray], rotations: dict[str, np.ndarray]
) -> RigidModel:
    """A rigid model for a camera, structure and rotations: offsets solved from the rays."""
    M_inv = np.linalg.inv(M)
    rays = {r: p[r] @ M_inv.T for r in p}
    eye = np.eye(3)
    translation = _cross_solve(rays["translated"], eye, Y)
    R = rotations["desired"]
    b = _cross_solve(rays["desired"], eye, Y @ R.T)
    rot_roles = [r for r in ROTATION_ROLES if r in p]
    origin = None
    if rot_roles:
        x = np.vstack([rays[r] for r in rot_roles])
        A = np.concatenate([np.broadcast_to(eye - rotations[r], (len(Y), 3, 3)) for r in rot_roles])
        c = np.vstack([Y @ rotations[r].T for r in rot_roles])
        origin = _cross_solve(x, A, c)
    s = float(Y[:, 2].mean())  # the scale gauge: mean depth 1
    return RigidModel(
        M=M,
        Y=Y / s,
        translation=translation / s,
        R=R,
        b=b / s,
        origin=None if origin is None else origin / s,
        rotations={r: rotations[r] for r in rot_roles},
    )


# --------------------------------------------------------------------------- the problem


def _left_jacobian(phi: np.ndarray) -> np.ndarray:
    """``J_l`` of SO(3): ``d(exp(φ) v) = -[exp(φ) v]x J_l(φ) dφ``."""
    theta = float(np.linalg.norm(phi))
    S = skew(phi)
    if theta < 1e-8:
        return np.asarray(np.eye(3) + 0.5 * S)
    return np.asarray(
        np.eye(3) + (1 - np.cos(theta)) / theta**2 * S + (theta - np.sin(theta)) / theta**3 * S @ S
    )


def _rotvec(R: np.ndarray) -> np.ndarray:
    return np.asarray(Rotation.from_matrix(R).as_rotvec())


class _Problem:
    """Residuals (pixels) and their analytic Jacobian over the packed parameters.

    Parameters: ``M`` (5 entries above and on the diagonal but ``M33``), ``Y`` (3N),
    ``t̄``, ``φ`` of ``R``, ``b``, then when rotation images exist ``o`` and one ``φ_r`` each.
    """

    def __init__(self, px: dict[str, np.ndarray], T: np.ndarray, model: RigidModel) -> None:
        self.roles = tuple(
            role
            for role in LEARNING_ROLES
            if role in px and (role not in ROTATION_ROLES or role in model.rotations)
        )
        self.rot_roles = tuple(role for role in ROTATION_ROLES if role in self.roles)
        self.n = len(px["initial"])
        self.scale = float(T[0, 0])  # normalised units per pixel (T is a similarity)
        self.q = {role: (homogeneous(px[role]) @ T.T)[:, :2] for role in self.roles}
        n = self.n
        self.i_M = np.arange(5)
        self.i_Y = 5 + np.arange(3 * n).reshape(n, 3)
        k = 5 + 3 * n
        self.i_t, self.i_R, self.i_b = (
            np.arange(k, k + 3),
            np.arange(k + 3, k + 6),
            np.arange(k + 6, k + 9),
        )
        k += 9
        self.i_o = np.arange(k, k + 3) if self.rot_roles else np.arange(0)
        k += len(self.i_o)
        self.i_rot = {
            role: np.arange(k + 3 * j, k + 3 * j + 3) for j, role in enumerate(self.rot_roles)
        }
        self.size = k + 3 * len(self.rot_roles)
        # gauges: the scale (RMS radius 1) and, with one rotation, o along its axis
        self.origin0 = model.origin
        self.axis0 = None
        if len(self.rot_roles) == 1:
            phi = _rotvec(model.rotations[self.rot_roles[0]])
            self.axis0 = phi / max(float(np.linalg.norm(phi)), np.finfo(float).tiny)
        self.gauge_rows = 1 + (self.axis0 is not None)

    # packing ---------------------------------------------------------------
    def pack(self, model: RigidModel) -> np.ndarray:
        x = np.zeros(self.size)
        x[self.i_M] = model.M[np.triu_indices(3)][:5]
        x[self.i_Y] = model.Y
        x[self.i_t], x[self.i_R], x[self.i_b] = model.translation, _rotvec(model.R), model.b
        if self.rot_roles:
            assert model.origin is not None
            x[self.i_o] = model.origin
            for role in self.rot_roles:
                x[self.i_rot[role]] = _rotvec(model.rotations[role])
        return x

    def unpack(self, x: np.ndarray) -> RigidModel:
        M = np.eye(3)
        M[np.triu_indices(3)] = np.append(x[self.i_M], 1.0)
        return RigidModel(
            M=M,
            Y=x[self.i_Y].copy(),
            translation=x[self.i_t].copy(),
            R=rotation_matrix(x[self.i_R]),
            b=x[self.i_b].copy(),
            origin=x[self.i_o].copy() if self.rot_roles else None,
            rotations={role: rotation_matrix(x[self.i_rot[role]]) for role in self.rot_roles},
        )

    # residuals -------------------------------------------------------------
    def image_residuals(self, model: RigidModel) -> dict[str, np.ndarray]:
        """Per image, (N, 2) reprojection errors in pixels."""
        out: dict[str, np.ndarray] = {}
        for role in self.roles:
            w = model.w(role)
            out[role] = (w[:, :2] / w[:, 2:3] - self.q[role]) / self.scale
        return out

    def residuals(self, x: np.ndarray) -> np.ndarray:
        model = self.unpack(x)
        parts = [r.ravel() for r in self.image_residuals(model).values()]
        centred = model.Y - model.Y.mean(axis=0)
        gauge = [GAUGE_WEIGHT * (float(np.mean(np.sum(centred**2, axis=1))) - 1.0)]
        if self.axis0 is not None:
            assert model.origin is not None
            assert self.origin0 is not None
            gauge.append(GAUGE_WEIGHT * float(self.axis0 @ (model.origin - self.origin0)))
        return np.concatenate([*parts, gauge])

    # structure (core/schur.py) -----------------------------------------------
    @property
    def extra_index(self) -> np.ndarray:
        """Positions of a subclass's extra camera unknowns (lens terms); none here."""
        return np.arange(0)

    @property
    def global_index(self) -> np.ndarray:
        """Positions of the global unknowns (all but the features' ``Y``), in order."""
        k = 5 + 3 * self.n
        return np.concatenate([self.i_M, np.arange(k, self.size)])

    @property
    def point_index(self) -> np.ndarray:
        """(N, 3) positions of each feature's ``Y``."""
        return self.i_Y

    def split_residuals(self, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The residual vector as per-feature rows (N, 2·images: u, v per image) and gauges."""
        k, n = len(self.roles), self.n
        rows = r[: 2 * n * k].reshape(k, n, 2).transpose(1, 0, 2).reshape(n, 2 * k)
        return rows, r[2 * n * k :]

    def point_derivatives(
        self, x: np.ndarray, M: np.ndarray, X: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``∂r/∂M`` (N, 2, 5), ``∂r/∂X`` (N, 2, 3) and ``∂r/∂extra`` (N, 2, e) of one image.

        ``extra``: a subclass's further camera unknowns (:attr:`extra_index`; lens terms,
        core/lens_refinement.py).
        """
        n = len(X)
        w = X @ M.T
        P = np.zeros((n, 2, 3))  # d(pixel residual)/dw
        P[:, 0, 0] = P[:, 1, 1] = 1.0 / w[:, 2]
        P[:, :, 2] = -w[:, :2] / w[:, 2:3] ** 2
        P /= self.scale
        # M entries (upper triangle without M33): w1 = m0 X1 + m1 X2 + m2 X3, w2 = m3 X2 + m4 X3
        dM = np.zeros((n, 3, 5))
        dM[:, 0, :3] = X
        dM[:, 1, 3:] = X[:, 1:]
        return P @ dM, P @ M, np.zeros((n, 2, 0))

    def arrow_jacobian(self, x: np.ndarray) -> ArrowJacobian:
        """The analytic Jacobian, per feature (core/schur.py): rows u, v of each image.

        The global columns in :attr:`global_index` order: ``M``, ``t̄``, ``φ``, ``b``, ``o``,
        each ``φ_r``, then a subclass's extra unknowns.
        """
        model = self.unpack(x)
        M, n = model.M, self.n
        zeros = np.zeros((n, 2, 3))
        blocks, points = [], []
        for role in self.roles:
            X = model.points(role)
            PdM, PM, Pextra = self.point_derivatives(x, M, X)
            A = np.eye(3)
            t = R = b = o = zeros
            rot = {r: zeros for r in self.rot_roles}
            if role == "translated":
                t = PM
            elif role == "desired":
                A = model.R
                R = PM @ (-skew(model.Y @ A.T) @ _left_jacobian(x[self.i_R]))
                b = PM
            elif role in self.rot_roles:
                assert model.origin is not None
                A = model.rotations[role]
                dphi = -skew((model.Y - model.origin) @ A.T) @ _left_jacobian(x[self.i_rot[role]])
                rot[role] = PM @ dphi
                o = PM @ (np.eye(3) - A)
            parts = [PdM, t, R, b, *([o] if self.rot_roles else []), *rot.values(), Pextra]
            blocks.append(np.concatenate(parts, axis=2))
            points.append(PM @ A)
        Jg = np.stack(blocks, axis=1).reshape(n, 2 * len(self.roles), -1)
        Jp = np.stack(points, axis=1).reshape(n, 2 * len(self.roles), 3)
        G = Jg.shape[2]
        Eg = np.zeros((self.gauge_rows, G))
        Ep = np.zeros((self.gauge_rows, n, 3))
        Ep[0] = GAUGE_WEIGHT * 2.0 / n * (model.Y - model.Y.mean(axis=0))
        if self.axis0 is not None:
            Eg[1, 14:17] = GAUGE_WEIGHT * self.axis0  # o follows M, t̄, φ, b
        return ArrowJacobian(Jg, Jp, Eg, Ep)

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """The dense Jacobian (for checks on small problems; the solver uses the structure)."""
        return dense_jacobian(self, self.arrow_jacobian(x), self.size)


def dense_jacobian(problem: _Problem, J: ArrowJacobian, size: int) -> np.ndarray:
    """The dense matrix of an :class:`ArrowJacobian` in ``problem``'s residual order."""
    n, k = problem.n, len(problem.roles)
    E = J.Eg.shape[0]
    out = np.zeros((2 * n * k + E, size))
    rows = (np.arange(k)[None, :, None] * 2 * n + 2 * np.arange(n)[:, None, None]) + np.arange(2)
    rows = rows.reshape(n, 2 * k)
    out[rows[:, :, None], problem.global_index[None, None, :]] = J.Jg
    out[rows[:, :, None], problem.point_index[:, None, :]] = J.Jp
    out[2 * n * k :, problem.global_index] = J.Eg
    out[2 * n * k :, problem.point_index.ravel()] = J.Ep.reshape(E, -1)
    return out


def gauged(model: RigidModel) -> RigidModel:
    """The same model with the scale gauge of the refinement: features of RMS radius 1.

    With this gauge the near-affine valley (focal length and distance growing together)
    is a straight line in the parameters, which Levenberg–Marquardt follows quickly;
    with a fixed mean depth it is curved and the iterations crawl.
    """
    s = float(np.sqrt(np.mean(np.sum((model.Y - model.Y.mean(axis=0)) ** 2, axis=1))))
    return replace(
        model,
        Y=model.Y / s,
        translation=model.translation / s,
        b=model.b / s,
        origin=None if model.origin is None else model.origin / s,
    )


def _rms(residuals: dict[str, np.ndarray]) -> float:
    return float(np.sqrt(np.mean(np.concatenate([(r**2).sum(axis=1) for r in residuals.values()]))))


def _image_rms(residuals: dict[str, np.ndarray]) -> dict[str, float]:
    """Each image's reprojection RMS (px), for :attr:`RefinementReport.image_rms_px`."""
    return {role: float(np.sqrt(np.mean((r**2).sum(axis=1)))) for role, r in residuals.items()}


# --------------------------------------------------------------------------- back to eq. (10)


def _rotation_estimate(
    M: np.ndarray,
    R: np.ndarray,
    origin: np.ndarray,
    Y: np.ndarray,
    T: np.ndarray,
    fit: LinearFit,
) -> RotationEstimate:
    """``G0r = M R_r M^-1``, ``g_bar = (I - G0r) M o`` and the axis line (as eq. 22-23)."""
    T_inv = np.linalg.inv(T)
    G = M @ R @ np.linalg.inv(M)
    g_bar = (np.eye(3) - G) @ (M @ origin)
    g0_px, axis_px, s_axis = virtual_image_point(T_inv @ G @ T, T_inv @ g_bar)
    axis = T @ axis_px
    eig = np.linalg.eigvals(G)
    depths = ((Y - origin) @ R.T + origin) @ M.T
    return RotationEstimate(
        G=G,
        g_bar=g_bar,
        depths=depths[:, 2],
        angle_rad=rotation_angle_from_eigenvalues(eig),
        eigenvalues=eig,
        axis=axis / np.linalg.norm(axis),
        point_on_axis=T @ g0_px,
        axis_singular_values=s_axis,
        fit=fit,
    )


def projective_parameters(
    model: RigidModel,
    rec: ProjectiveReconstruction,
    fits: dict[str, LinearFit] | None = None,
) -> ProjectiveReconstruction:
    """The parameters of eq. (10) of a rigid model, for the centre of ``rec``.

    ``G01 = M R M^-1``; the centre ``c`` is the centroid of ``Y`` (centroid), ``o``
    (origin) or the κ = 0 point of the refined rotation axis line in pixel w-space
    (paper); ``g0 = M c``, ``g01 = M (R c + b) - g0``; depths ``(M Y)_3``, mean 1.
    ``fits`` (the refined residuals) stand in for linear fits ``rec`` does not have.

    Raises:
        StageError: a refined feature lies behind the camera.
    """
    fits = fits or {}
    T = rec.normalisation
    T_inv = np.linalg.inv(T)
    s = float(model.Y[:, 2].mean())
    Y, b = model.Y / s, model.b / s
    origin = None if model.origin is None else model.origin / s
    M = model.M
    w1 = (Y @ model.R.T + b) @ M.T
    if np.any(Y[:, 2] <= 0) or np.any(w1[:, 2] <= 0):
        msg = "refinement: the refined features lie behind the camera"
        raise StageError(msg, remedy=Remedy.linear)
    rotations = {
        role: _rotation_estimate(
            M, R_r, origin, Y, T, rec.rotations[role].fit if role in rec.rotations else fits[role]
        )
        for role, R_r in model.rotations.items()
        if origin is not None
        and (role in rec.rotations or (role in fits and role in required_roles(rec.center)))
    }
    if rec.center == "centroid":
        g0 = M @ Y.mean(axis=0)
    elif rec.center == "origin":
        assert origin is not None
        g0 = M @ origin  # both refined axis lines pass through it exactly
    else:
        g0 = rotations["rotated"].point_on_axis
    G01 = M @ model.R @ np.linalg.inv(M)
    centre = np.linalg.solve(M, g0)
    g01 = M @ (model.R @ centre + b) - g0
    eig = np.linalg.eigvals(G01)
    return replace(
        rec,
        initial_depths=Y[:, 2].copy(),
        desired_depths=w1[:, 2].copy(),
        G01=T_inv @ G01 @ T,
        g0=T_inv @ g0,
        g01=T_inv @ g01,
        rotation_angle_rad=rotation_angle_from_eigenvalues(eig),
        G01_eigenvalues=eig,
        rotations={**rec.rotations, **rotations},
    )


# --------------------------------------------------------------------------- the refinement

PROBE_EVALUATIONS = 60
"""Evaluations each competing start gets before the best is refined to convergence."""

FLAT_EVALUATIONS = 200
"""Evaluations past ``MAX_EVALUATIONS`` that decide whether the cost still moves."""

FLAT_CHI2 = 1.0
"""Past the cap, a cost that falls by less than this in chi-square units (the residual
sum of squares over the noise variance it implies) over ``FLAT_EVALUATIONS`` counts as
converged: the rest of the way lies inside the parameters' one-sigma confidence region."""

FLAT_STATUS = 5
"""``status`` reported for a cost accepted as flat (scipy's own statuses are 1-4)."""

FINALISTS = 2
"""Probed starts (lowest probe cost first) refined to convergence; the lowest final cost wins."""


@dataclass(frozen=True)
class Uncertainty:
    """First-order uncertainty of the refined parameters (from the Jacobian at the optimum).

    Attributes:
        noise_px: the pixel noise estimated from the refined residual, per coordinate,
            ``sqrt(Σ r² / (m - d))`` (m residuals, d free parameters).
        desired_std_px: (N,) per feature of the reprojected desired image, the RMS over
            u and v of the standard deviation, px.
        plan_blocks: the covariance of what ``plan`` reads, by blocks (globals, globals x
            each feature, each feature), pixels (G01, g0, g01 as in the params file).
        plan_covariance: the same covariance whole, in the order of
            :data:`PLAN_PARAMETER_LAYOUT`; only up to :data:`DENSE_COVARIANCE_FEATURES`
            features (it is O(N²)), else None.
    """

    noise_px: float
    desired_std_px: np.ndarray
    plan_blocks: PlanCovariance
    plan_covariance: np.ndarray | None


DENSE_COVARIANCE_FEATURES = 100
"""Up to this many features the whole ``plan_covariance`` is also recorded ((5N+15)² entries:
5 MB of JSON at 100); beyond, only its blocks (``plan_covariance_blocks``), which is all
``plan`` needs."""

PLAN_PARAMETER_LAYOUT = (
    "G01 (9, row-major), g0 (3), g01 (3), initial_depths (N), initial_points (2N: u, v per "
    "feature), desired_points (2N)"
)

PLAN_BLOCKS_LAYOUT = (
    "global: G01 (9, row-major), g0 (3), g01 (3); per feature (ids order): initial_depth, "
    "initial u, v, desired u, v; cross[i] = cov(global, feature i), features[i] = "
    "cov(feature i)"
)


def plan_parameters(rec: ProjectiveReconstruction) -> np.ndarray:
    """The vector of everything ``plan`` reads, in :data:`PLAN_PARAMETER_LAYOUT` order."""
    return np.concatenate(
        [
            rec.G01.ravel(),
            rec.g0,
            rec.g01,
            rec.initial_depths,
            rec.initial_points.ravel(),
            rec.desired_points.ravel(),
        ]
    )


def _global_plan_jacobian(
    problem: _Problem,
    x: np.ndarray,
    rec: ProjectiveReconstruction,
    fits: dict[str, LinearFit],
) -> np.ndarray:
    """(15, G + 3): ``G01, g0, g01`` against the globals and the mean feature ``Ȳ``.

    Of the features they see only the mean (the centroid, the depth scale ``mean(Y_3)``), so
    a one-point model at ``Ȳ`` gives them; central differences.
    """
    gi = problem.global_index
    model = problem.unpack(x)
    u0 = np.concatenate([x[gi], model.Y.mean(axis=0)])
    G = len(gi)

    def part(u: np.ndarray) -> np.ndarray:
        xu = x.copy()
        xu[gi] = u[:G]
        one = replace(problem.unpack(xu), Y=u[G:][None, :])
        refined = projective_parameters(one, rec, fits)
        return np.concatenate([refined.G01.ravel(), refined.g0, refined.g01])

    D = np.empty((GLOBAL_PLAN_PARAMETERS, len(u0)))
    for j in range(len(u0)):
        h = 1e-6 * max(1.0, abs(float(u0[j])))
        up, um = u0.copy(), u0.copy()
        up[j] += h
        um[j] -= h
        D[:, j] = (part(up) - part(um)) / (2 * h)
    return D


def _uncertainty(
    problem: _Problem,
    x: np.ndarray,
    rec: ProjectiveReconstruction,
    fits: dict[str, LinearFit],
) -> Uncertainty:
    """First-order propagation of the pixel noise through the optimum (see :class:`Uncertainty`).

    At the optimum ``Jᵀ r = 0``; moving the observations by ``δ`` moves the parameters by
    ``J⁺ δ`` (the gauge rows are not observations), so their covariance is
    ``σ² (H⁻¹ - W Wᵀ)``, ``H = JᵀJ``, ``W = H⁻¹ Eᵀ`` (``E`` the gauge rows). ``H⁻¹`` is
    taken by blocks from the Schur complement (core/schur.py): linear in N. ``plan``'s
    parameters are functions of the model (the globals, the mean feature, each feature's
    depth) and, for the observed initial and desired points, of the observations themselves.
    Without a learning rotation one stretch of ``M`` is seen by no image: a further gauge
    row on it (the plan does not depend on it) makes ``H`` regular.
    """
    J0 = problem.arrow_jacobian(x)
    rows, _ = problem.split_residuals(problem.residuals(x))
    m = rows.size
    free = problem.size - problem.gauge_rows - (0 if problem.rot_roles else 1)
    noise = float(np.sqrt(np.sum(rows**2) / max(m - free, 1)))
    # The outputs do not depend on the gauges, so they may be fixed by rows on the globals
    # alone: the scale by one on t̄ (the scale of the whole model, which the images do not
    # see, moves t̄ with it) instead of the gauge row over every feature, and without a
    # learning rotation the stretch of M by one on its direction. Then the square-root
    # (QR) form of the Schur complement applies, in unit-column coordinates x_s = D x.
    n, G, P, _ = J0.shape
    t_cols = 5 + np.arange(3)  # t̄ follows M among the globals
    t_bar = x[problem.i_t]
    scale_row = np.zeros((1, G))
    scale_row[0, t_cols] = GAUGE_WEIGHT * t_bar / max(float(np.linalg.norm(t_bar)), 1e-300)
    Jd = ArrowJacobian(J0.Jg, J0.Jp, np.vstack([scale_row, J0.Eg[1:]]), np.zeros((0, n, P)))
    Jd = ArrowJacobian(Jd.Jg, Jd.Jp, Jd.Eg, np.zeros((len(Jd.Eg), n, P)))
    dg, dp = Jd.column_norms()
    dg, dp = np.where(dg > 0, dg, 1.0), np.where(dp > 0, dp, 1.0)
    J = Jd.scaled(dg, dp)
    F = J.factor_qr()
    if not problem.rot_roles:
        assert F.R is not None
        _, sv, Vt = np.linalg.svd(F.R)
        v = Vt[-1] / max(float(np.linalg.norm(Vt[-1])), np.finfo(float).tiny)
        J = J.with_rows(sv[0] * v[None, :], np.zeros((1, n, P)))
        F = J.factor_qr()
    Sinv = F.inverse_reduced()
    Hgg = Sinv[:G, :G]
    Hgp = -np.einsum("gz,npz->ngp", Sinv[:G], F.U)  # (N, G, P), scaled coordinates
    Hpp = F.point_blocks(Sinv)  # (N, P, P), scaled coordinates
    Wg, Wp, _ = F.solve(J.Eg.T, J.Ep.transpose(1, 2, 0))  # H⁻¹ Eᵀ: (G, E), (N, P, E)
    Sgg = Hgg - Wg @ Wg.T
    Sgp = Hgp - np.einsum("ge,npe->ngp", Wg, Wp)
    Spp = Hpp - np.einsum("npe,nqe->npq", Wp, Wp)

    def rows_of(role: str) -> tuple[np.ndarray, np.ndarray]:
        k = problem.roles.index(role)
        return J.Jg[:, 2 * k : 2 * k + 2], J.Jp[:, 2 * k : 2 * k + 2]

    J1g, J1p = rows_of("desired")
    cross = np.einsum("nrg,ngp,nsp->nrs", J1g, Sgp, J1p)
    cov_desired = (
        np.einsum("nrg,gh,nsh->nrs", J1g, Sgg, J1g)
        + cross
        + cross.transpose(0, 2, 1)
        + np.einsum("nrp,npq,nsq->nrs", J1p, Spp, J1p)
    )
    desired_std = noise * np.sqrt(
        np.maximum(np.diagonal(cov_desired, axis1=1, axis2=2), 0.0).mean(axis=1)
    )

    # u = (globals, Ȳ): Z = H⁻¹ Luᵀ, its covariance Q and its covariance with each Y_i
    # (Lu D⁻¹ in scaled coordinates)
    Ug = np.zeros((G, G + 3))
    Ug[:, :G] = np.diag(1.0 / dg)
    Up = np.zeros((n, P, G + 3))
    Up[:, np.arange(3), G + np.arange(3)] = 1.0 / (n * dp)
    Zg, Zp, _ = F.solve(Ug, Up)

    def lu(g: np.ndarray, p: np.ndarray) -> np.ndarray:
        return np.concatenate([g / dg[:, None], (p / dp[:, :, None]).mean(axis=0)])

    LuW = lu(Wg, Wp)  # (G + 3, E)
    Q = lu(Zg, Zp) - LuW @ LuW.T
    Q = 0.5 * (Q + Q.T)
    Cyu = (Zp - np.einsum("npe,ue->npu", Wp, LuW)) / dp[:, :, None]  # cov(Y_i, u)
    Y = problem.unpack(x).Y
    s = float(Y[:, 2].mean())
    y3 = Y[:, 2]
    iy = G + 2  # Ȳ_3 = s in u
    # z_i = Y_i3 / s: α = e3 / s on Y_i, β_i = -Y_i3 / s² on Ȳ_3
    cov_uz = Cyu[:, 2, :] / s - (y3 / s**2)[:, None] * Q[iy][None, :]  # (N, G + 3)
    var_y3 = Spp[:, 2, 2] / dp[:, 2] ** 2
    var_z = var_y3 / s**2 - 2.0 * Cyu[:, 2, iy] * y3 / s**3 + (y3 / s**2) ** 2 * Q[iy, iy]

    def obs(role: str) -> tuple[np.ndarray, np.ndarray]:
        """cov(u, p_i) (N, G + 3, 2) and cov(z_i, p_i) (N, 2) of one observed image."""
        Jg, Jp = rows_of(role)
        u_part = np.einsum("gu,nrg->nur", Zg, Jg) + np.einsum("npu,nrp->nur", Zp, Jp)
        y_part = np.einsum("ngp,nrg->npr", Hgp, Jg) + np.einsum("npq,nrq->npr", Hpp, Jp)
        y_part = y_part / dp[:, :, None]
        z_part = y_part[:, 2, :] / s - (y3 / s**2)[:, None] * u_part[:, iy, :]
        return u_part, z_part

    u0, z0 = obs("initial")
    u1, z1 = obs("desired")
    D = _global_plan_jacobian(problem, x, rec, fits)
    cross_blocks = np.concatenate(
        [
            (cov_uz @ D.T)[:, :, None],
            np.einsum("ju,nur->njr", D, u0),
            np.einsum("ju,nur->njr", D, u1),
        ],
        axis=2,
    )
    feature_blocks = np.zeros((n, 5, 5))
    feature_blocks[:, 0, 0] = var_z
    feature_blocks[:, 0, 1:3] = feature_blocks[:, 1:3, 0] = z0
    feature_blocks[:, 0, 3:5] = feature_blocks[:, 3:5, 0] = z1
    feature_blocks[:, np.arange(1, 5), np.arange(1, 5)] = 1.0
    blocks = PlanCovariance(
        global_block=noise**2 * (D @ Q @ D.T),
        cross=noise**2 * cross_blocks,
        features=noise**2 * feature_blocks,
    )
    dense = None
    if n <= DENSE_COVARIANCE_FEATURES:
        dense = _dense_plan_covariance(problem, x, (J, dg, dp), F, (Wg, Wp), D, noise)
    return Uncertainty(
        noise_px=noise, desired_std_px=desired_std, plan_blocks=blocks, plan_covariance=dense
    )


def _dense_plan_covariance(
    problem: _Problem,
    x: np.ndarray,
    scaled: tuple[ArrowJacobian, np.ndarray, np.ndarray],
    F: ArrowFactor,
    W: tuple[np.ndarray, np.ndarray],
    D: np.ndarray,
    noise: float,
) -> np.ndarray:
    """The whole covariance in :data:`PLAN_PARAMETER_LAYOUT` (O(N²); small N only).

    ``H⁻¹`` column by column from the same factorisation as the blocks.
    """
    J, dg, dp = scaled
    gi, pi = problem.global_index, problem.point_index
    n, G, P, _ = J.shape
    size = problem.size
    d = np.empty(size)
    d[gi], d[pi] = dg, dp
    eye = np.eye(size)
    hg, hp, _ = F.solve(eye[gi], eye[pi])
    Hinv = np.empty((size, size))
    Hinv[gi], Hinv[pi.ravel()] = hg, hp.reshape(n * P, size)
    Hinv = Hinv / d[:, None] / d[None, :]  # back from the scaled coordinates
    Wd = np.empty((size, W[0].shape[1]))
    Wd[gi], Wd[pi.ravel()] = W[0], W[1].reshape(n * P, -1)
    Wd = Wd / d[:, None]
    cov_x = Hinv - Wd @ Wd.T
    Lu = np.zeros((G + 3, size))
    Lu[np.arange(G), gi] = 1.0
    for c in range(3):
        Lu[G + c, pi[:, c]] = 1.0 / n
    y3 = x[pi[:, 2]]
    s = float(y3.mean())
    L = np.zeros((GLOBAL_PLAN_PARAMETERS + n, size))
    L[:GLOBAL_PLAN_PARAMETERS] = D @ Lu
    L[GLOBAL_PLAN_PARAMETERS:] = -(y3 / s**2)[:, None] * Lu[G + 2][None, :]
    L[GLOBAL_PLAN_PARAMETERS + np.arange(n), pi[:, 2]] += 1.0 / s
    Jd = dense_jacobian(problem, J, size) * d[None, :]  # the unscaled Jacobian

    def image(role: str) -> np.ndarray:
        k = problem.roles.index(role)
        return Jd[2 * n * k : 2 * n * (k + 1)]

    m0 = L @ Hinv @ image("initial").T
    m1 = L @ Hinv @ image("desired").T
    k = GLOBAL_PLAN_PARAMETERS + n
    C = np.zeros((k + 4 * n, k + 4 * n))
    C[:k, :k] = L @ cov_x @ L.T
    C[:k, k : k + 2 * n] = m0
    C[:k, k + 2 * n :] = m1
    C[k:, :k] = C[:k, k:].T
    C[k:, k:] = np.eye(4 * n)
    return noise**2 * 0.5 * (C + C.T)


@dataclass(frozen=True)
class RefinementReport:
    """How the refinement went. Residuals are pixel reprojection errors over all images."""

    roles: tuple[str, ...]
    initial_rms_px: float
    final_rms_px: float
    image_rms_px: dict[str, float]
    evaluations: int
    iterations: int
    status: int
    message: str
    intrinsics: np.ndarray | None
    """``K`` (pixels, ``K33 = 1``) when the learning motions fix it (a learning rotation)."""
    start: str = "linear"
    """Which start won: ``linear`` (§2.1–2.3) or ``affine`` (factorisation of all images)."""
    linear_refusal: str | None = None
    """Why the linear method refused these images (the refinement started elsewhere)."""
    uncertainty: Uncertainty | None = None
    distortion: np.ndarray | None = None
    """Estimated radial lens terms ``[k1]`` or ``[k1, k2]`` (core/lens_refinement.py)."""
    distortion_std: np.ndarray | None = None
    """Their first-order standard deviations."""


def _least_squares(problem: _Problem, x0: np.ndarray, evaluations: int) -> OptimizeResult:
    """Levenberg–Marquardt (MINPACK's trust region, ``x_scale="jac"``) on the arrow structure.

    Linear in the number of features (core/schur.py).
    """
    with np.errstate(all="ignore"):
        return levenberg_marquardt(
            problem, x0, evaluations, ftol=TOLERANCE, xtol=TOLERANCE, gtol=TOLERANCE
        )


def _starts(
    px: dict[str, np.ndarray], T: np.ndarray, rec: ProjectiveReconstruction | None
) -> list[tuple[str, RigidModel]]:
    """The competing starts: the linear one and the best affine model of each metric conic.

    One per metric conic and depth ordering: each conic is a distinct camera, and under
    noise the one that reprojects best before the probe is not always the basin of the
    lowest cost.
    """
    p = {role: homogeneous(uv) @ T.T for role, uv in px.items()}
    starts: list[tuple[str, RigidModel]] = []
    affine = affine_models(p)
    by_rms = sorted(range(len(affine)), key=lambda k: _model_rms(affine[k], p))
    seen: set[int] = set()
    for k in by_rms:
        group = k // len(AFFINE_DISTANCES)  # one metric conic and one depth ordering
        if group not in seen:
            seen.add(group)
            starts.append(("affine", affine[k]))
    if rec is not None:
        with contextlib.suppress(DegenerateGeometryError):
            starts.append(("linear", initial_model(px, rec)))
    return [(kind, gauged(model)) for kind, model in starts]


WORKING_COPIES = 6
"""Per-feature Jacobian-sized arrays the refinement holds at once (the Jacobian while it is
built, the Schur factor, the uncertainty's blocks and einsum temporaries)."""


def refinement_bytes(n: int, images: int, extra: int = 0) -> float:
    """Memory the refinement of ``n`` features in ``images`` images needs (linear in n).

    Per feature: its rows of the Jacobian against the globals and its own point, the Schur
    factor's coupling, and the uncertainty's blocks; plus, up to
    :data:`DENSE_COVARIANCE_FEATURES` features, the whole plan covariance.
    """
    globals_ = 5 + 9 + 6 + extra + 3  # M, t̄, φ, b, o, rotations, lens terms, the gauges
    per_feature = 2 * images * (globals_ + 3) + 12 * (globals_ + 3) + 200
    dense = 0.0
    if n <= DENSE_COVARIANCE_FEATURES:
        size = 3 * n + globals_
        dense = 6.0 * size**2 + 2.0 * (15 + 5 * n) ** 2
    return 8.0 * (WORKING_COPIES * n * per_feature + dense)


def _check_refinement_memory(n: int, images: int, extra: int = 0) -> None:
    """Refuse a refinement that the free memory cannot hold (:func:`refinement_bytes`).

    The refinement is linear in the number of features, in time and memory (core/schur.py).
    """
    check_memory(
        refinement_bytes(n, images, extra),
        f"the refinement of {n} features",
        "refine a subset of the features, or use the linear method alone",
    )


def _converge(
    problem: _Problem,
    result: OptimizeResult,
    probe: int,
    budget: int,
    max_evaluations: int | None,
) -> tuple[OptimizeResult, int, str]:
    """Refine a probed start to convergence: (result, evaluations spent, message)."""
    used = 0
    if probe and result.status == 0:
        result = _least_squares(problem, result.x, max(budget, 1))
        used += int(result.nfev)
    message = str(result.message)
    if result.status == 0 and max_evaluations is None:
        # Near-affine views leave a valley (focal length, distance, principal point)
        # along which the cost falls by ever smaller amounts: accept a cost that no
        # longer moves, rather than refusing data that the rigid model explains.
        more = _least_squares(problem, result.x, FLAT_EVALUATIONS)
        used += int(more.nfev)
        redundancy = max(len(more.fun) - problem.size, 1)  # residuals - parameters
        chi2_change = (result.cost - more.cost) / max(float(more.cost), 1e-300) * redundancy
        if more.status > 0 or chi2_change <= FLAT_CHI2:
            message = (
                f"{more.message if more.status > 0 else 'accepted'}: chi-square fell by "
                f"{chi2_change:.2g} in the last {more.nfev} evaluations (a flat valley of "
                "weakly observed parameters)"
            )
            result = more
            if more.status <= 0:
                result.status = FLAT_STATUS
    return result, used, message


def local_minimum(
    px: dict[str, np.ndarray], T: np.ndarray, model: RigidModel, max_evaluations: int
) -> tuple[RigidModel, float]:
    """Levenberg–Marquardt from a given rigid model: the local minimum and its RMS (px).

    For checks against ground truth (the minimum nearest the true model).
    Args: px per role (N, 2) pixels; T the normalisation of the model's w-space.
    """
    model = gauged(model)
    problem = _Problem(px, T, model)
    result = _least_squares(problem, problem.pack(model), max_evaluations)
    found = problem.unpack(result.x)
    return found, _rms(problem.image_residuals(found))


def _refine(
    ids: np.ndarray,
    px: dict[str, np.ndarray],
    skeleton: ProjectiveReconstruction,
    linear: ProjectiveReconstruction | None,
    max_evaluations: int | None,
    linear_refusal: str | None = None,
) -> tuple[ProjectiveReconstruction, RefinementReport, RigidModel]:
    """Probe every start, refine the best few to convergence, keep the lowest cost.

    The result is mapped back to the parameters of eq. (10).
    """
    _check_refinement_memory(len(ids), len(px))
    T = skeleton.normalisation
    starts = _starts(px, T, linear)
    if not starts:
        msg = (
            "the learning images fit no camera (neither the affine factorisation nor the linear "
            "method gives a positive definite metric); check the ids and the learning motions"
        )
        raise DegenerateGeometryError(msg)
    budget = MAX_EVALUATIONS if max_evaluations is None else max_evaluations
    probe = PROBE_EVALUATIONS if budget > PROBE_EVALUATIONS * (len(starts) + 1) else 0
    if not probe:  # too small a budget to probe: the start that reprojects best
        p = {role: homogeneous(uv) @ T.T for role, uv in px.items()}
        starts = [min(starts, key=lambda start: _model_rms(start[1], p))]
    probes = []
    for kind, model0 in starts:
        problem = _Problem(px, T, model0)
        x0 = problem.pack(model0)
        initial = _rms(problem.image_residuals(model0))
        result = _least_squares(problem, x0, probe or budget)
        probe_rms = _rms(problem.image_residuals(problem.unpack(result.x)))
        probes.append(
            (probe_rms if np.isfinite(probe_rms) else np.inf, kind, problem, result, initial)
        )
    used = probed = sum(int(pr[3].nfev) for pr in probes)
    ranked = sorted(probes, key=lambda pr: pr[0])[: FINALISTS if probe else 1]
    finals: list[tuple[float, str, _Problem, OptimizeResult, float, str]] = []
    leader_spent = 0
    for _, kind, problem, result, initial_rms in ranked:
        spent = 0
        if finals and result.status == 0:
            # the runner-up gets as many evaluations as the leader needed: a basin that is
            # not lower by then is not pursued (it would crawl along the near-affine valley)
            result = _least_squares(problem, result.x, max(leader_spent, PROBE_EVALUATIONS))
            spent = int(result.nfev)
            used += spent
            if not result.cost < finals[0][3].cost:
                continue
        result, more, message = _converge(
            problem, result, probe, budget - probed - spent, max_evaluations
        )
        used += more
        if not finals:
            leader_spent = more
        rms = _rms(problem.image_residuals(problem.unpack(result.x)))
        finals.append(
            (rms if np.isfinite(rms) else np.inf, kind, problem, result, initial_rms, message)
        )
    # the lowest cost wins (maximum likelihood); among equal costs the better-ranked probe
    converged = [f for f in finals if f[3].status > 0] or finals
    _, kind, problem, result, initial_rms, message = min(converged, key=lambda f: f[0])
    model = problem.unpack(result.x)
    final = problem.image_residuals(model)
    final_rms = _rms(final)
    if result.status <= 0 or not np.isfinite(final_rms):
        msg = (
            f"refinement did not converge in {used} evaluations (reprojection RMS "
            f"{initial_rms:.3g} -> {final_rms:.3g} px: {result.message})"
        )
        raise StageError(msg, remedy=Remedy.linear)
    fits = {role: LinearFit(np.zeros(0), np.linalg.norm(r, axis=1)) for role, r in final.items()}
    refined = projective_parameters(model, skeleton, fits)
    if linear is None:  # no linear diagnostics: the refined residuals stand in
        refined = replace(refined, fits=fits)
    K = None
    if model.rotations:
        K = np.linalg.inv(T) @ model.M
    report = RefinementReport(
        roles=problem.roles,
        initial_rms_px=initial_rms,
        final_rms_px=final_rms,
        image_rms_px=_image_rms(final),
        evaluations=used,
        iterations=int(result.njev or 0),
        status=int(result.status),
        message=message,
        intrinsics=K,
        start=kind,
        linear_refusal=linear_refusal,
        uncertainty=_uncertainty(problem, result.x, skeleton, fits),
    )
    return refined, report, model


def refine_reconstruction(
    ids: np.ndarray,
    px: dict[str, np.ndarray],
    rec: ProjectiveReconstruction,
    max_evaluations: int | None = None,
) -> tuple[ProjectiveReconstruction, RefinementReport]:
    """Maximum-likelihood refinement of a linear reconstruction (same centre, same semantics).

    The linear solution is one start; affine factorisations of all images are the
    others (:func:`affine_models`); the best after a short probe is refined.

    Args:
        ids: (N,) feature ids, as in ``rec.ids``.
        px: per role, (N, 2) observed pixels in ids order; needs ``initial``,
            ``translated``, ``desired``, and ``rotated`` (and ``rotated2``) for the
            centres that need them; extra rotation images sharpen the camera.
        rec: the linear reconstruction of the same images.
        max_evaluations: residual evaluations allowed (default ``MAX_EVALUATIONS``).

    Returns:
        The refined reconstruction (``fits`` still the linear diagnostics) and a report.

    Raises:
        InputError: ids or images do not match the reconstruction.
        DegenerateGeometryError: the images fit no camera.
        StageError: no convergence within ``max_evaluations``, or a degenerate result.
    """
    if not np.array_equal(np.asarray(ids), rec.ids):
        msg = "refinement: the ids differ from those of the linear reconstruction"
        raise InputError(msg)
    needed = {"initial", "translated", "desired"} | set(rec.rotations)
    if missing := sorted(needed - set(px)):
        msg = f"refinement: images {missing} missing"
        raise InputError(msg)
    refined, report, _ = _refine(ids, px, rec, rec, max_evaluations)
    return refined, report


def refined_reconstruction(
    images: dict[str, dict[int, tuple[float, float]]],
    center: Center,
    max_evaluations: int | None = None,
) -> tuple[ProjectiveReconstruction, RefinementReport]:
    """The refined reconstruction: the maximum-likelihood rigid model of all learning images.

    Does not depend on the linear method: when it refuses for conditioning
    (:class:`ConditioningError`: depths of mixed sign, a ``G01`` without a geodesic, ...)
    the refinement starts from the affine factorisation alone and the geometry is
    checked from the refined fit instead (:func:`check_refined_geometry`). Genuine
    degeneracy (too few features, exact rank loss, exactly coplanar features, a rotation
    under 1°) is refused as by :func:`reconstruct`.

    Raises:
        InputError, DegenerateGeometryError: bad or degenerate images.
        StageError: no convergence.
    """
    center = Center(center)  # a plain string names the same centre
    ids, needed = checked_images(images, center)
    px = usable_images(images, ids)
    linear: ProjectiveReconstruction | None = None
    refusal = None
    try:
        linear = reconstruct(images, center)
    except ConditioningError as err:
        refusal = err.message
    if linear is not None:
        skeleton = linear
    else:
        T = normalising_similarity(np.vstack(list(needed.values())))
        skeleton = ProjectiveReconstruction(
            ids=ids,
            center=center,
            initial_points=needed["initial"],
            desired_points=needed["desired"],
            initial_depths=np.ones(len(ids)),
            desired_depths=np.ones(len(ids)),
            G01=np.eye(3),
            g0=np.zeros(3),
            g01=np.zeros(3),
            normalisation=T,
            rotation_angle_rad=0.0,
            G01_eigenvalues=np.ones(3, dtype=complex),
            fits={},
        )
    refined, report, model = _refine(ids, px, skeleton, linear, max_evaluations, refusal)
    axes = check_refined_geometry(px, model, report, center)
    if linear is None or axes is not None:
        refined = replace(refined, axes_min_eigenvalue=axes)
    return refined, report


def check_refined_geometry(
    px: dict[str, np.ndarray], model: RigidModel, report: RefinementReport, center: Center
) -> float | None:
    """The degeneracy checks of :func:`reconstruct`, decided from the refined fit.

    The per-image refined RMS is the noise estimate that the linear checks took from
    their own (noise-sensitive) fits: a learning motion must move the features
    ``MIN_SIGNAL_TO_RESIDUAL`` times it, a rotation be at least ``MIN_ROTATION_DEG``,
    and features count as coplanar when one homography explains every image from the
    initial one as well as the rigid model does. For the ``origin`` centre the refined
    rotation axes (metric: the refined frame is camera-aligned) must be
    ``MIN_AXES_ANGLE_DEG`` apart; returns ``1 - |cos|`` of their angle then.

    Raises:
        DegenerateGeometryError: naming the image and what to change.
    """
    Y = model.Y - model.Y.mean(axis=0)
    spread = np.linalg.svd(Y, compute_uv=False)
    if spread[-1] / spread[0] < COPLANAR_TOL:
        msg = (
            f"features are coplanar (smallest spread {spread[-1] / spread[0]:.2g} of the "
            "largest in the refined structure); use a non-coplanar set of at least 6 features"
        )
        raise DegenerateGeometryError(msg)
    rms = report.image_rms_px
    p0 = px["initial"]
    motions = [("translated", "translation")] + [(r, "rotation") for r in model.rotations]
    for role, motion in motions:
        moved = float(np.sqrt(np.mean(np.sum((px[role] - p0) ** 2, axis=1))))
        if moved < MIN_SIGNAL_TO_RESIDUAL * rms[role]:
            msg = (
                f"{role}: a pure {motion} explains the motion of the features ({moved:.3g} px "
                f"RMS) only to {rms[role]:.3g} px (refined fit); make the learning {motion} "
                f"larger (and pure) between the initial and {role} images"
            )
            raise DegenerateGeometryError(msg)
    for role, R_r in model.rotations.items():
        angle = float(np.degrees(np.linalg.norm(_rotvec(R_r))))
        if angle < MIN_ROTATION_DEG:
            msg = (
                f"{role}: the learning rotation of {angle:.3g} deg (refined) is too small to "
                f"define an axis; rotate the end-effector by more than {MIN_ROTATION_DEG:g} deg "
                "(20-40 deg works well)"
            )
            raise DegenerateGeometryError(msg, remedy=Remedy.centroid_center)
    others = [r for r in model_roles(px) if r != "initial"]
    homography = {r: homography_residual_px(p0, px[r]) for r in others}
    if all(homography[r] < COPLANAR_RESIDUAL_RATIO * rms[r] for r in others):
        worst = max(others, key=lambda r: homography[r] / max(rms[r], 1e-300))
        msg = (
            f"features look coplanar: one homography maps initial onto every other image as "
            f"well as the rigid model ({worst}: {homography[worst]:.3g} vs {rms[worst]:.3g} px "
            "RMS); use a non-coplanar set of at least 6 features"
        )
        raise DegenerateGeometryError(msg)
    if center != "origin" or len(model.rotations) < 2:
        return None
    a, b = (_rotvec(model.rotations[r]) for r in ROTATION_ROLES)
    cos = abs(float(a @ b) / max(float(np.linalg.norm(a) * np.linalg.norm(b)), 1e-300))
    lam = 1.0 - cos
    if lam < 1 - np.cos(np.radians(MIN_AXES_ANGLE_DEG)):
        angle = float(np.degrees(np.arccos(min(cos, 1.0))))
        msg = (
            f"rotated2: its axis is {angle:.2g} deg from the axis of rotated (refined); rotate "
            f"about an axis at least {MIN_AXES_ANGLE_DEG:g} deg away (ideally perpendicular)"
        )
        raise DegenerateGeometryError(msg)
    return lam


def model_roles(px: dict[str, np.ndarray]) -> list[str]:
    """The learning roles present, in the refinement's order."""
    return [r for r in LEARNING_ROLES if r in px]
