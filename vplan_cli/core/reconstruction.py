"""Projective reconstruction from the four learning images (paper §2.1–2.3).

All linear systems are solved in Hartley-normalised pixel coordinates ``T p``
(one similarity for every image, so that ``z (T p) = T (z p)`` keeps the depths
and eq. (10) keeps its form with ``T G T^-1`` and ``T g``); eq. (23)/(24) are in
addition conditioned per system (whitened scaled points, the moved image normalised
on its own) and mapped back. The results are returned in pixels. Depths are known up
to one scale, fixed by ``mean(z0) = 1``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import NamedTuple

import numpy as np

from vplan_cli.core.geometry import (
    dehomogenise,
    homogeneous,
    homography_residual_px,
    normalising_similarity,
    rotation_angle_from_eigenvalues,
)
from vplan_cli.core.roles import REQUIRED_ROLES, ROTATION_ROLES
from vplan_cli.core.separable import null_vector
from vplan_cli.errors import ConditioningError, DegenerateGeometryError, InputError, Remedy


class Center(StrEnum):
    """The point of the end-effector the plan moves in a straight line (README: why centroid).

    ``centroid``: the features' centroid (needs no rotation image); ``origin``: the
    end-effector origin, from two learning rotations; ``paper``: κ = 0 on the axis of the
    one learning rotation (§2.2).
    """

    centroid = "centroid"
    origin = "origin"
    paper = "paper"


CENTERS: tuple[Center, ...] = tuple(Center)
DEFAULT_CENTER = Center.centroid

MIN_POINTS = 6
"""Eq. (23)/(24) have ``N + 12`` unknowns and ``3N`` equations: ``N >= 6``."""

RANK_TOL = 1e-9
"""A singular value below this fraction of the largest counts as zero."""

MIN_SIGNAL_TO_RESIDUAL = 5.0
"""A learning motion must move the features this many times the residual of its fit.

Measured on a 10 cm cube 1.5 m from a 1000 px camera over 200 noisy draws: no rotation at
all gives 1.1–5.1 (σ = 0.1–0.5 px), a 30° rotation at least 5.3 at σ = 0.5 px (rotated2)
and 30 at σ = 0.1 px; no translation gives about 0.2.
"""

COPLANAR_RESIDUAL_RATIO = 1.2
"""Features whose translated image a homography fits this well (vs eq. 18) count as coplanar."""

MIN_ROTATION_DEG = 1.0
"""A learning rotation below this angle does not define an axis."""

MIN_AXES_ANGLE_DEG = 2.0
"""The two learning rotations of the ``origin`` centre must have axes this far apart
(measured in the whitened feature frame, see :func:`axes_intersection`)."""

NOISE_NOTE = "; pixel noise can cause this, and the refinement handles noisy images"
"""Appended to the refusals that pixel noise can cause (:class:`ConditioningError`)."""

COPLANAR_TOL = 1e-6
"""Relative smallest singular value of the centred scaled points below which they are coplanar."""


@dataclass(frozen=True)
class LinearFit:
    """Diagnostics of one homogeneous linear system and of its reprojection.

    Attributes:
        singular_values: the system's largest singular value, then its smallest few,
            descending; the last is the null space.
        residual_px: (N,) reprojection error of each feature in that image, pixels.
    """

    singular_values: np.ndarray
    residual_px: np.ndarray

    @property
    def residual_rms_px(self) -> float:
        """RMS over the points of the reprojection error (px)."""
        return float(np.sqrt(np.mean(self.residual_px**2)))

    @property
    def residual_max_px(self) -> float:
        """Largest reprojection error (px)."""
        return float(np.max(self.residual_px))


@dataclass(frozen=True)
class RotationEstimate:
    """``G0r`` and ``g_bar`` of one pure learning rotation (eq. 22–23).

    Every vector and matrix is in the solver's *normalised* frame (``T`` applied:
    ``p' = T p`` with ``T`` = :attr:`ProjectiveReconstruction.normalisation`), unlike the
    pixel-frame fields of :class:`ProjectiveReconstruction`.

    Attributes:
        G: (3, 3) projective rotation ``G0r``, normalised frame, real eigenvalue 1.
        g_bar: (3,) ``ḡ = (I - G0r) g0`` of eq. (23), normalised homogeneous coordinates.
        depths: (N,) depths of the rotated image, in the scale of the initial depths (mean 1).
        angle_rad: θ of the rotation from the eigenvalues of ``G``, rad.
        eigenvalues: (3,) complex eigenvalues of ``G`` (frame-independent).
        axis: (3,) unit direction of the axis' image point, normalised frame.
        point_on_axis: (3,) the κ = 0 point ``g0`` on the axis (§2.2), normalised frame.
        axis_singular_values: (3,) of ``I - G0r`` in pixels, descending; the last is ~0.
        fit: the linear system's singular values and its reprojection residual (pixels).
    """

    G: np.ndarray
    g_bar: np.ndarray
    depths: np.ndarray
    angle_rad: float
    eigenvalues: np.ndarray
    axis: np.ndarray
    point_on_axis: np.ndarray
    axis_singular_values: np.ndarray
    fit: LinearFit


@dataclass(frozen=True)
class ProjectiveReconstruction:
    """The projective motion parameters of eq. (10) and how well they were fixed.

    The parameters are in *pixel* homogeneous coordinates (``w = z [u, v, 1]``, depths
    scaled so that the initial depths have mean 1); ``normalisation`` is the similarity
    ``T`` of the solver's normalised frame, in which :attr:`rotations` are given.

    Attributes:
        ids: (N,) feature ids; every per-feature array is in this order.
        center: the point of the end-effector moved in a straight line.
        initial_points: (N, 2) observed ``p_i^0``, pixels.
        desired_points: (N, 2) observed ``p_i^1``, pixels.
        initial_depths: (N,) ``z_i^0`` up to scale, mean 1 (unitless).
        desired_depths: (N,) ``z_i^1`` in the same scale.
        G01: (3, 3) projective rotation of eq. (11), pixel frame, real eigenvalue 1.
        g0: (3,) virtual image point of the centre, eq. (12), pixel homogeneous (scaled).
        g01: (3,) virtual epipole, eq. (13), pixel homogeneous (scaled).
        normalisation: (3, 3) ``T``: pixels -> normalised frame (a similarity).
        rotation_angle_rad: θ of eq. (27), rad.
        G01_eigenvalues: (3,) complex eigenvalues of ``G01`` (frame-independent).
        fits: by role, the linear systems' singular values and pixel residuals.
        rotations: by rotation role, the learning rotations (normalised frame).
        axes_min_eigenvalue: for the ``origin`` centre, the smallest eigenvalue of the axes'
            intersection system (``1 - |cos φ|`` for axes at angle φ), else ``None``.
    """

    ids: np.ndarray
    center: Center
    initial_points: np.ndarray
    desired_points: np.ndarray
    initial_depths: np.ndarray
    desired_depths: np.ndarray
    G01: np.ndarray
    g0: np.ndarray
    g01: np.ndarray
    normalisation: np.ndarray
    rotation_angle_rad: float
    G01_eigenvalues: np.ndarray
    fits: dict[str, LinearFit]
    rotations: dict[str, RotationEstimate] = field(default_factory=dict)
    axes_min_eigenvalue: float | None = None

    def pixel_rotations(self) -> dict[str, np.ndarray]:
        """The learning rotations ``G0r`` by role in pixels, ``T^-1 G T`` of :attr:`rotations`.

        As the params file records them (``rotations.*.G0r``).
        """
        T, T_inv = self.normalisation, np.linalg.inv(self.normalisation)
        return {role: T_inv @ est.G @ T for role, est in self.rotations.items()}


# --------------------------------------------------------------------------- inputs


def match_ids(
    images: dict[str, dict[int, tuple[float, float]]],
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Align the images on their feature ids.

    Returns:
        The sorted ids and, per role, the (N, 2) pixels in that order.

    Raises:
        InputError: the images do not hold the same ids, or too few.
    """
    reference_role = next(iter(images))
    reference = set(images[reference_role])
    for role, points in images.items():
        seen = set(points)
        if seen != reference:
            missing, extra = sorted(reference - seen), sorted(seen - reference)
            parts = [
                f"ids {missing} missing" if missing else "",
                f"ids {extra} not in {reference_role}" if extra else "",
            ]
            msg = (
                f"images.{role}: {', '.join(p for p in parts if p)}; every image must show the "
                "same features (drop the ids that are not seen everywhere)"
            )
            raise InputError(msg)
    ids = np.array(sorted(reference), dtype=int)
    if len(ids) < MIN_POINTS:
        msg = (
            f"images: {len(ids)} features, need at least {MIN_POINTS} seen in every image "
            "(eq. 23-24 have N + 12 unknowns in 3N equations)"
        )
        raise DegenerateGeometryError(msg)
    aligned = {
        role: np.array([points[i] for i in ids], dtype=float) for role, points in images.items()
    }
    return ids, aligned


# --------------------------------------------------------------------------- linear algebra


def _check_null_space(s: np.ndarray, what: str, advice: str) -> None:
    """Refuse a homogeneous system whose null space is not one-dimensional (exactly)."""
    relative = s[-2] / s[0]
    if relative < RANK_TOL:
        msg = f"{what} (second-smallest singular value {relative:.2g} of the largest); {advice}"
        raise DegenerateGeometryError(msg)


def _pixel_residuals(w_model: np.ndarray, observed_px: np.ndarray, T_inv: np.ndarray) -> np.ndarray:
    """Per-point distance (px) between the projection of normalised ``w`` and the observation."""
    return np.asarray(np.linalg.norm(dehomogenise(w_model @ T_inv.T) - observed_px, axis=1))


def _real_eigenvalue(G: np.ndarray) -> complex:
    """The eigenvalue of a scaled rotation-like matrix that stands for its scale.

    ``s G`` has eigenvalues ``s, s e^{±jθ}`` and determinant ``s³``: the eigenvalue
    nearest ``cbrt(det)`` is the real one (§2.2), also when θ is near π.
    """
    eig = np.linalg.eigvals(G)
    scale = np.cbrt(np.linalg.det(G))
    return complex(eig[np.argmin(np.abs(eig - scale))])


# --------------------------------------------------------------------------- §2.1


class TranslationDepths(NamedTuple):
    """What a pure learning translation fixes (eq. 18–21), in the solver's normalised frame.

    Attributes:
        z0: (N,) depths of the initial image up to scale, mean 1 (unitless).
        zt: (N,) depths of the translated image, same scale.
        g_t: (3,) the virtual translation ``g0^t`` of eq. (18): ``zt p_t = z0 p_0 + g_t``,
            normalised homogeneous coordinates in the depths' scale.
        singular_values: of the system of eq. (21): its largest, then its two smallest,
            descending; the last is ~0.
    """

    z0: np.ndarray
    zt: np.ndarray
    g_t: np.ndarray
    singular_values: np.ndarray


CYCLIC_ITERATIONS = 100
"""Most steps of the inverse subspace iteration of :func:`_cyclic_null_vector`."""


def _cyclic_null_vector(p0: np.ndarray, pt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smallest right singular vector of eq. (21)'s ``[B(pt) -B(p0)]``, in O(N).

    ``B(p)`` (below eq. 21) has, for feature ``k``, ``p_k`` in column ``k`` and
    ``-p_{k+1}`` in column ``k + 1`` (cyclically) of rows ``3k .. 3k+2``: the matrix is
    sparse, its Gram matrix cyclic block-tridiagonal. Inverse subspace iteration with a
    sparse LU of ``AᵀA + δ I`` (δ = 1e-12 of its mean diagonal; through the augmented
    system, so the condition number is not squared) and a Rayleigh–Ritz step on
    ``A`` itself (an SVD of ``A X``, so the smallest singular values are not squared)
    converges to the same vector as the dense SVD.

    Returns:
        The unit vector ``(zt, z0)`` and the singular values: the largest, then the two
        smallest, descending.
    """
    from scipy.sparse import bmat, csc_matrix, identity
    from scipy.sparse.linalg import eigsh, splu

    N = len(p0)
    k = np.arange(N)
    k1 = (k + 1) % N
    rows = np.tile((3 * k[:, None] + np.arange(3)).ravel(), 4)
    cols = np.concatenate([np.repeat(c, 3) for c in (k, k1, N + k, N + k1)])
    vals = np.concatenate([pt.ravel(), -pt[k1].ravel(), -p0.ravel(), p0[k1].ravel()])
    A = csc_matrix((vals, (rows, cols)), shape=(3 * N, 2 * N))
    H = (A.T @ A).tocsc()
    shift = 1e-12 * float(H.diagonal().mean())
    # (AᵀA + δ) y = x through the augmented system [[αI, A], [Aᵀ, -δ/α]] [r; y] = [0; -αx]:
    # its LU does not square A's condition number (the null vector stays exact to eps·cond).
    alpha = float(np.sqrt(shift))
    K = bmat([[alpha * identity(3 * N), A], [A.T, -(shift / alpha) * identity(2 * N)]])
    lu_aug = splu(csc_matrix(K))

    class _Solver:
        def solve(self, X: np.ndarray) -> np.ndarray:
            rhs = np.vstack([np.zeros((3 * N, X.shape[1])), -alpha * X])
            return np.asarray(lu_aug.solve(rhs)[3 * N :])

    lu = _Solver()
    X = np.linalg.qr(np.random.default_rng(0).normal(size=(2 * N, 3)))[0]
    previous, last = np.inf, np.zeros(2 * N)
    floor = 1e-15 * float(np.sqrt(H.diagonal().max()))
    for _ in range(CYCLIC_ITERATIONS):
        X = np.linalg.qr(lu.solve(X))[0]
        _, s, Vt = np.linalg.svd(A @ X, full_matrices=False)
        X = X @ Vt.T
        x = X[:, -1]
        moved = float(np.linalg.norm(x - np.sign(x @ last) * last))
        if moved <= 1e-11 and abs(s[1] - previous) <= 1e-8 * s[1] + floor:
            break
        previous, last = float(s[1]), x
    largest = float(
        np.sqrt(eigsh(H, k=1, which="LA", v0=np.ones(2 * N), return_eigenvectors=False)[0])
    )
    return X[:, -1], np.array([largest, s[1], s[2]])


def depths_from_translation(p0: np.ndarray, pt: np.ndarray) -> TranslationDepths:
    """Depths ``Z0, Zt`` up to scale from a pure translation, eq. (18)–(21).

    The null vector of eq. (21)'s sparse ``3N × 2N`` system ``[B(pt) -B(p0)]`` (cyclic
    differences of eq. 18 between consecutive features), computed in O(N) by
    :func:`_cyclic_null_vector` instead of a dense SVD.

    Args:
        p0: (N, 3) normalised homogeneous points of the initial image.
        pt: (N, 3) the same points after the pure translation.

    Raises:
        DegenerateGeometryError: a feature does not move (its depths are not fixed), or
            the system's null space is not one-dimensional.
    """
    N = len(p0)
    Q = np.stack([pt, -p0], axis=2)  # (N, 3, 2): the columns of zt_i and z0_i
    q = np.linalg.svd(Q, compute_uv=False)
    still = np.flatnonzero(q[:, 1] < RANK_TOL * q[:, 0])
    if len(still):
        msg = (
            f"translated: {len(still)} feature(s) (index {', '.join(map(str, still[:5]))}"
            f"{', ...' if len(still) > 5 else ''}) do not move between the initial and "
            "translated images, so this image does not fix their depths; it must show a pure "
            "translation of the end-effector from the initial pose, large enough and not along "
            "the line of sight"
        )
        raise DegenerateGeometryError(msg)
    x, s = _cyclic_null_vector(p0, pt)
    _check_null_space(
        s,
        "translated: this image does not fix the depths",
        "it must show a pure translation of the end-effector from the initial pose, large "
        "enough and not along the line of sight",
    )
    zt, z0 = x[:N], x[N:]
    scale = z0.mean()
    zt, z0 = zt / scale, z0 / scale
    if np.any(z0 <= 0) or np.any(zt <= 0):
        msg = (
            "translated: depths of mixed sign; the translated image is not a pure translation "
            "of the initial one, or the ids do not match between them"
        )
        raise ConditioningError(msg + NOISE_NOTE, remedy=Remedy.refine)
    g_t = np.mean(zt[:, None] * pt - z0[:, None] * p0, axis=0)
    return TranslationDepths(z0=z0, zt=zt, g_t=g_t, singular_values=s)


def _check_motion_signal(
    role: str, p0_px: np.ndarray, p_px: np.ndarray, fit: LinearFit, motion: str
) -> None:
    """Refuse a learning motion that pixel noise could explain.

    The features must move well beyond the residual of the model's fit (an estimate
    of the pixel noise): ``MIN_SIGNAL_TO_RESIDUAL`` times, RMS over the features.
    """
    moved = float(np.sqrt(np.mean(np.sum((p_px - p0_px) ** 2, axis=1))))
    noise = fit.residual_rms_px
    if moved < MIN_SIGNAL_TO_RESIDUAL * noise:
        msg = (
            f"{role}: a pure {motion} explains the motion of the features ({moved:.3g} px RMS) "
            f"only to {noise:.3g} px; make the learning {motion} larger (and pure) between the "
            f"initial and {role} images"
        )
        raise ConditioningError(msg + NOISE_NOTE, remedy=Remedy.refine)


def _check_parallax(p0_px: np.ndarray, pt_px: np.ndarray, fit: LinearFit) -> None:
    """Refuse features that one homography explains as well as the 3D model (coplanar).

    If a homography maps the initial image onto the translated one about as well as
    eq. (18) does, the features are (nearly) coplanar and eq. (23)–(24) have no
    unique solution.
    """
    homography = homography_residual_px(p0_px, pt_px)
    if homography < COPLANAR_RESIDUAL_RATIO * fit.residual_rms_px:
        msg = (
            f"features look coplanar: one homography maps initial onto translated to "
            f"{homography:.3g} px (RMS), as well as the 3D model ({fit.residual_rms_px:.3g} px); "
            "use a non-coplanar set of at least 6 features"
        )
        raise ConditioningError(msg + NOISE_NOTE, remedy=Remedy.refine)


# --------------------------------------------------------------------------- §2.2, §2.3


class ProjectiveMotion(NamedTuple):
    """``z_i p_i = G w_i + b`` (eq. 23, 24) in the solver's normalised frame.

    Attributes:
        G: (3, 3) projective rotation, real eigenvalue 1.
        b: (3,) offset, normalised homogeneous coordinates in the depths' scale.
        z: (N,) depths of the moved image, in the scale of ``w`` (initial depths mean 1).
        singular_values: of the linear system (3N × (12 + N)): its largest, then its smallest
            few (:func:`vplan_cli.core.separable.null_vector`), descending; the last is ~0.
    """

    G: np.ndarray
    b: np.ndarray
    z: np.ndarray
    singular_values: np.ndarray


def projective_motion(w0: np.ndarray, p: np.ndarray, role: str) -> ProjectiveMotion:
    """``G, b, z`` with ``z_i p_i = G w_i + b``, eq. (23) and (24), normalised to eigenvalue one.

    Args:
        w0: (N, 3) scaled initial points ``z_i^0 p_i^0`` (normalised frame).
        p: (N, 3) normalised homogeneous points of the moved image.
        role: the image's role, for messages.
    """
    N = len(w0)
    centre = w0.mean(axis=0)
    _, spread, axes = np.linalg.svd(w0 - centre, full_matrices=False)
    if spread[-1] / spread[0] < COPLANAR_TOL:
        msg = (
            f"features are coplanar (smallest spread {spread[-1] / spread[0]:.2g} of the "
            "largest): the projective motion is not defined; use a non-coplanar set of "
            "at least 6 features"
        )
        raise DegenerateGeometryError(msg)
    # Conditioning only (undone below): whiten the scaled points, w' = W (w - centre), and
    # normalise this image on its own, p' = Tp p; then z p' = (Tp G W^-1) w' + Tp (G c + b).
    W = np.diag(np.sqrt(N) / spread) @ axes
    Tp = normalising_similarity(p[:, :2] / p[:, 2:3])
    wn, pn = (w0 - centre) @ W.T, p @ Tp.T
    # per feature three rows (I3 ⊗ wn_i^T | I3) (vec G', b') - pn_i z_i, in O(N)
    M = np.zeros((N, 3, 12))
    for r in range(3):
        M[:, r, 3 * r : 3 * r + 3] = wn
        M[:, r, 9 + r] = 1.0
    sol = null_vector(M, -pn[:, :, None])
    x, s = np.concatenate([sol.m, sol.x[:, 0]]), sol.singular_values
    _check_null_space(
        s,
        f"{role}: the motion to this image is not determined",
        "check that the features are not coplanar and that the ids match the initial image",
    )
    Tp_inv = np.linalg.inv(Tp)
    x = np.concatenate([(Tp_inv @ x[:9].reshape(3, 3) @ W).ravel(), Tp_inv @ x[9:12], x[12:]])
    G, b, z = x[:9].reshape(3, 3), x[9:12], x[12:]
    alpha = _real_eigenvalue(G).real
    if abs(alpha) < np.finfo(float).eps:
        msg = f"{role}: the projective motion has no real eigenvalue to normalise by"
        raise ConditioningError(msg + NOISE_NOTE, remedy=Remedy.refine)
    G, b, z = G / alpha, b / alpha, z / alpha
    if np.any(z <= 0):
        msg = (
            f"{role}: depths of mixed sign; this image is not a rigid motion of the initial "
            "one, or the ids do not match"
        )
        raise ConditioningError(msg + NOISE_NOTE, remedy=Remedy.refine)
    return ProjectiveMotion(G=G, b=b - G @ centre, z=z, singular_values=s)


def virtual_image_point(
    G0r: np.ndarray, g_bar: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Solve ``(I - G0r) g0 = g_bar`` by SVD with κ = 0 (§2.2).

    ``I - G0r`` is singular along the rotation axis: the solutions form the line
    ``g0 + κ axis``; κ = 0 is the point of that line nearest the origin.

    Returns:
        The κ = 0 point, the axis direction (unit), the singular values of ``I - G0r``.
    """
    U, s, Vt = np.linalg.svd(np.eye(3) - G0r)
    g = U.T @ g_bar
    g0 = Vt.T @ np.array([g[0] / s[0], g[1] / s[1], 0.0])
    return g0, Vt[2], s


def rotation_estimate(
    w0: np.ndarray, pr: np.ndarray, role: str, T_inv: np.ndarray, pr_px: np.ndarray
) -> RotationEstimate:
    """``G0r``, ``g_bar`` and the axis line of one pure learning rotation (eq. 22–23).

    The κ = 0 point is taken in scaled pixel space, as the paper does.

    Raises:
        DegenerateGeometryError: the rotation is too small to define an axis.
    """
    motion = projective_motion(w0, pr, role)
    G, g_bar, z, s = motion.G, motion.b, motion.z, motion.singular_values
    residual = _pixel_residuals(w0 @ G.T + g_bar, pr_px, T_inv)
    p0_px = dehomogenise(w0 @ T_inv.T)
    _check_motion_signal(role, p0_px, pr_px, LinearFit(s, residual), "rotation")
    eig = np.linalg.eigvals(G)
    angle = rotation_angle_from_eigenvalues(eig)
    if np.degrees(angle) < MIN_ROTATION_DEG:
        msg = (
            f"{role}: the learning rotation of {np.degrees(angle):.3g} deg is too small to define "
            f"an axis; rotate the end-effector by more than {MIN_ROTATION_DEG:g} deg "
            "(20-40 deg works well)"
        )
        raise DegenerateGeometryError(msg, remedy=Remedy.centroid_center)
    T = np.linalg.inv(T_inv)
    g0_px, axis_px, s_axis = virtual_image_point(T_inv @ G @ T, T_inv @ g_bar)
    axis = T @ axis_px
    return RotationEstimate(
        G=G,
        g_bar=g_bar,
        depths=z,
        angle_rad=angle,
        eigenvalues=eig,
        axis=axis / np.linalg.norm(axis),
        point_on_axis=T @ g0_px,
        axis_singular_values=s_axis,
        fit=LinearFit(s, residual),
    )


def axes_intersection(
    first: RotationEstimate, second: RotationEstimate, w0: np.ndarray
) -> tuple[np.ndarray, float]:
    """Least-squares intersection of the two rotation axis lines (the ``origin`` centre).

    Minimises the summed squared distance to both lines ``a_k + λ d_k``,
    ``Σ (I - d d^T) x = Σ (I - d d^T) a``, measured in the frame that whitens the
    scaled feature cloud ``w0``: ``w = M Y`` is a linear image of the metric
    structure, so for a compact fixture whitening undoes most of the unknown
    ``M = K cR0`` and angles there are close to metric ones. The smallest
    eigenvalue of the matrix is ``1 - |cos φ|`` for axes at angle φ.

    Raises:
        DegenerateGeometryError: the axes are (nearly) parallel.
    """
    mean = w0.mean(axis=0)
    evals, evecs = np.linalg.eigh(np.cov((w0 - mean).T))
    W = evecs @ np.diag(evals**-0.5) @ evecs.T
    M = np.zeros((3, 3))
    rhs = np.zeros(3)
    for est in (first, second):
        d = W @ est.axis
        d /= np.linalg.norm(d)
        P = np.eye(3) - np.outer(d, d)
        M += P
        rhs += P @ (W @ (est.point_on_axis - mean))
    lam = np.linalg.eigvalsh(M)
    if lam[0] < 1 - np.cos(np.radians(MIN_AXES_ANGLE_DEG)):
        angle = np.degrees(np.arccos(np.clip(1 - lam[0], -1, 1)))
        msg = (
            f"rotated2: its axis is about {angle:.2g} deg from the axis of rotated (smallest "
            f"eigenvalue {lam[0]:.2g}); rotate about an axis at least {MIN_AXES_ANGLE_DEG:g} deg "
            "away (ideally perpendicular)"
        )
        raise ConditioningError(msg + NOISE_NOTE, remedy=Remedy.refine)
    return np.linalg.solve(W, np.linalg.solve(M, rhs)) + mean, float(lam[0])


def _check_geodesic_exists(G01: np.ndarray) -> np.ndarray:
    """Refuse a ``G01`` with negative real eigenvalues: it is not similar to a rotation.

    Returns the eigenvalues.

    A rotation by θ has eigenvalues ``1, e^{±jθ}``; noise can turn the pair into two real
    numbers. Positive ones still have the principal power of eq. (28); negative ones
    (the pair of a rotation near 180°, or a badly conditioned fit) have no real geodesic.
    """
    eig = np.linalg.eigvals(G01)
    real = np.abs(eig.imag) <= 1e-9 * np.abs(eig).max()
    if np.any(real & (eig.real < 0)):
        values = ", ".join(f"{e.real:.3g}{e.imag:+.3g}j" for e in eig)
        msg = (
            f"desired: the projective rotation G01 has negative real eigenvalues ({values}), "
            "so it is not similar to a rotation and has no geodesic: the desired rotation is "
            "near 180 deg, or the pixel noise is too large for the linear method (try larger "
            "learning motions or more features)"
        )
        raise ConditioningError(msg + NOISE_NOTE, remedy=Remedy.refine)
    return eig


# --------------------------------------------------------------------------- the whole of §2.1–2.3


def required_roles(center: Center) -> tuple[str, ...]:
    """The images a centre needs."""
    return {
        "centroid": REQUIRED_ROLES,
        "paper": (*REQUIRED_ROLES, ROTATION_ROLES[0]),
        "origin": (*REQUIRED_ROLES, *ROTATION_ROLES),
    }[center]


def checked_images(
    images: dict[str, dict[int, tuple[float, float]]], center: Center
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The ids and (N, 2) pixels of the images a centre needs (:func:`match_ids`).

    Raises:
        InputError: a needed image is missing, ids differ, or too few features.
    """
    center = Center(center)
    for role in required_roles(center):
        if role not in images:
            remedy = None if center is Center.centroid else Remedy.centroid_center
            msg = f"images.{role}: missing; the {center} centre needs it"
            raise InputError(msg, remedy=remedy)
    return match_ids({r: images[r] for r in required_roles(center)})


def reconstruct(
    images: dict[str, dict[int, tuple[float, float]]], center: Center = DEFAULT_CENTER
) -> ProjectiveReconstruction:
    """Recover ``G01``, ``g0``, ``g01`` and the depths of eq. (10) from the learning images.

    Args:
        images: per role, a map id -> (u, v) in pixels. Roles beyond those the centre
            needs (``required_roles``) are ignored.
        center: which point of the end-effector the plan moves in a straight line:
            ``paper`` (κ = 0 on the learning rotation axis, §2.2), ``centroid`` (the
            features' centroid), ``origin`` (the end-effector origin, from two rotations).

    Raises:
        InputError: a needed image is missing, ids differ, or the geometry is degenerate.
    """
    center = Center(center)
    ids, px = checked_images(images, center)
    T = normalising_similarity(np.vstack(list(px.values())))
    T_inv = np.linalg.inv(T)
    p = {role: homogeneous(uv) @ T.T for role, uv in px.items()}

    tr = depths_from_translation(p["initial"], p["translated"])
    z0 = tr.z0
    w0 = z0[:, None] * p["initial"]
    fits = {
        "translated": LinearFit(
            tr.singular_values, _pixel_residuals(w0 + tr.g_t, px["translated"], T_inv)
        )
    }
    _check_motion_signal(
        "translated", px["initial"], px["translated"], fits["translated"], "translation"
    )
    _check_parallax(px["initial"], px["translated"], fits["translated"])

    desired = projective_motion(w0, p["desired"], "desired")
    G01, b01, z1 = desired.G, desired.b, desired.z
    fits["desired"] = LinearFit(
        desired.singular_values, _pixel_residuals(w0 @ G01.T + b01, px["desired"], T_inv)
    )
    eig = _check_geodesic_exists(G01)

    rotations: dict[str, RotationEstimate] = {}
    for role in ROTATION_ROLES:
        if role in px:
            rotations[role] = rotation_estimate(w0, p[role], role, T_inv, px[role])
            fits[role] = rotations[role].fit

    axes_eig = None
    if center == "centroid":
        g0 = w0.mean(axis=0)
    elif center == "paper":
        g0 = rotations["rotated"].point_on_axis
    else:
        g0, axes_eig = axes_intersection(rotations["rotated"], rotations["rotated2"], w0)

    # eq. (24): z1 p1 = G01 (w0 - g0) + g_bar01 with g_bar01 = g0 + g01.
    g_bar01 = b01 + G01 @ g0
    g01 = g_bar01 - g0
    theta = rotation_angle_from_eigenvalues(eig)
    return ProjectiveReconstruction(
        ids=ids,
        center=center,
        initial_points=px["initial"],
        desired_points=px["desired"],
        initial_depths=z0,
        desired_depths=z1,
        G01=T_inv @ G01 @ T,
        g0=T_inv @ g0,
        g01=T_inv @ g01,
        normalisation=T,
        rotation_angle_rad=theta,
        G01_eigenvalues=eig,
        fits=fits,
        rotations=rotations,
        axes_min_eigenvalue=axes_eig,
    )
