"""Real lenses through the pipeline.

Known D (undistort -> reconstruct -> plan -> distort), the servo's Jacobian through the
lens, and the servo on a distorting camera.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.lens_scenes import lens_scene
from vplan_cli.core.geometry import project
from vplan_cli.core.jacobian import FeatureJacobian, through_lens
from vplan_cli.core.kinematics import puma560
from vplan_cli.core.lens import DistortionModel, Lens, distort_path, undistort_images
from vplan_cli.core.planning import plan_reconstruction, sigmas_for
from vplan_cli.core.reconstruction import Center, reconstruct
from vplan_cli.core.simulation import features_in_camera
from vplan_cli.errors import DegenerateGeometryError
from vplan_cli.io.files import read_model
from vplan_cli.io.scene import Scene

SCENE = read_model(Path(__file__).resolve().parents[2] / "data" / "scenes" / "paper.json", Scene)
K = np.asarray(SCENE.camera.K, dtype=float)  # skew 100
bTc = SCENE.camera.pose.matrix()
POINTS = SCENE.model_points()
ROBOT = puma560()
Q_DESIRED = np.array([1.891, 2.686, -0.754, 1.453, -1.401, -0.869])


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), k1=st.floats(-0.4, 0.0), k2=st.floats(-0.03, 0.03))
def test_known_lens_plans_follow_the_real_rigid_path(seed: int, k1: float, k2: float) -> None:
    """Noise-free, D given: every waypoint is the lens's image of the rigid path (~1e-9 px)."""
    scene = lens_scene(np.random.default_rng(seed), np.array([k1, k2, 0.0, 0.0, 0.0]))
    rec = reconstruct(undistort_images(scene.lens, scene.image_dicts()), Center.centroid)
    sigmas = sigmas_for(9)
    planned = distort_path(scene.lens, plan_reconstruction(rec, sigmas)[..., :2])
    truth = scene.rigid_path(sigmas)
    assert np.abs(planned - truth).max() < 1e-6
    np.testing.assert_allclose(planned[0], scene.images["initial"], atol=1e-8, rtol=0)
    np.testing.assert_allclose(planned[-1], scene.images["desired"], atol=1e-8, rtol=0)
    if k1 < -0.05:  # the pinhole plan of the same points is off the real path, or refused
        try:
            pinhole = plan_reconstruction(reconstruct(scene.image_dicts(), Center.centroid), sigmas)
        except DegenerateGeometryError:
            return
        assert np.abs(pinhole[..., :2] - truth).max() > 1e-3


@pytest.mark.parametrize(
    ("model", "D"),
    [
        ("rational_polynomial", [-0.3, 0.02, 1e-3, -5e-4, 0.0, 0.1, -0.01, 0.0]),
        ("equidistant", [-0.05, 0.01, 0.0, -0.002]),
        ("plumb_bob", [-0.2, 0.01, 2e-3, -1e-3, 0.005]),  # tangential terms too
    ],
)
def test_known_lens_of_every_model(model: DistortionModel, D: list[float]) -> None:
    for seed in range(3):
        scene = lens_scene(np.random.default_rng(seed), np.array(D), model=model)
        rec = reconstruct(undistort_images(scene.lens, scene.image_dicts()), Center.centroid)
        sigmas = sigmas_for(5)
        planned = distort_path(scene.lens, plan_reconstruction(rec, sigmas)[..., :2])
        assert np.abs(planned - scene.rigid_path(sigmas)).max() < 1e-6


FIVE_TERM_MODELS: list[DistortionModel] = ["plumb_bob", "rational_polynomial"]
lens_strategy = st.tuples(
    st.sampled_from(FIVE_TERM_MODELS),
    st.floats(-0.05, 0.05),
    st.floats(-0.01, 0.01),
    st.floats(-1e-3, 1e-3),
    st.floats(-1e-3, 1e-3),
).map(lambda p: Lens(K, p[0], np.array([p[1], p[2], p[3], p[4], 0.0])))


@settings(max_examples=25, deadline=None)
@given(
    lens=lens_strategy,
    offset=st.lists(st.floats(-0.5, 0.5), min_size=6, max_size=6).map(np.array),
    s=st.floats(0, 1),
)
def test_servo_jacobian_through_the_lens_against_finite_differences(
    lens: Lens, offset: np.ndarray, s: float
) -> None:
    """``∂p_d/∂q = A J_d A⁻¹ J`` (skewed K), against central differences of the real pixels."""
    q = (1 - s) * ROBOT.qr + s * Q_DESIRED + offset

    def real(q: np.ndarray) -> np.ndarray:
        uv, _ = project(K, features_in_camera(bTc, ROBOT.fkine(q), POINTS))
        return lens.distort(uv).ravel()

    cX = features_in_camera(bTc, ROBOT.fkine(q), POINTS)
    if cX[:, 2].min() < 0.2:
        return
    uv, z = project(K, cX)
    lens.check_valid(lens.normalise(uv), "test")
    J = through_lens(
        FeatureJacobian.from_pose(K, bTc)(uv, z, ROBOT.jacob0(q), ROBOT.fkine(q)), lens, uv
    )
    h = 1e-6
    J_fd = np.column_stack([(real(q + h * e) - real(q - h * e)) / (2 * h) for e in np.eye(6)])
    assert np.abs(J - J_fd).max() <= 1e-5 * max(1.0, np.abs(J_fd).max())
