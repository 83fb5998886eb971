"""The structured refinement (core/schur.py) against the dense computation it replaced.

The references here are the previous implementation: scipy's ``least_squares(method="lm")``
on the dense Jacobian (MINPACK), and the uncertainty from ``pinv`` of the dense Jacobian
with central differences over every parameter. On small random scenes both must agree
to rounding: the same evaluations and statuses, the same minimum, the same covariance.
"""

from __future__ import annotations

from collections.abc import Iterator
from unittest import mock

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, reject, settings
from hypothesis import strategies as st
from scipy.optimize import OptimizeResult, least_squares

from tests.scenes import TrueScene, true_scenes
from vplan_cli.core import refinement
from vplan_cli.core.geometry import homogeneous
from vplan_cli.core.lens import radial_lens
from vplan_cli.core.lens_refinement import _LensProblem, distortion_signal
from vplan_cli.core.planning import (
    PlanCovariance,
    plan_arrays,
    plan_reconstruction,
    plan_std_px,
    sigmas_for,
)
from vplan_cli.core.reconstruction import Center, LinearFit, ProjectiveReconstruction, reconstruct
from vplan_cli.core.refinement import (
    DENSE_COVARIANCE_FEATURES,
    RefinementReport,
    _Problem,
    _starts,
    _uncertainty,
    projective_parameters,
    refine_reconstruction,
    refinement_bytes,
    usable_images,
)
from vplan_cli.core.refinement import _least_squares as schur_refinement
from vplan_cli.core.schur import levenberg_marquardt
from vplan_cli.errors import VplanError

CASES = settings(
    max_examples=4,
    # no shrinking: a shrunk scene is degenerate, and shrinking one takes minutes
    phases=[Phase.explicit, Phase.reuse, Phase.generate],
    deadline=None,
    suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow],
)


def dense_least_squares(
    problem: _Problem, x0: np.ndarray, evaluations: int, tol: float = refinement.TOLERANCE
) -> OptimizeResult:
    """The previous solver: MINPACK on the dense Jacobian."""
    with np.errstate(all="ignore"):
        return least_squares(
            problem.residuals,
            x0,
            jac=problem.jacobian,
            method="lm",
            x_scale="jac",
            ftol=tol,
            xtol=tol,
            gtol=tol,
            max_nfev=evaluations,
        )


TIGHT = 1e-15
"""Tolerances at rounding: ``ftol = 1e-10`` stops where the cost is flat to 1e-10, which
leaves weakly determined parameters free by about ``sqrt(1e-10)`` of their spread, so two
correct solvers agree on the minimum to 1e-8 only when both are run to rounding."""


def schur_least_squares(problem: _Problem, x0: np.ndarray, evaluations: int) -> OptimizeResult:
    with np.errstate(all="ignore"):
        return levenberg_marquardt(problem, x0, evaluations, TIGHT, TIGHT, TIGHT)


def dense_uncertainty(
    problem: _Problem,
    x: np.ndarray,
    rec: ProjectiveReconstruction,
    fits: dict[str, LinearFit],
    step: float = 1e-6,
) -> tuple[float, np.ndarray, np.ndarray]:
    """The previous uncertainty: (noise, desired std, the whole plan covariance).

    The model's derivatives are central differences of relative ``step``.
    """
    J = problem.jacobian(x)
    m = J.shape[0] - problem.gauge_rows
    r = problem.residuals(x)[:m]
    free = problem.size - problem.gauge_rows - (0 if problem.rot_roles else 1)
    noise = float(np.sqrt(np.sum(r**2) / max(m - free, 1)))
    J_pinv = np.linalg.pinv(J, rcond=1e-12)[:, :m]
    n = problem.n
    k_desired = problem.roles.index("desired")
    J_desired = J[2 * n * k_desired : 2 * n * (k_desired + 1)]
    cov_desired = noise**2 * (J_desired @ J_pinv) @ (J_desired @ J_pinv).T
    desired_std = np.sqrt(np.diag(cov_desired).reshape(n, 2).mean(axis=1))

    def model_part(xv: np.ndarray) -> np.ndarray:
        refined = projective_parameters(problem.unpack(xv), rec, fits)
        return np.concatenate(
            [refined.G01.ravel(), refined.g0, refined.g01, refined.initial_depths]
        )

    base = model_part(x)
    D_model = np.empty((len(base), problem.size))
    for j in range(problem.size):
        h = step * max(1.0, abs(float(x[j])))
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        D_model[:, j] = (model_part(xp) - model_part(xm)) / (2 * h)
    D = np.zeros((len(base) + 4 * n, m))
    D[: len(base)] = D_model @ J_pinv
    k_initial = problem.roles.index("initial")
    D[len(base) + np.arange(2 * n), 2 * n * k_initial + np.arange(2 * n)] = 1.0
    D[len(base) + 2 * n + np.arange(2 * n), 2 * n * k_desired + np.arange(2 * n)] = 1.0
    return noise, desired_std, noise**2 * D @ D.T


def scaled_condition(J: np.ndarray) -> float:
    """Condition number of ``J`` with unit columns (what the solvers see)."""
    sv = np.linalg.svd(J / np.linalg.norm(J, axis=0), compute_uv=False)
    return float(sv[0] / sv[-1])


def noisy_images(
    scene: TrueScene, sigma: float, seed: int, roles: int
) -> dict[str, dict[int, tuple[float, float]]]:
    rng = np.random.default_rng(seed)
    keep = ("initial", "translated", "desired", "rotated", "rotated2")[:roles]
    return {
        role: {
            int(i): (float(u), float(v))
            for i, (u, v) in zip(scene.ids, uv + rng.normal(0, sigma, uv.shape), strict=True)
        }
        for role, uv in scene.images.items()
        if role in keep
    }


CENTRE_ROLES = {Center.centroid: 3, Center.paper: 4, Center.origin: 5}


def linear_or_skip(
    images: dict[str, dict[int, tuple[float, float]]], center: Center
) -> ProjectiveReconstruction:
    try:
        return reconstruct(images, center)
    except VplanError:
        reject()  # rare; the draw is not the point
        raise


def problems(
    images: dict[str, dict[int, tuple[float, float]]], rec: ProjectiveReconstruction
) -> Iterator[tuple[_Problem, np.ndarray]]:
    px = usable_images(images, rec.ids)
    for _, model in _starts(px, rec.normalisation, rec)[:2]:
        problem = _Problem(px, rec.normalisation, model)
        yield problem, problem.pack(model)


def relative(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / max(float(np.abs(b).max()), 1e-300))


@CASES
@given(
    scene=true_scenes(),
    center=st.sampled_from(list(CENTRE_ROLES)),
    sigma=st.sampled_from([0.0, 0.5]),
    seed=st.integers(0, 1000),
)
def test_structured_levenberg_marquardt_is_minpack(
    scene: TrueScene, center: Center, sigma: float, seed: int
) -> None:
    """Every start: the same evaluations and minimum as MINPACK on the dense Jacobian.

    (Noise-free, both stop at rounding: the cost is compared to rounding there.)
    """
    images = noisy_images(scene, sigma, seed, CENTRE_ROLES[center])
    rec = linear_or_skip(images, center)
    for problem, x0 in problems(images, rec):
        probe_dense = dense_least_squares(problem, x0, refinement.PROBE_EVALUATIONS)
        probe = schur_refinement(problem, x0, refinement.PROBE_EVALUATIONS)
        if sigma > 0:  # (noise-free, both stop at rounding, after however many evaluations)
            assert probe.nfev == probe_dense.nfev
        dense = dense_least_squares(problem, x0, 400)
        ours = schur_refinement(problem, x0, 400)
        if dense.status > 0 and ours.status > 0:  # (else a crawl along the near-affine valley)
            assert abs(ours.cost - dense.cost) <= 1e-9 * dense.cost + 1e-20 * len(dense.fun)
        dense = dense_least_squares(problem, x0, 600, TIGHT)
        ours = schur_least_squares(problem, x0, 600)
        if dense.status <= 0 or ours.status <= 0:
            continue  # a crawl along the near-affine valley: the cut-off point is arbitrary
        floor = 1e-20 * len(dense.fun)  # noise-free: both at rounding (1e-10 px residuals)
        assert abs(ours.cost - dense.cost) <= 1e-8 * dense.cost + floor
        images_dense = problem.image_residuals(problem.unpack(dense.x))
        images_ours = problem.image_residuals(problem.unpack(ours.x))
        q = np.concatenate([problem.q[r] for r in problem.roles]) / problem.scale
        w_dense = q + np.concatenate([images_dense[r] for r in problem.roles])
        w_ours = q + np.concatenate([images_ours[r] for r in problem.roles])
        assert relative(w_ours, w_dense) < 1e-8  # the reprojected images
        if problem.rot_roles and sigma > 0:  # (without a rotation one stretch of M is free;
            # noise-free, both fit exactly, and a nearly degenerate draw leaves x loose)
            # a least-squares minimum with a residual is fixed only to about eps cond(J)^2
            # (the classic perturbation bound): both round there (measured up to 1.6e-7)
            cond = scaled_condition(problem.jacobian(dense.x))
            assert relative(ours.x, dense.x) < max(1e-7, 10 * np.finfo(float).eps * cond**2)


@settings(CASES, max_examples=3)
@given(
    scene=true_scenes(),
    center=st.sampled_from(list(CENTRE_ROLES)),
    sigma=st.sampled_from([0.0, 0.5]),
    seed=st.integers(0, 1000),
)
def test_refined_plan_is_the_one_of_the_dense_solver(
    scene: TrueScene, center: Center, sigma: float, seed: int
) -> None:
    """The whole multi-start refinement: the same parameters and waypoints as the dense one."""
    images = noisy_images(scene, sigma, seed, CENTRE_ROLES[center])
    rec = linear_or_skip(images, center)
    px = usable_images(images, rec.ids)
    sigmas = sigmas_for(10)
    out: dict[str, tuple[object, object, object]] = {}
    for solver in ("dense", "schur"):
        with mock.patch(
            "vplan_cli.core.refinement._least_squares",
            dense_least_squares if solver == "dense" else schur_refinement,
        ):
            try:
                refined, report = refine_reconstruction(rec.ids, px, rec)
                out[solver] = (refined, report, plan_reconstruction(refined, sigmas))
            except VplanError as err:
                out[solver] = (None, None, type(err))
    if out["dense"][0] is None:
        assert out["schur"][0] is None
        assert out["schur"][2] is out["dense"][2]
        return
    (a, ra, ua), (b, rb, ub) = out["schur"], out["dense"]
    assert isinstance(a, ProjectiveReconstruction)
    assert isinstance(b, ProjectiveReconstruction)
    assert isinstance(ra, RefinementReport)
    assert isinstance(rb, RefinementReport)
    if rb.status == refinement.FLAT_STATUS:
        return  # accepted on a flat valley: both stop where the cost no longer moves
    if sigma == 0:  # both exact (the finalists tie at rounding, so either start may win)
        assert ra.final_rms_px < 1e-8
        assert rb.final_rms_px < 1e-8
        span = float(np.ptp(px["initial"], axis=0).max())
        np.testing.assert_allclose(np.asarray(ua), np.asarray(ub), atol=1e-8 * span)
        return
    assert ra.start == rb.start
    # both stop where a step's relative reduction of the cost falls below ftol = 1e-10 (not
    # at the same rounding point): in a valley where LM converges linearly at a rate r the
    # cost left is up to ftol r / (1 - r), tens of ftol for r 0.95..0.99 (measured: 2.9e-9
    # in RMS on one draw, center=paper, sigma=0.5, seed=849); the weakly determined
    # parameters agree to about sqrt(ftol)
    assert abs(ra.final_rms_px - rb.final_rms_px) <= 1e-8 * rb.final_rms_px
    assert relative(a.G01, b.G01) < 1e-5
    assert relative(np.r_[a.g0, a.g01], np.r_[b.g0, b.g01]) < 1e-5  # g01 ~ 0 without a motion
    for name in ("initial_depths", "desired_depths"):
        assert relative(getattr(a, name), getattr(b, name)) < 1e-5, name
    assert relative(np.asarray(ua), np.asarray(ub)) < 1e-5
    assert ra.uncertainty is not None
    assert rb.uncertainty is not None
    assert ra.uncertainty.noise_px == pytest.approx(rb.uncertainty.noise_px, rel=1e-9, abs=1e-9)


@CASES
@given(
    scene=true_scenes(),
    center=st.sampled_from(list(CENTRE_ROLES)),
    seed=st.integers(0, 1000),
)
def test_uncertainty_by_blocks_is_the_dense_one(
    scene: TrueScene, center: Center, seed: int
) -> None:
    """noise, desired_std_px, plan_covariance and its blocks: as from the dense pseudo-inverse."""
    images = noisy_images(scene, 0.5, seed, CENTRE_ROLES[center])
    rec = linear_or_skip(images, center)
    px = usable_images(images, rec.ids)
    # at the minimum the refinement reports (its uncertainty is never taken elsewhere)
    fitted = [(schur_refinement(p, x0, 400), p) for p, x0 in problems(images, rec)]
    converged = [(r.cost, k, r.x, p) for k, (r, p) in enumerate(fitted) if r.status > 0]
    if not converged:
        reject()
    _, _, x, problem = min(converged, key=lambda c: (c[0], c[1]))
    fits: dict[str, LinearFit] = {
        r: LinearFit(np.zeros(0), np.ones(problem.n)) for r in problem.roles
    }
    del px
    try:
        ours = _uncertainty(problem, x, rec, fits)
    except VplanError:
        reject()  # this start's minimum is not a valid reconstruction
        raise
    noise, desired_std, dense = dense_uncertainty(problem, x, rec, fits)
    assert ours.noise_px == pytest.approx(noise, rel=1e-12)
    # ~1e-8: both round at eps * cond(J) (the square-root form of the Schur complement keeps
    # the conditioning of J)
    tol = 5e-8
    assert relative(ours.desired_std_px, desired_std) < tol
    # the plan covariances also carry the error of their central differences: both take
    # them at the same relative step, the dense one along every parameter, ours along the
    # globals and the mean feature (refinement._global_plan_jacobian), so they may differ by
    # that error, which the reference at twice the step measures (about 1e-9 on most draws;
    # 2e-5 on a paper-centre draw whose plan moves fast with the model, where the two agreed
    # to 7e-8)
    _, _, dense_2h = dense_uncertainty(problem, x, rec, fits, step=2e-6)
    tol = max(tol, relative(dense, dense_2h))
    assert ours.plan_covariance is not None
    assert relative(ours.plan_covariance, dense) < tol
    blocks = PlanCovariance.of_dense(dense, problem.n)
    assert relative(ours.plan_blocks.global_block, blocks.global_block) < tol
    assert relative(ours.plan_blocks.cross, blocks.cross) < tol
    assert relative(ours.plan_blocks.features, blocks.features) < tol
    # and the blocks are exactly those of our own whole matrix
    own = PlanCovariance.of_dense(ours.plan_covariance, problem.n)
    for name in ("global_block", "cross", "features"):
        assert relative(getattr(ours.plan_blocks, name), getattr(own, name)) < tol, name


def test_plan_std_from_blocks_is_the_one_from_the_whole_matrix() -> None:
    rng = np.random.default_rng(3)
    from tests.scenes import realistic_scene

    scene = realistic_scene()
    images = noisy_images(scene, 0.5, 2, 5)
    rec, report = refine_reconstruction(
        reconstruct(images, Center.origin).ids,
        usable_images(images, reconstruct(images, Center.origin).ids),
        reconstruct(images, Center.origin),
    )
    u = report.uncertainty
    assert u is not None
    assert u.plan_covariance is not None
    sigmas = sigmas_for(7)
    arrays = plan_arrays(rec)
    whole = plan_std_px(arrays, sigmas, u.plan_covariance)
    by_blocks = plan_std_px(arrays, sigmas, u.plan_blocks)
    np.testing.assert_allclose(by_blocks, whole, rtol=1e-9)
    # the cross-feature entries of the whole matrix do not matter to plan
    C = u.plan_covariance.copy()
    n = len(rec.ids)
    i, j = rng.integers(0, n, 2)
    C[15 + i, 15 + (j + 1) % n if i == j else 15 + j] += 1.0
    np.testing.assert_allclose(plan_std_px(arrays, sigmas, C), whole, rtol=1e-12)


def test_the_whole_covariance_is_left_out_above_its_limit(monkeypatch: pytest.MonkeyPatch) -> None:
    from tests.scenes import realistic_scene
    from vplan_cli.io.params import Params

    scene = realistic_scene()
    images = noisy_images(scene, 0.5, 2, 5)
    rec = reconstruct(images, Center.origin)
    px = usable_images(images, rec.ids)
    _, small = refine_reconstruction(rec.ids, px, rec)
    monkeypatch.setattr(refinement, "DENSE_COVARIANCE_FEATURES", 5)
    refined, large = refine_reconstruction(rec.ids, px, rec)
    assert small.uncertainty is not None
    assert large.uncertainty is not None
    assert large.uncertainty.plan_covariance is None
    for name in ("global_block", "cross", "features"):
        np.testing.assert_allclose(
            getattr(large.uncertainty.plan_blocks, name),
            getattr(small.uncertainty.plan_blocks, name),
            rtol=1e-12,
            atol=0,
        )
    from vplan_cli.io.params import RefinementReport

    params = Params.of(refined).model_copy(
        update={"refined": True, "refinement": RefinementReport.of(large)}
    )
    again = Params.model_validate_json(params.model_dump_json())
    assert again.refinement is not None
    assert again.refinement.plan_covariance is None
    blocks = again.refinement.plan_covariance_for(len(rec.ids))
    assert isinstance(blocks, PlanCovariance)
    np.testing.assert_allclose(blocks.cross, large.uncertainty.plan_blocks.cross, rtol=1e-15)


def test_refinement_memory_is_linear_in_the_features() -> None:
    big = DENSE_COVARIANCE_FEATURES + 1
    ratio = refinement_bytes(10 * big, 5) / refinement_bytes(big, 5)
    assert ratio == pytest.approx(10.0)
    assert refinement_bytes(10000, 5) < 1e9  # it was 96 GB with the dense Jacobian


@CASES
@given(scene=true_scenes(), k1=st.sampled_from([-0.1, -0.3]), terms=st.sampled_from([1, 2]))
def test_lens_signal_and_std_are_the_dense_ones(scene: TrueScene, k1: float, terms: int) -> None:
    """The lens terms' independence and variance, from the Schur complement: as dense."""
    K = scene.K
    lens = radial_lens(K, np.array([k1]))
    images = {r: lens.distort(uv) for r, uv in scene.images.items()}
    ideal = {r: lens.undistort(uv) for r, uv in images.items()}
    from vplan_cli.core.simulation import as_point_maps

    try:
        rec = reconstruct(as_point_maps(scene.ids, ideal), Center.origin)
    except VplanError:
        reject()
        raise
    px = {r: uv for r, uv in images.items()}
    model = refinement.initial_model(ideal, rec)
    problem = _LensProblem(px, rec.normalisation, model, terms)
    x = problem.pack_lens(model, np.array([k1, 0.0][:terms]) * 0.5)
    J = problem.jacobian(x)
    norms = np.linalg.norm(J, axis=0)
    Jn = J / norms
    expected = []
    for c in problem.i_k:
        others = np.delete(Jn, c, axis=1)
        coef = np.linalg.lstsq(others, Jn[:, c], rcond=None)[0]
        expected.append(float(np.linalg.norm(Jn[:, c] - others @ coef)))
    tol = max(1e-8, 10 * np.finfo(float).eps * scaled_condition(J) ** 2)
    signal = distortion_signal(problem, x)
    np.testing.assert_allclose(signal, expected, rtol=tol, atol=1e-9)
    diag, _ = problem.inverse_diagonal(x)
    reference = np.diag(np.linalg.pinv(J, rcond=1e-14) @ np.linalg.pinv(J, rcond=1e-14).T)
    np.testing.assert_allclose(diag, reference[problem.i_k], rtol=tol)
    assert homogeneous(px["initial"]).shape[1] == 3
