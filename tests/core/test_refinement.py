"""The maximum-likelihood refinement against the ground truth of simulated scenes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.linalg import expm, logm
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from tests.scenes import TrueScene, paper_scene, realistic_scene, true_centre, true_scenes
from vplan_cli.core.geometry import rotation_matrix
from vplan_cli.core.planning import MIN_DEPTH, plan_reconstruction, sigmas_for
from vplan_cli.core.reconstruction import (
    Center,
    ProjectiveReconstruction,
    reconstruct,
    required_roles,
)
from vplan_cli.core.refinement import (
    RefinementReport,
    _Problem,
    absolute_conic,
    conic_pencil,
    initial_model,
    refine_reconstruction,
    resection,
    upper_triangular_factor,
    usable_images,
)
from vplan_cli.errors import DegenerateGeometryError, InputError, Remedy, StageError

CENTERS: tuple[Center, ...] = (Center.centroid, Center.paper, Center.origin)


def true_plan(scene: TrueScene, center: Center, sigmas: np.ndarray) -> np.ndarray:
    """(S, N, 2): the rigid motion that rotates about the centre and moves it in a line."""
    R, t = scene.motion[:3, :3], scene.motion[:3, 3]
    c = true_centre(scene, center)
    log_R = np.real(logm(R))
    out = []
    for s in sigmas:
        X = (scene.model - c) @ expm(s * log_R).T + c + s * (R @ c + t - c)
        w = (X @ scene.cT0[:3, :3].T + scene.cT0[:3, 3]) @ scene.K.T
        out.append(w[:, :2] / w[:, 2:])
    return np.asarray(out)


def true_depths(scene: TrueScene, center: Center, sigmas: np.ndarray) -> np.ndarray:
    """(S, N) depths of :func:`true_plan`'s motion, in the plan's unit (mean initial depth 1)."""
    R, t = scene.motion[:3, :3], scene.motion[:3, 3]
    c = true_centre(scene, center)
    log_R = np.real(logm(R))
    scale = scene.camera_points(scene.cT0)[:, 2].mean()
    out = []
    for s in sigmas:
        X = (scene.model - c) @ expm(s * log_R).T + c + s * (R @ c + t - c)
        out.append((X @ scene.cT0[:3, :3].T + scene.cT0[:3, 3])[:, 2] / scale)
    return np.asarray(out)


def planned(
    rec_images: dict[str, dict[int, tuple[float, float]]],
    center: Center,
    sigmas: np.ndarray,
    refine: bool,
) -> tuple[ProjectiveReconstruction, RefinementReport | None, np.ndarray]:
    """Reconstruct (and refine), then plan."""
    rec = reconstruct(rec_images, center)
    report = None
    if refine:
        rec, report = refine_reconstruction(rec.ids, usable_images(rec_images, rec.ids), rec)
    uv = plan_reconstruction(rec, sigmas)
    return rec, report, uv[..., :2]


def noisy(scene: TrueScene, sigma: float, seed: int) -> dict[str, dict[int, tuple[float, float]]]:
    rng = np.random.default_rng(seed)
    return {
        role: {
            int(i): (float(u), float(v))
            for i, (u, v) in zip(scene.ids, uv + rng.normal(0, sigma, uv.shape), strict=True)
        }
        for role, uv in scene.images.items()
    }


# --------------------------------------------------------------------------- noise-free


@pytest.mark.parametrize("center", CENTERS)
def test_noise_free_paper_scene_stays_exact(center: Center) -> None:
    scene = paper_scene()
    sigmas = sigmas_for(60)
    linear, _, uv_linear = planned(scene.image_dicts(), center, sigmas, refine=False)
    rec, report, uv = planned(scene.image_dicts(), center, sigmas, refine=True)
    assert report is not None
    assert report.final_rms_px < 1e-8
    assert report.status > 0
    assert report.intrinsics is not None
    np.testing.assert_allclose(report.intrinsics, scene.K, atol=1e-6)
    np.testing.assert_allclose(rec.initial_depths, linear.initial_depths, rtol=1e-9)
    np.testing.assert_allclose(rec.desired_depths, linear.desired_depths, rtol=1e-9)
    np.testing.assert_allclose(uv, true_plan(scene, center, sigmas), atol=1e-6)
    np.testing.assert_allclose(uv, uv_linear, atol=1e-6)
    assert rec.center == center
    assert set(rec.rotations) == set(linear.rotations)
    for role, fit in linear.fits.items():  # the linear diagnostics are kept
        np.testing.assert_array_equal(rec.fits[role].singular_values, fit.singular_values)


SCENES = settings(
    max_examples=15,
    deadline=None,
    suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow],
)


@SCENES
@given(scene=true_scenes(), center=st.sampled_from(CENTERS))
def test_noise_free_random_scenes_plan_is_the_true_rigid_motion(
    scene: TrueScene, center: Center
) -> None:
    """Or refused exactly when the true motion about the centre reaches the camera.

    (The planner refuses a waypoint at scaled depth <= MIN_DEPTH; some drawn scenes turn
    their features behind the camera about the paper centre, which is then right.)
    """
    sigmas = sigmas_for(10)
    images = scene.image_dicts()
    linear = reconstruct(images, center)
    rec, report = refine_reconstruction(linear.ids, usable_images(images, linear.ids), linear)
    assert report.intrinsics is not None
    np.testing.assert_allclose(report.intrinsics, scene.K, rtol=1e-6, atol=1e-6 * scene.K[0, 0])
    refusal = None
    try:
        uv = plan_reconstruction(rec, sigmas)[..., :2]
    except DegenerateGeometryError as err:
        refusal = str(err)
    if refusal is not None:
        assert "passes behind the camera" in refusal
        assert true_depths(scene, center, sigmas).min() <= MIN_DEPTH + 1e-9
        return
    span = np.ptp(scene.images["initial"], axis=0).max()
    np.testing.assert_allclose(uv, true_plan(scene, center, sigmas), atol=1e-6 * max(span, 1.0))


@SCENES
@given(scene=true_scenes(with_rotation2=False))
def test_noise_free_without_rotation_images(scene: TrueScene) -> None:
    """Centroid from initial, translated and desired alone: K is not fixed, the plan is."""
    images = scene.image_dicts(required_roles(Center.centroid))
    sigmas = sigmas_for(10)
    _, report, uv = planned(images, Center.centroid, sigmas, refine=True)
    assert report is not None
    assert report.intrinsics is None
    assert report.roles == ("initial", "translated", "desired")
    span = np.ptp(scene.images["initial"], axis=0).max()
    np.testing.assert_allclose(
        uv, true_plan(scene, Center.centroid, sigmas), atol=1e-6 * max(span, 1.0)
    )


def test_absolute_conic_of_two_rotations_is_K_K_transpose() -> None:
    rng = np.random.default_rng(0)
    K = np.array([[900.0, 35.0, 610.0], [0.0, 950.0, 480.0], [0.0, 0.0, 1.0]])
    Gs = []
    for _ in range(2):
        R = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
        Gs.append(K @ R @ np.linalg.inv(K))
    np.testing.assert_allclose(upper_triangular_factor(absolute_conic(Gs)), K, rtol=1e-8)


def test_conic_pencil_of_one_rotation() -> None:
    K = np.array([[900.0, 35.0, 610.0], [0.0, 950.0, 480.0], [0.0, 0.0, 1.0]])
    Kn = np.diag([1e-3, 1e-3, 1.0]) @ K  # roughly normalised
    G = Kn @ rotation_matrix(np.array([0.2, -0.5, 0.3])) @ np.linalg.inv(Kn)
    pencil = conic_pencil(G)
    assert len(pencil) > 3
    for omega in pencil:
        np.testing.assert_allclose(G @ omega @ G.T, omega, atol=1e-10)
        assert np.linalg.eigvalsh(omega)[0] > 0
    # the true conic is a member: it lies in the span of two of them
    A = np.column_stack([pencil[0].ravel(), pencil[1].ravel()])
    truth = (Kn @ Kn.T).ravel()
    coef = np.linalg.lstsq(A, truth, rcond=None)[0]
    np.testing.assert_allclose(A @ coef, truth, atol=1e-9 * np.abs(truth).max())


def test_resection_recovers_the_pose() -> None:
    rng = np.random.default_rng(3)
    M = np.array([[2.1, 0.1, 0.2], [0.0, 2.0, -0.1], [0.0, 0.0, 1.0]])
    Y = rng.uniform(-0.2, 0.2, (8, 3)) + np.array([0.0, 0.0, 1.0])
    R, c = rotation_matrix(np.array([0.3, 0.2, -0.4])), np.array([0.05, -0.02, 0.1])
    w = (Y @ R.T + c) @ M.T
    R_est, c_est = resection(M, Y, w / w[:, 2:])
    np.testing.assert_allclose(R_est, R, atol=1e-9)
    np.testing.assert_allclose(c_est, c, atol=1e-9)


def test_analytic_jacobian_matches_finite_differences() -> None:
    scene = realistic_scene()
    images = noisy(scene, 0.5, 0)
    rec = reconstruct(images, Center.origin)
    px = usable_images(images, rec.ids)
    model = initial_model(px, rec)
    problem = _Problem(px, rec.normalisation, model)
    x = problem.pack(model)
    h = 1e-6
    numeric = np.column_stack(
        [
            (problem.residuals(x + h * e) - problem.residuals(x - h * e)) / (2 * h)
            for e in np.eye(len(x))
        ]
    )
    J = problem.jacobian(x)
    assert np.abs(J - numeric).max() < 1e-5 * np.abs(J).max()


# --------------------------------------------------------------------------- noise


def effective_parameters(n: int, rotations: int) -> int:
    """Parameters of the rigid model less its gauges (see the module docstring)."""
    base = 5 + 3 * n + 3 + 6 - 1  # M, Y, t_bar, R and b, less the scale
    if rotations == 0:
        return base - 1  # the stretch of M along the axis of R
    return base + 3 + 3 * rotations - int(rotations == 1)  # o, R_r; o along a single axis


@pytest.mark.parametrize(("center", "roles"), [("centroid", 3), ("paper", 4), ("origin", 5)])
def test_noisy_refinement_reaches_the_noise_level(center: Center, roles: int) -> None:
    """The fitted cost is chi-square with (observations - parameters) degrees of freedom.

    Pooled over seeds, it must lie inside the two-sided 1e-4 bounds; the refined RMS
    is never worse than the rigid model at the linear solution.
    """
    scene, sigma, seeds = realistic_scene(), 0.5, range(6)
    keep = ("initial", "translated", "desired", "rotated", "rotated2")[:roles]
    n = len(scene.model)
    total = 0.0
    for seed in seeds:
        images = {r: img for r, img in noisy(scene, sigma, seed).items() if r in keep}
        _, report, _ = planned(images, center, sigmas_for(0), refine=True)
        assert isinstance(report, RefinementReport)
        assert report.final_rms_px <= report.initial_rms_px
        total += report.final_rms_px**2 * n * roles / sigma**2
    dof = len(seeds) * (2 * n * roles - effective_parameters(n, roles - 3))
    assert chi2.ppf(1e-4, dof) < total < chi2.ppf(1 - 1e-4, dof)


def test_noisy_refined_plan_is_nearer_the_rigid_motion_than_the_linear() -> None:
    scene, sigmas = realistic_scene(), sigmas_for(20)
    errors: dict[bool, list[float]] = {False: [], True: []}
    for seed in range(6):
        images = noisy(scene, 0.5, seed)
        truth = true_plan(scene, Center.origin, sigmas)
        for refine in (False, True):
            _, _, uv = planned(images, Center.origin, sigmas, refine)
            errors[refine].append(np.sqrt(np.mean(np.sum((uv - truth) ** 2, axis=-1))))
    assert np.median(errors[True]) < np.median(errors[False])


# --------------------------------------------------------------------------- failures


def test_no_convergence_is_a_stage_error() -> None:
    scene = realistic_scene()
    images = noisy(scene, 0.5, 1)
    rec = reconstruct(images, Center.origin)
    with pytest.raises(StageError, match=r"did not converge in 2 evaluations") as err:
        refine_reconstruction(rec.ids, usable_images(images, rec.ids), rec, max_evaluations=2)
    assert err.value.remedy is Remedy.linear
    assert "--refine" not in str(err.value)


def test_ids_or_images_that_do_not_match_are_input_errors() -> None:
    scene = realistic_scene()
    images = scene.image_dicts()
    rec = reconstruct(images, Center.origin)
    px = usable_images(images, rec.ids)
    with pytest.raises(InputError, match="ids differ"):
        refine_reconstruction(rec.ids[::-1], px, rec)
    with pytest.raises(InputError, match="rotated2"):
        refine_reconstruction(rec.ids, {r: v for r, v in px.items() if r != "rotated2"}, rec)


def test_usable_images_skips_images_with_other_ids() -> None:
    scene = realistic_scene()
    images = scene.image_dicts()
    del images["rotated2"][int(scene.ids[0])]
    rec = reconstruct(images, Center.paper)
    assert set(usable_images(images, rec.ids)) == {"initial", "translated", "desired", "rotated"}
