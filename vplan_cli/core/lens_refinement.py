"""Radial lens terms estimated inside the maximum-likelihood refinement (``--distortion``).

The rigid model of :mod:`vplan_cli.core.refinement` images a camera-aligned point ``X`` at
``M X`` (``M = T K``, upper triangular, ``M33 = 1``), i.e. at the normalised point
``x = (X1/X3, X2/X3)`` mapped by ``K``. A real lens bends ``x`` first (core/lens.py,
plumb_bob radial terms): ``x_d = x (1 + k1 r² + k2 r⁴)``, ``r = |x|``, and the sensor
records ``K [x_d; 1]``. So the terms are centred on the *estimated* principal point and
measured in the *estimated* focal lengths' units, the only ones the learning images define;
they need a learning rotation (without one ``K`` is not fixed, see core/refinement.py).

``k1`` (and ``k2``) are appended to the refinement's parameter vector; their Jacobian
columns are analytic. Whether the images constrain them is read off those columns: the
part of each that the other parameters (``K``, structure, motions) cannot reproduce. When
the features cover only the middle of the image, ``r²`` varies little and radial
distortion looks like a change of focal length and depth; the refinement then refuses.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import OptimizeResult

from vplan_cli.core.geometry import homogeneous
from vplan_cli.core.lens import DistortionTerms, Lens, radial_lens
from vplan_cli.core.reconstruction import Center, ProjectiveReconstruction, rotation_estimate
from vplan_cli.core.refinement import (
    RefinementReport,
    RigidModel,
    _check_refinement_memory,
    _image_rms,
    _least_squares,
    _Problem,
    _rms,
    initial_model,
    projective_parameters,
    usable_images,
)
from vplan_cli.errors import DegenerateGeometryError, InputError, Remedy, StageError

RADIAL_TERMS: dict[DistortionTerms, int] = {DistortionTerms.k1: 1, DistortionTerms.k1k2: 2}
"""The number of radial terms of each choice."""

MIN_DISTORTION_SIGNAL = 0.01
"""Least fraction of a (column-normalised) distortion column of the Jacobian that the
other parameters cannot reproduce; below it the images do not constrain the term."""


K1_STARTS = (-0.2, -0.4)
"""Barrel distortions (webcams, wide lenses) the refinement also starts from."""

MAX_TERM_STD = 1.0
"""A term whose first-order standard deviation exceeds this is not determined by the images
(measured at σ = 0.5 px on well-spread scenes: up to 0.11 for k1, 0.44 for k2)."""

LENS_EVALUATIONS = 1000
"""Residual evaluations allowed to the first start (converged fits took 5-120)."""

ALTERNATIVE_BUDGET = 300
"""Residual evaluations allowed to each of the alternative starts."""


class _LensProblem(_Problem):
    """The refinement's problem with ``terms`` radial lens coefficients appended."""

    def __init__(
        self, px: dict[str, np.ndarray], T: np.ndarray, model: RigidModel, terms: int
    ) -> None:
        super().__init__(px, T, model)
        self.terms = terms
        self.i_k = np.arange(self.size, self.size + terms)
        self.size += terms

    def pack_lens(self, model: RigidModel, k: np.ndarray) -> np.ndarray:
        x = self.pack(model)
        x[self.i_k] = k
        return x

    def _distorted(self, X: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, ...]:
        xn = X[:, :2] / X[:, 2:3]
        r2 = (xn**2).sum(axis=1)
        powers = np.column_stack([r2 ** (j + 1) for j in range(self.terms)] or [r2[:, None][:, :0]])
        a = 1.0 + powers @ k
        da = np.zeros_like(r2)
        for j in range(self.terms):
            da += (j + 1) * k[j] * r2**j
        return xn, r2, powers, a, da, xn * a[:, None]

    def lens_residuals(self, model: RigidModel, k: np.ndarray) -> dict[str, np.ndarray]:
        """Per image, (N, 2) reprojection errors in pixels through the lens."""
        M = model.M
        out: dict[str, np.ndarray] = {}
        for role in self.roles:
            xd = self._distorted(model.points(role), k)[-1]
            out[role] = (xd @ M[:2, :2].T + M[:2, 2] - self.q[role]) / self.scale
        return out

    def residuals(self, x: np.ndarray) -> np.ndarray:
        model = self.unpack(x)
        parts = [r.ravel() for r in self.lens_residuals(model, x[self.i_k]).values()]
        base = super().residuals(x)
        return np.concatenate([*parts, base[len(base) - self.gauge_rows :]])

    @property
    def extra_index(self) -> np.ndarray:
        """The lens terms' positions: global unknowns of the arrow structure (core/schur.py)."""
        return self.i_k

    def point_derivatives(
        self, x: np.ndarray, M: np.ndarray, X: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = len(X)
        xn, _, powers, a, da, xd = self._distorted(X, x[self.i_k])
        A2 = M[:2, :2] / self.scale
        Jd = a[:, None, None] * np.eye(2) + 2.0 * da[:, None, None] * xn[:, :, None] * xn[:, None]
        Pn = np.zeros((n, 2, 3))
        Pn[:, 0, 0] = Pn[:, 1, 1] = 1.0 / X[:, 2]
        Pn[:, :, 2] = -xn / X[:, 2:3]
        PM = A2 @ Jd @ Pn
        PdM = np.zeros((n, 2, 5))
        PdM[:, 0, :2] = xd
        PdM[:, 0, 2] = 1.0
        PdM[:, 1, 3] = xd[:, 1]
        PdM[:, 1, 4] = 1.0
        PdM /= self.scale
        Pk = np.zeros((n, 2, self.terms))
        for j in range(self.terms):
            Pk[:, :, j] = (xn * powers[:, j : j + 1]) @ A2.T
        return PdM, PM, Pk

    def inverse_diagonal(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The lens terms' entries of ``(JᵀJ)⁻¹`` and their Jacobian columns' norms.

        From the Schur complement (core/schur.py): the lens terms are global unknowns.
        """
        J = self.arrow_jacobian(x)
        F = J.factor(0.0, 0.0)
        local = np.searchsorted(self.global_index, self.i_k)
        Sinv = F.inverse_reduced()
        norms = J.column_norms()[0][local]
        return np.diagonal(Sinv)[local], norms


def distortion_signal(problem: _LensProblem, x: np.ndarray) -> np.ndarray:
    """Per lens term: how much of its Jacobian column the other columns cannot reproduce.

    The fraction of its (unit-normalised) direction outside the span of the other columns
    (1: independent, 0: absorbed): ``1 / (|J_c| sqrt((JᵀJ)⁻¹_cc))``, the residual of the
    regression of the column on the others, from the Schur complement (linear in N).
    """
    diag, norms = problem.inverse_diagonal(x)
    with np.errstate(all="ignore"):
        signal = 1.0 / (norms * np.sqrt(diag))
    return np.asarray(np.where((diag > 0) & np.isfinite(signal), np.minimum(signal, 1.0), 0.0))


def with_rotations(
    rec: ProjectiveReconstruction, px: dict[str, np.ndarray]
) -> ProjectiveReconstruction:
    """``rec`` with the linear estimates (eq. 22–23) of the rotation images it lacks.

    Every rotation image in ``px`` that it lacks (``--center centroid`` needs none, the lens
    terms need ``K`` and so a rotation).
    A rotation too small or too noisy to estimate is left out.
    """
    T = rec.normalisation
    T_inv = np.linalg.inv(T)
    w0 = rec.initial_depths[:, None] * (homogeneous(px["initial"]) @ T.T)
    rotations = dict(rec.rotations)
    for role in ("rotated", "rotated2"):
        if role in px and role not in rotations:
            try:
                rotations[role] = rotation_estimate(
                    w0, homogeneous(px[role]) @ T.T, role, T_inv, px[role]
                )
            except DegenerateGeometryError:
                continue
    return replace(rec, rotations=rotations)


def _best_start(
    px: dict[str, np.ndarray],
    T: np.ndarray,
    model0: RigidModel,
    problem: _LensProblem,
    budget: int,
    k_start: np.ndarray,
    extra: list[tuple[RigidModel, np.ndarray]] | None = None,
) -> tuple[OptimizeResult, _LensProblem]:
    """The lowest-cost converged solution from several starts, and its problem.

    Strong barrel distortion has local minima near the linear start, which took the
    distorted points for pinhole ones. The starts:
    all terms from zero; k1 from each of :data:`K1_STARTS`; the pinhole refinement, then k1,
    then (for two terms) k1 and k2; k1 alone from zero, then both; and the ``extra`` starts
    (rigid models of points undistorted by guessed lenses, with those lenses' k).

    Each ``extra`` start has its own problem: with one rotation the gauge (the origin along
    the rotation's axis) is that start's, not ``model0``'s, whose axis may be far from it
    and whose gauge then pulls the start into a false minimum.
    """
    terms = problem.terms
    results = [(_least_squares(problem, problem.pack_lens(model0, k_start), budget), problem)]
    budget = min(budget, ALTERNATIVE_BUDGET)
    for model, k in extra or []:
        own = _LensProblem(px, T, model, terms)
        results.append((_least_squares(own, own.pack_lens(model, k), budget), own))
    if np.any(k_start):
        x = problem.pack_lens(model0, np.zeros(terms))
        results.append((_least_squares(problem, x, budget), problem))
    for k1 in K1_STARTS:
        k = np.zeros(terms)
        k[0] = k1
        results.append((_least_squares(problem, problem.pack_lens(model0, k), budget), problem))
    for pinhole_first in (True, False):
        model = model0
        if pinhole_first:
            pin = _LensProblem(px, T, model0, 0)
            model = pin.unpack(_least_squares(pin, pin.pack_lens(model0, np.zeros(0)), budget).x)
        first = _LensProblem(px, T, model0, 1)
        r1 = _least_squares(first, first.pack_lens(model, np.zeros(1)), budget)
        if terms == 1:
            results.append((r1, first))
            continue
        k = np.array([r1.x[first.i_k][0], 0.0])
        x = problem.pack_lens(first.unpack(r1.x), k)
        results.append((_least_squares(problem, x, budget), problem))
    ok = [(r, p) for r, p in results if r.status > 0 and np.isfinite(r.cost)]
    return min(ok, key=lambda rp: float(rp[0].cost)) if ok else results[0]


def _refuse(signal: np.ndarray, model: RigidModel, problem: _LensProblem) -> None:
    radius = max(
        float(np.hypot(*(X[:, :2] / X[:, 2:3]).T).max())
        for X in (model.points(role) for role in problem.roles)
    )
    names = ("k1", "k2")[: problem.terms]
    msg = (
        "the features span too little of the image to estimate the lens: "
        + ", ".join(f"{n} {s:.2g}" for n, s in zip(names, signal, strict=True))
        + f" of its Jacobian column is independent of the other parameters (need "
        f"{MIN_DISTORTION_SIGNAL:g}; the features reach a normalised radius of "
        f"{radius:.2f}): spread the features and learning motions over more of the image, "
        "or give the lens (the features file's camera key)"
    )
    raise DegenerateGeometryError(
        msg, remedy=Remedy.fewer_lens_terms if problem.terms > 1 else None
    )


@dataclass(frozen=True)
class GuessedStart:
    """Points undistorted by a guessed lens, on which the linear steps succeeded."""

    images: dict[str, np.ndarray]
    lens: Lens


GUESSED_K1 = (-0.1, -0.2, -0.3, -0.4)
"""Radial terms tried, in units of the points' spread, when the linear steps refuse the
distorted points."""


def _guess_lenses(images: dict[str, dict[int, tuple[float, float]]]) -> list[Lens]:
    """The guessed barrel lenses: centred on the mean of all points, unit their spread."""
    every = np.array([uv for pts in images.values() for uv in pts.values()], dtype=float)
    centre = every.mean(axis=0)
    spread = float(np.linalg.norm(every - centre, axis=1).max()) / 0.8
    K = np.array([[spread, 0.0, centre[0]], [0.0, spread, centre[1]], [0.0, 0.0, 1.0]])
    return [radial_lens(K, np.array([k1])) for k1 in GUESSED_K1]


def _through(
    lens: Lens, images: dict[str, dict[int, tuple[float, float]]], center: Center
) -> tuple[ProjectiveReconstruction, GuessedStart]:
    """The linear reconstruction of the points undistorted by ``lens``.

    With every rotation it can estimate.
    """
    from vplan_cli.core.lens import undistort_images
    from vplan_cli.core.reconstruction import reconstruct

    warped = undistort_images(lens, images)
    rec = reconstruct(warped, center)
    px = usable_images(warped, rec.ids)
    return with_rotations(rec, px), GuessedStart(images=px, lens=lens)


def _guessed_models(
    images: dict[str, dict[int, tuple[float, float]]],
    center: Center,
    T: np.ndarray,
    rot_roles: set[str],
    terms: int,
) -> list[tuple[RigidModel, np.ndarray]]:
    """Rigid models (in the normalised frame ``T``) and k of every acceptable guessed lens.

    A guessed lens is acceptable when the linear steps accept its undistorted points with at
    least the same rotations (the distorted points may hide one that the undistorted ones
    show; the problem uses only ``rot_roles``).
    """
    out = []
    for lens in _guess_lenses(images):
        try:
            rec, start = _through(lens, images, center)
            if not rot_roles <= set(rec.rotations):
                continue
            model = initial_model(start.images, rec)
        except DegenerateGeometryError:
            continue
        if not rot_roles <= set(model.rotations):
            continue
        M = T @ np.linalg.inv(rec.normalisation) @ model.M
        model = replace(model, M=M, rotations={r: model.rotations[r] for r in rot_roles})
        f = float((np.linalg.inv(T) @ model.M)[0, 0])
        k = np.zeros(terms)
        k[0] = lens.D[0] * (f / lens.K[0, 0]) ** 2
        out.append((model, k))
    return out


def linear_through_guess(
    images: dict[str, dict[int, tuple[float, float]]],
    center: Center,
    need_rotation: bool = False,
) -> tuple[ProjectiveReconstruction, GuessedStart]:
    """The linear reconstruction of points undistorted by a guessed barrel lens.

    The linear steps take the distorted points for pinhole ones and may then refuse them
    (depths of mixed sign). The guess: centred on the mean of all points, its unit the
    points' spread (the farthest at radius 0.8), ``k1`` from :data:`GUESSED_K1` in turn.
    Only a start for :func:`refine_with_distortion`, which refits everything.

    ``need_rotation``: also a learning rotation must be estimable from the points.

    Raises:
        DegenerateGeometryError: the linear steps refuse every guess (the first error).
    """
    first: DegenerateGeometryError | None = None
    for lens in _guess_lenses(images):
        try:
            rec, start = _through(lens, images, center)
        except DegenerateGeometryError as err:
            first = first or err
            continue
        if need_rotation and not rec.rotations:
            first = first or DegenerateGeometryError("no learning rotation could be estimated")
            continue
        return rec, start
    assert first is not None
    raise first


def refine_with_distortion(
    ids: np.ndarray,
    px: dict[str, np.ndarray],
    rec: ProjectiveReconstruction,
    terms: int,
    max_evaluations: int | None = None,
    start: GuessedStart | None = None,
) -> tuple[ProjectiveReconstruction, RefinementReport, Lens]:
    """The refinement of :func:`refine_reconstruction` with ``terms`` radial lens terms.

    ``start``: ``rec`` was found on points undistorted by a guessed lens
    (:func:`linear_through_guess`); the rigid model starts from those, ``k1`` from the guess.

    Returns:
        The reconstruction in the estimated lens's ideal pixels (observed initial and
        desired points undistorted by it), the report (with the terms and their standard
        deviations) and the estimated lens (estimated ``K``, plumb_bob ``[k1, k2, 0, 0, 0]``).

    Raises:
        InputError: no learning rotation (``K``, and so the terms' centre, is not fixed).
        DegenerateGeometryError: the images do not constrain the terms.
        StageError: no convergence.
    """
    if terms not in (1, 2):
        msg = f"refinement: 1 or 2 radial terms, got {terms}"
        raise InputError(msg)
    if not np.array_equal(np.asarray(ids), rec.ids):
        msg = "refinement: the ids differ from those of the linear reconstruction"
        raise InputError(msg)
    _check_refinement_memory(len(ids), len(px), terms)
    start_px = px if start is None else start.images
    rec = with_rotations(rec, start_px)
    maps = {
        role: {int(i): (float(u), float(v)) for i, (u, v) in zip(ids, uv, strict=True)}
        for role, uv in px.items()
    }
    if not rec.rotations and start is None and any(r in px for r in ("rotated", "rotated2")):
        # the rotation images exist but the distorted points hid the rotation: retry through
        # a guessed lens
        try:
            rec, start = linear_through_guess(maps, rec.center, need_rotation=True)
            start_px = start.images
        except DegenerateGeometryError:
            pass
    if not rec.rotations:
        msg = (
            "estimating the lens needs a learning rotation (a rotated image): without one the "
            "intrinsics the radial terms are centred on are not fixed; add a rotated image "
            "or give the lens (the features file's camera key)"
        )
        raise InputError(msg)
    needed = {"initial", "translated", "desired"} | set(rec.rotations)
    if missing := sorted(needed - set(px)):
        msg = f"refinement: images {missing} missing"
        raise InputError(msg)
    model0 = initial_model(start_px, rec)
    problem = _LensProblem(px, rec.normalisation, model0, terms)
    budget = LENS_EVALUATIONS if max_evaluations is None else max_evaluations
    k_start = np.zeros(terms)
    if start is not None:  # the guess's k1 in the start's focal-length units
        f = float((np.linalg.inv(rec.normalisation) @ model0.M)[0, 0])
        k_start[0] = start.lens.D[0] * (f / start.lens.K[0, 0]) ** 2
    initial = problem.lens_residuals(model0, k_start)
    x0 = problem.pack_lens(model0, k_start)
    with np.errstate(all="ignore"):
        signal0 = distortion_signal(problem, x0)
    if signal0.min() < MIN_DISTORTION_SIGNAL / 10:  # hopeless already at the start
        _refuse(signal0, model0, problem)
    extra = _guessed_models(maps, rec.center, rec.normalisation, set(model0.rotations), terms)
    result, problem = _best_start(px, rec.normalisation, model0, problem, budget, k_start, extra)
    model = problem.unpack(result.x)
    k = result.x[problem.i_k].copy()
    final = problem.lens_residuals(model, k)
    initial_rms, final_rms = _rms(initial), _rms(final)
    with np.errstate(all="ignore"):
        finite = np.all(np.isfinite(problem.residuals(result.x)))
        signal = distortion_signal(problem, result.x) if finite else None
    if signal is not None and signal.min() < MIN_DISTORTION_SIGNAL:
        _refuse(signal, model, problem)  # unconstrained terms also keep LM from converging
    if result.status <= 0 or not np.isfinite(final_rms) or signal is None:
        msg = (
            f"refinement with lens terms did not converge in {result.nfev} evaluations "
            f"(reprojection RMS {initial_rms:.3g} -> {final_rms:.3g} px: {result.message})"
        )
        raise StageError(msg, remedy=Remedy.linear)
    m = len(result.fun)
    dof = max(m - (problem.size - problem.gauge_rows), 1)
    sigma2 = float(sum((r**2).sum() for r in final.values())) / dof
    std = np.sqrt(np.maximum(problem.inverse_diagonal(result.x)[0], 0.0) * sigma2)
    if np.any(std > MAX_TERM_STD):
        names = ("k1", "k2")[:terms]
        msg = (
            "the images do not determine the lens: "
            + ", ".join(f"{n} {v:.3g} ± {d:.2g}" for n, v, d in zip(names, k, std, strict=True))
            + f" (a standard deviation above {MAX_TERM_STD:g}); add features, a second learning "
            "rotation or larger motions, or give the lens (the features file's camera key)"
        )
        raise DegenerateGeometryError(msg, remedy=Remedy.fewer_lens_terms if terms > 1 else None)
    T_inv = np.linalg.inv(rec.normalisation)
    K = T_inv @ model.M
    K = K / K[2, 2]
    lens = radial_lens(K, k)
    refined = projective_parameters(model, rec)
    try:
        ideal_initial = lens.undistort(px["initial"])
        ideal_desired = lens.undistort(px["desired"])
    except DegenerateGeometryError as err:
        msg = f"the estimated lens does not invert at the observed points: {err.message}"
        raise StageError(msg) from None
    refined = replace(refined, initial_points=ideal_initial, desired_points=ideal_desired)
    report = RefinementReport(
        roles=problem.roles,
        initial_rms_px=initial_rms,
        final_rms_px=final_rms,
        image_rms_px=_image_rms(final),
        evaluations=int(result.nfev),
        iterations=int(result.njev or 0),
        status=int(result.status),
        message=str(result.message),
        intrinsics=K,
        distortion=k,
        distortion_std=std,
    )
    return refined, report, lens
