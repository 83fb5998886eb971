"""Each equation of §2.1–2.3 against the ground truth of random scenes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings

from tests.scenes import TrueScene, true_scenes
from vplan_cli.core.geometry import rotation_matrix
from vplan_cli.core.planning import plan_image_trajectory
from vplan_cli.core.reconstruction import Center, reconstruct
from vplan_cli.core.separable import SMALLEST_COUNT

SETTINGS = settings(
    max_examples=30,
    deadline=None,
    suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow],
)


def _truth(scene: TrueScene) -> dict[str, np.ndarray]:
    """The quantities of eq. (11)–(13) in metric scale."""
    K, cR0, ct0 = scene.K, scene.cT0[:3, :3], scene.cT0[:3, 3]
    R, t = scene.motion[:3, :3], scene.motion[:3, 3]
    Rr = rotation_matrix(scene.motions.rotation)
    return {
        "G01": K @ cR0 @ R @ cR0.T @ np.linalg.inv(K),
        "G0r": K @ cR0 @ Rr @ cR0.T @ np.linalg.inv(K),
        "g0": K @ ct0,
        "g01": K @ cR0 @ t,
        "z0": scene.camera_points(scene.cT0)[:, 2],
        "z1": scene.camera_points(scene.cT1)[:, 2],
        "axis_r": K @ cR0 @ scene.motions.rotation,
    }


@SETTINGS
@given(scene=true_scenes())
def test_depths_up_to_scale_eq_18_21(scene: TrueScene) -> None:
    rec = reconstruct(scene.image_dicts(), Center.centroid)
    truth = _truth(scene)
    scale = truth["z0"].mean()
    np.testing.assert_allclose(rec.initial_depths * scale, truth["z0"], rtol=1e-8)
    np.testing.assert_allclose(rec.desired_depths * scale, truth["z1"], rtol=1e-8)
    assert rec.initial_depths.mean() == pytest.approx(1.0)


@SETTINGS
@given(scene=true_scenes())
def test_projective_rotation_eq_11_and_its_angle(scene: TrueScene) -> None:
    rec = reconstruct(scene.image_dicts(), Center.origin)
    truth = _truth(scene)
    np.testing.assert_allclose(
        rec.G01, truth["G01"], rtol=1e-7, atol=1e-7 * np.abs(truth["G01"]).max()
    )
    theta = np.linalg.norm(rotation_matrix_log(scene.motion[:3, :3]))
    assert rec.rotation_angle_rad == pytest.approx(theta, abs=1e-7)
    eig = rec.G01_eigenvalues
    assert np.min(np.abs(eig - 1)) < 1e-8, "G01 must be normalised to the real eigenvalue one"


def rotation_matrix_log(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return np.asarray(Rotation.from_matrix(R).as_rotvec())


@SETTINGS
@given(scene=true_scenes())
def test_G0r_and_g0_on_the_axis_line_eq_22_23(scene: TrueScene) -> None:
    rec = reconstruct(scene.image_dicts(), Center.paper)
    truth = _truth(scene)
    scale = truth["z0"].mean()
    est = rec.rotations["rotated"]
    T, T_inv = rec.normalisation, np.linalg.inv(rec.normalisation)
    G0r = T_inv @ est.G @ T
    np.testing.assert_allclose(G0r, truth["G0r"], rtol=1e-7, atol=1e-7 * np.abs(truth["G0r"]).max())
    # g0 lies on the line K ct0 + κ K cR0 axis (metric scale), and is its κ = 0 point (min norm)
    offset = rec.g0 * scale - truth["g0"]
    axis = truth["axis_r"] / np.linalg.norm(truth["axis_r"])
    np.testing.assert_allclose(
        offset - (offset @ axis) * axis, 0, atol=1e-7 * float(np.linalg.norm(truth["g0"]))
    )
    assert abs(rec.g0 @ axis) < 1e-7 * np.linalg.norm(rec.g0), (
        "kappa = 0 is the point nearest the origin"
    )


@SETTINGS
@given(scene=true_scenes())
def test_origin_recovered_exactly_with_rotated2(scene: TrueScene) -> None:
    rec = reconstruct(scene.image_dicts(), Center.origin)
    truth = _truth(scene)
    scale = truth["z0"].mean()
    np.testing.assert_allclose(rec.g0 * scale, truth["g0"], rtol=1e-7)
    np.testing.assert_allclose(
        rec.g01 * scale, truth["g01"], atol=1e-7 * float(np.linalg.norm(truth["g0"]))
    )


@SETTINGS
@given(scene=true_scenes(with_rotation2=False))
def test_centroid_centre_needs_no_rotation_image(scene: TrueScene) -> None:
    images = scene.image_dicts(("initial", "translated", "desired"))
    rec = reconstruct(images, Center.centroid)
    truth = _truth(scene)
    scale = truth["z0"].mean()
    centroid_cam = scene.camera_points(scene.cT0).mean(axis=0)
    np.testing.assert_allclose(rec.g0 * scale, scene.K @ centroid_cam, rtol=1e-7)


@SETTINGS
@given(scene=true_scenes())
def test_model_reproduces_the_desired_image_without_blending(scene: TrueScene) -> None:
    """Eq. (10) at σ = 1 must give the observed desired image by itself."""
    for center in (Center.paper, Center.centroid, Center.origin):
        rec = reconstruct(scene.image_dicts(), center)
        end = plan_image_trajectory(
            rec.G01,
            rec.g0,
            rec.g01,
            rec.initial_points,
            rec.initial_depths,
            np.ones(1),
            rec.normalisation,
        )
        np.testing.assert_allclose(end[0, :, :2], scene.images["desired"], atol=1e-7, rtol=0)
        assert rec.fits["desired"].residual_max_px < 1e-7
        assert rec.fits["translated"].residual_max_px < 1e-7


@settings(SETTINGS, max_examples=15)
@given(scene=true_scenes())
def test_named_results_of_eq_18_24_in_pixel_frame(scene: TrueScene) -> None:
    """``depths_from_translation`` and ``projective_motion`` by field, against the truth.

    Fed pixel homogeneous points: the normalised frame is then the pixel frame.
    """
    from vplan_cli.core.geometry import homogeneous
    from vplan_cli.core.reconstruction import depths_from_translation, projective_motion

    truth = _truth(scene)
    K, cR0, ct0 = scene.K, scene.cT0[:3, :3], scene.cT0[:3, 3]
    t, Kt = scene.motions.translation, K @ cR0 @ scene.motions.translation
    p0, pt = homogeneous(scene.images["initial"]), homogeneous(scene.images["translated"])
    tr = depths_from_translation(p0, pt)
    scale = truth["z0"].mean()
    np.testing.assert_allclose(tr.z0 * scale, truth["z0"], rtol=1e-8)
    translated = scene.camera_points(scene.cT0 @ np.block([[np.eye(3), t[:, None]], [0, 0, 0, 1]]))
    np.testing.assert_allclose(tr.zt * scale, translated[:, 2], rtol=1e-8)
    np.testing.assert_allclose(tr.g_t * scale, Kt, rtol=1e-7, atol=1e-7 * np.abs(Kt).max())
    # the largest singular value, then the smallest few (O(N): core/separable.py)
    assert 2 <= len(tr.singular_values) <= 1 + SMALLEST_COUNT
    assert np.all(np.diff(tr.singular_values) <= 0)
    assert tr.singular_values[-1] < 1e-8 * tr.singular_values[0]

    motion = projective_motion(tr.z0[:, None] * p0, homogeneous(scene.images["desired"]), "desired")
    np.testing.assert_allclose(
        motion.G, truth["G01"], rtol=1e-7, atol=1e-7 * np.abs(truth["G01"]).max()
    )
    np.testing.assert_allclose(motion.z * scale, truth["z1"], rtol=1e-7)
    b = K @ ct0 + truth["g01"] - truth["G01"] @ K @ ct0
    np.testing.assert_allclose(motion.b * scale, b, rtol=1e-6, atol=1e-9 * np.abs(K).max())
    G, _, _, s = motion  # still a tuple
    assert G is motion.G
    assert 2 <= len(s) <= 1 + SMALLEST_COUNT
