"""Property tests over random scenes: every planned waypoint is a rigid motion (paper §2)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from scipy.spatial.transform import Rotation

from tests.scenes import TrueScene, fit_pose, rotation_angle_between, true_scenes
from vplan_cli.core.geometry import rotation_angle
from vplan_cli.core.planning import MIN_DEPTH, plan_reconstruction, sigmas_for
from vplan_cli.core.reconstruction import CENTERS, Center, ProjectiveReconstruction, reconstruct
from vplan_cli.errors import DegenerateGeometryError

SETTINGS = settings(
    max_examples=25,
    deadline=None,
    suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow],
)
RIGID_TOL_PX = 1e-6


def _plan(scene: TrueScene, center: Center, points: int) -> tuple[np.ndarray, np.ndarray]:
    rec = reconstruct(scene.image_dicts(), center)
    sigmas = sigmas_for(points)
    planned = plan_reconstruction(rec, sigmas)
    return sigmas, planned


def _true_depths_about_centre(
    scene: TrueScene, rec: ProjectiveReconstruction, sigmas: np.ndarray
) -> np.ndarray:
    """(S, N) true depths about ``rec``'s centre, in the plan's unit (mean initial depth 1).

    The true rigid motion turns the features about that centre while the centre moves straight.
    """
    X0 = scene.camera_points(scene.cT0)
    scale = X0[:, 2].mean()
    C0 = np.linalg.solve(scene.K, rec.g0) * scale  # g0: the centre's scaled pixel image
    M = scene.cT1 @ np.linalg.inv(scene.cT0)  # initial -> desired, camera frame
    C1 = M[:3, :3] @ C0 + M[:3, 3]
    rotvec = Rotation.from_matrix(M[:3, :3]).as_rotvec()
    depths = []
    for s in sigmas:
        R = Rotation.from_rotvec(s * rotvec).as_matrix()
        X = C0 + s * (C1 - C0) + (X0 - C0) @ R.T
        depths.append(X[:, 2] / scale)
    return np.asarray(depths)


@pytest.mark.parametrize("center", CENTERS)
@SETTINGS
@given(scene=true_scenes())
def test_every_waypoint_is_a_rigid_motion_on_the_geodesic(center: Center, scene: TrueScene) -> None:
    """Rigid at every waypoint, or refused exactly when the truth reaches the camera.

    A refusal is right only when the true motion about the centre brings a feature to (or
    behind) the camera at one of the steps.
    """
    refusal = None
    try:
        sigmas, planned = _plan(scene, center, points=7)
    except DegenerateGeometryError as err:
        refusal = str(err)
    if refusal is not None:
        assert "passes behind the camera" in refusal
        rec = reconstruct(scene.image_dicts(), center)
        true_depths = _true_depths_about_centre(scene, rec, sigmas_for(7))
        assert true_depths.min() <= MIN_DEPTH + 1e-9
        return
    rec = reconstruct(scene.image_dicts(), center)
    true_depths = _true_depths_about_centre(scene, rec, sigmas)
    np.testing.assert_allclose(planned[..., 2], true_depths, rtol=1e-6, atol=1e-9)
    theta = rotation_angle(scene.motion[:3, :3])
    R_initial = scene.cT0[:3, :3]
    for s, uv in zip(sigmas, planned[..., :2], strict=True):
        fit = fit_pose(scene.K, scene.model, uv)
        assert fit.rms_px <= RIGID_TOL_PX, f"sigma={s}: not a rigid motion ({fit.rms_px:.3g} px)"
        # geodesic: the angle from the initial orientation grows linearly with sigma
        angle = rotation_angle_between(R_initial, fit.cTe[:3, :3])
        assert angle == pytest.approx(s * theta, abs=1e-6)
    np.testing.assert_allclose(planned[0, :, :2], scene.images["initial"], atol=1e-9, rtol=0)
    np.testing.assert_allclose(planned[-1, :, :2], scene.images["desired"], atol=1e-9, rtol=0)


@SETTINGS
@given(scene=true_scenes(with_rotation2=True))
def test_the_centre_moves_on_a_straight_line(scene: TrueScene) -> None:
    """Eq. (17): g0^σ = σ g01 moves the chosen centre linearly, here the true origin and centroid."""
    for center in (Center.origin, Center.centroid):
        sigmas, planned = _plan(scene, center, points=5)
        fits = [fit_pose(scene.K, scene.model, uv).cTe for uv in planned[..., :2]]
        local = np.zeros(3) if center == "origin" else scene.model.mean(axis=0)
        path = np.array([T[:3, :3] @ local + T[:3, 3] for T in fits])
        expected = path[0] + sigmas[:, None] * (path[-1] - path[0])
        np.testing.assert_allclose(path, expected, atol=1e-7)


@SETTINGS
@given(scene=true_scenes(with_rotation2=False))
def test_direct_plan_is_just_the_two_ends(scene: TrueScene) -> None:
    sigmas, planned = _plan(scene, Center.centroid, points=0)
    np.testing.assert_array_equal(sigmas, [0.0, 1.0])
    np.testing.assert_allclose(planned[0, :, :2], scene.images["initial"], atol=1e-9, rtol=0)
    np.testing.assert_allclose(planned[1, :, :2], scene.images["desired"], atol=1e-9, rtol=0)
