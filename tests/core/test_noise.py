"""Issue 7: the refinement without a lucky start, and what follows from noisy images.

Its uncertainty, plans in front of the camera, and the servo from noisy learned images
(ground truth from tests/scenes.py).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tests import scenes
from tests.scenes import TrueScene, fit_pose
from vplan_cli.core.planning import plan_arrays, plan_reconstruction, plan_std_px, sigmas_for
from vplan_cli.core.reconstruction import Center, reconstruct
from vplan_cli.core.refinement import plan_parameters, refined_reconstruction
from vplan_cli.core.simulation import (
    LearningMotions,
    as_point_maps,
    learning_poses,
    simulate_images,
)
from vplan_cli.errors import ConditioningError, DegenerateGeometryError
from vplan_cli.io.params import Params


def paper_20_20(seed: int) -> TrueScene:
    """:func:`tests.scenes.paper_20_20` of seed ``1000 + seed``."""
    return scenes.paper_20_20(np.random.default_rng(1000 + seed))


def noisy(scene: TrueScene, sigma: float, seed: int) -> dict[str, dict[int, tuple[float, float]]]:
    rng = np.random.default_rng(seed)
    images = {r: uv + rng.normal(0.0, sigma, uv.shape) for r, uv in scene.images.items()}
    return as_point_maps(scene.ids, images)


def test_the_refinement_starts_where_the_linear_method_refuses() -> None:
    """Measured case: the linear steps refuse, the refinement does not.

    The linear steps refuse (a homography explains initial -> translated
    as well as eq. 18: "coplanar", from noise); the refinement starts from the affine
    factorisation, re-checks coplanarity on every image, fits at the noise level, and
    plans waypoints near a rigid motion of the true model.
    """
    scene = paper_20_20(9)
    images = noisy(scene, 0.5, 9)
    with pytest.raises(ConditioningError):
        reconstruct(images, Center.centroid)
    rec, report = refined_reconstruction(images, Center.centroid)
    assert report.start == "affine"
    assert report.linear_refusal is not None
    assert report.final_rms_px < 0.8  # sqrt(2) x 0.5 px less the fitted degrees of freedom
    assert report.uncertainty is not None
    assert 0.2 < report.uncertainty.noise_px < 0.8
    uv = plan_reconstruction(rec, sigmas_for(10))[..., :2]
    worst = max(fit_pose(scene.K, scene.model, im).rms_px for im in uv)
    assert worst < 6.0


def test_an_affine_start_keeps_the_centre_as_the_enum() -> None:
    """The centre given by name reaches the params model as :class:`Center` (strict model)."""
    images = noisy(paper_20_20(9), 0.5, 9)
    rec, report = refined_reconstruction(images, "centroid")  # type: ignore[arg-type]  # by name, on purpose
    assert report.start == "affine"
    assert rec.center is Center.centroid
    Params.of(rec)  # the strict params model takes it


def test_genuinely_degenerate_images_are_still_refused_by_the_refinement() -> None:
    scene = paper_20_20(1)
    images = noisy(scene, 0.3, 1)
    images["translated"] = dict(images["initial"])  # no learning translation at all
    with pytest.raises(DegenerateGeometryError, match="translated"):
        refined_reconstruction(images, Center.centroid)
    few = {r: {i: uv for i, uv in list(pts.items())[:5]} for r, pts in noisy(scene, 0.3, 1).items()}
    with pytest.raises(DegenerateGeometryError, match="at least 6"):
        refined_reconstruction(few, Center.centroid)


def test_uncertainty_of_the_plan_ends_is_the_noise_estimate() -> None:
    """Steps 0 and N+1 are the observed images: their std is the estimated pixel noise.

    Their first-order std is the estimated pixel noise itself; in between it is propagated
    through the fitted parameters.
    """
    from tests.scenes import realistic_scene

    scene = realistic_scene()
    images = noisy(scene, 0.5, 4)
    rec, report = refined_reconstruction(images, Center.centroid)
    u = report.uncertainty
    assert u is not None
    assert u.plan_covariance is not None  # (whole up to DENSE_COVARIANCE_FEATURES features)
    assert u.plan_covariance.shape == (15 + 5 * 12, 15 + 5 * 12)
    assert np.allclose(
        u.plan_covariance, u.plan_covariance.T, atol=1e-9 * np.abs(u.plan_covariance).max()
    )
    theta = plan_parameters(rec)
    assert theta.shape == (75,)
    sigmas = sigmas_for(8)
    std = plan_std_px(plan_arrays(rec), sigmas, u.plan_covariance)
    assert std.shape == (10, 12)
    assert np.allclose(std[0], u.noise_px, rtol=1e-4)
    assert np.allclose(std[-1], u.noise_px, rtol=1e-4)
    assert np.all(std[1:-1] > 0)
    assert np.all(np.isfinite(std))
    assert np.all(u.desired_std_px > 0)
    assert np.all(u.desired_std_px < u.noise_px)


# A random scene (tests/scenes.true_scenes) whose plan about the paper's kappa = 0 centre
# passes behind the camera at about sigma = 0.55.
BEHIND_K = np.array(
    [[400.0, 2.0, 1154.4231355261102], [0.0, 458.6956560292755, 616.0147419865918], [0.0, 0.0, 1.0]]
)
BEHIND_T0 = np.array(
    [
        [-0.5650826753234962, -0.8200439519951703, 0.09060621858008833, -0.16719920200321142],
        [-0.3863870187319951, 0.36007652169863946, 0.8491466129454971, -0.2626006380720717],
        [-0.7289627163337237, 0.44482897310938696, -0.5203273420432634, 1.5],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
BEHIND_T1 = np.array(
    [
        [-0.11758740019516635, 0.9639721899057772, 0.238601803018338, -0.45363081747292794],
        [-0.02133916306745036, -0.24266590858372733, 0.9698751965747007, -0.17931156552809968],
        [0.9928332404965711, 0.10895354009619909, 0.04910481305924504, 1.5838124101606854],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
BEHIND_MODEL = np.array(
    [
        [0.05938779997139934, 0.01972034605187698, 0.07953744020651676],
        [0.041568423028754686, -0.015122398494273652, 0.07561543555707795],
        [-0.036385607730442165, 0.02512869325885623, -0.045160512529982384],
        [0.07806994632360273, -0.011211868527442902, 0.03312403517207377],
        [-0.01706608944064157, 0.07765948212394705, -0.08213170314122842],
        [-0.06985910728905662, 0.0526913267925816, -0.038772848791670686],
        [-0.05454310712795912, 0.018207808112524156, -0.061626795174476084],
        [-0.074556549187135, -0.029442080433924857, 0.037758133282272274],
        [0.032985043438311074, 0.01936574090857974, -0.042519677160357205],
        [-0.012596917407948244, -0.0788712920182083, 0.08330381107898238],
        [0.03480008106667265, -0.05430028120709892, 0.055682234223211224],
        [-0.014017537347652334, -0.012699894615780617, 0.054893777629400564],
    ]
)
BEHIND_MOTIONS = LearningMotions(
    translation=np.array([-0.012297620848317141, -0.027039575809661744, 0.11206900634642411]),
    rotation=np.array([0.6237917027225365, 0.5865293386976502, -1.4175977179730512e-06]),
    rotation2=np.array([0.0060248707164537165, 0.17796416484944313, 0.18765983105881373]),
)


def behind_scene_images() -> dict[str, dict[int, tuple[float, float]]]:
    poses = learning_poses(BEHIND_T0, BEHIND_T1, BEHIND_MOTIONS)
    images = simulate_images(BEHIND_K, np.eye(4), poses, BEHIND_MODEL)
    return as_point_maps(np.arange(10, 22), images)


def test_a_plan_behind_the_camera_is_refused_naming_step_feature_and_centre() -> None:
    rec = reconstruct(behind_scene_images(), Center.paper)
    with pytest.raises(DegenerateGeometryError, match=r"step \d+ .*feature 1\d.*paper centre"):
        plan_reconstruction(rec, sigmas_for(30))
    # the true motion is in front of the camera all along: about the centroid it plans
    centroid = reconstruct(behind_scene_images(), Center.centroid)
    uv = plan_reconstruction(centroid, sigmas_for(30))
    assert np.all(uv[..., 2] > 0)
    _ = Rotation


def test_the_refinement_keeps_the_start_of_lowest_converged_cost() -> None:
    """A measured near-affine case must end in the minimum nearest the truth.

    benchmarks/bench_noise.py, paper 20 cm / 20 deg, seed 12, σ = 0.5 px: the start that
    reprojects best before the probe, and the one lowest after it, crawl along the
    near-affine valley to f ≈ 7e4 px at 3x the cost of the local minimum nearest the true
    model; the refinement must end in that lower minimum (docs/pitfalls.md).
    """
    from vplan_cli.core.geometry import rotation_matrix
    from vplan_cli.core.reconstruction import checked_images
    from vplan_cli.core.refinement import RigidModel, local_minimum, usable_images

    rng = np.random.default_rng(1012)
    base = scenes.paper_20_20(rng)
    motions = base.motions
    images = {r: uv + rng.normal(0, 0.5, uv.shape) for r, uv in base.images.items()}
    maps = as_point_maps(np.arange(1, len(base.model) + 1), images)
    rec, report = refined_reconstruction(maps, Center.centroid)
    # the local minimum nearest the truth: Levenberg-Marquardt from the true rigid model
    T = rec.normalisation
    R0, t0 = base.cT0[:3, :3], base.cT0[:3, 3]
    R = base.cT1[:3, :3] @ R0.T
    M = T @ base.K
    truth = RigidModel(
        M=M / M[2, 2],
        Y=base.model @ R0.T + t0,
        translation=R0 @ motions.translation,
        R=R,
        b=base.cT1[:3, 3] - R @ t0,
        origin=t0,
        rotations={"rotated": R0 @ rotation_matrix(motions.rotation) @ R0.T},
    )
    ids, _ = checked_images(maps, Center.centroid)
    _, nearest_rms = local_minimum(usable_images(maps, ids), T, truth, 2000)
    assert report.final_rms_px <= nearest_rms * 1.01
    uv = plan_reconstruction(rec, sigmas_for(10))[..., :2]
    worst = max(fit_pose(base.K, base.model, im).rms_px for im in uv)
    assert worst < 6.0
