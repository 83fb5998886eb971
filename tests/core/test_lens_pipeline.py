"""Real lenses through the pipeline.

Known D (undistort -> reconstruct -> plan -> distort), the servo's Jacobian through the
lens, and the servo on a distorting camera.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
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


def _ideal_pixels(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return project(K, features_in_camera(bTc, ROBOT.fkine(q), POINTS))


VALID_FRACTION = 0.9
"""Drawn points stay within this fraction of the lens model's valid radius."""


@st.composite
def lens_and_pose(draw: st.DrawFn) -> tuple[Lens, np.ndarray]:
    """A lens and a pose whose ideal image lies inside the lens's valid domain.

    The pose is drawn first (between ``qr`` and the desired joints, plus an offset); the
    lens's coefficients are then halved until its valid radius holds every point with a
    margin: the lens model is only defined there (beyond it the distortion folds over, and
    the servo stops as diverged).
    """
    s = draw(st.floats(0, 1))
    offset = np.array(draw(st.lists(st.floats(-0.5, 0.5), min_size=6, max_size=6)))
    q = (1 - s) * ROBOT.qr + s * Q_DESIRED + offset
    lens = draw(lens_strategy)
    z = features_in_camera(bTc, ROBOT.fkine(q), POINTS)[:, 2]
    assume(z.min() >= 0.2)  # in front of the camera: a precondition, not the lens domain
    r = float(np.hypot(*lens.normalise(_ideal_pixels(q)[0]).T).max())
    while not r < VALID_FRACTION * lens.valid_radius:  # pinhole (D = 0) is valid everywhere
        lens = Lens(lens.K, lens.model, lens.D[: len(lens.coefficients())] / 2)
    return lens, q


@settings(max_examples=25, deadline=None)
@given(lens_and_pose())
def test_servo_jacobian_through_the_lens_against_finite_differences(
    drawn: tuple[Lens, np.ndarray],
) -> None:
    """``∂p_d/∂q = A J_d A⁻¹ J`` (skewed K), against central differences of the real pixels."""
    lens, q = drawn

    def real(q: np.ndarray) -> np.ndarray:
        uv, _ = project(K, features_in_camera(bTc, ROBOT.fkine(q), POINTS))
        return lens.distort(uv).ravel()

    uv, z = _ideal_pixels(q)
    lens.check_valid(lens.normalise(uv), "test")  # the strategy's promise
    J = through_lens(
        FeatureJacobian.from_pose(K, bTc)(uv, z, ROBOT.jacob0(q), ROBOT.fkine(q)), lens, uv
    )
    h = 1e-6
    J_fd = np.column_stack([(real(q + h * e) - real(q - h * e)) / (2 * h) for e in np.eye(6)])
    assert np.abs(J - J_fd).max() <= 1e-5 * max(1.0, np.abs(J_fd).max())


@settings(max_examples=10, deadline=None)
@given(k1=st.floats(-0.4, -0.02), beyond=st.floats(1.001, 3.0))
def test_points_beyond_the_valid_radius_are_refused(k1: float, beyond: float) -> None:
    """Planned waypoints past the radius where the distortion folds over: a clear refusal."""
    lens = Lens(K, "plumb_bob", np.array([k1, 0.0, 0.0, 0.0, 0.0]))
    assert np.isclose(lens.valid_radius, np.sqrt(-1 / (3 * k1)), rtol=1e-3)  # d(r + k1 r³)/dr = 0
    x = np.array([[beyond * lens.valid_radius, 0.0]])
    uv = (K @ np.column_stack([x, np.ones(1)]).T).T[:, :2]
    with pytest.raises(DegenerateGeometryError, match="valid radius"):
        distort_path(lens, uv[None])
