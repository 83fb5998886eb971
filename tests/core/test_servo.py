"""The servo loop (eq. 45/46, §4 switching) on the paper's scene, and its stop rules."""

from __future__ import annotations

import math
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from vplan_cli.core.geometry import rotation_angle
from vplan_cli.core.jacobian import perturbed_intrinsics, perturbed_pose
from vplan_cli.core.kinematics import puma560
from vplan_cli.core.planning import plan_image_trajectory, sigmas_for
from vplan_cli.core.reconstruction import Center, reconstruct
from vplan_cli.core.servo import Estimate, Inverse, Plant, ServoSettings, servo
from vplan_cli.core.simulation import learning_poses, simulate_images
from vplan_cli.io.files import read_model
from vplan_cli.io.params import Params
from vplan_cli.io.scene import Scene, learning_motions

SCENE = read_model(Path(__file__).resolve().parents[2] / "data" / "scenes" / "paper.json", Scene)
assert SCENE.robot is not None
Q0 = np.asarray(SCENE.robot.q_initial, dtype=float)
bT1 = SCENE.desired_pose.matrix()
PLANT = Plant(
    robot=puma560(),
    K=np.asarray(SCENE.camera.K, dtype=float),
    bTc=SCENE.camera.pose.matrix(),
    model_points=SCENE.model_points(),  # ids 1..8 in order
)
DEFAULT = ServoSettings()


@cache
def planned(points: int) -> tuple[np.ndarray, np.ndarray]:
    """The plan of ``vplan plan --points N`` on the paper scene (centroid centre): uv, depths."""
    poses = learning_poses(SCENE.initial_pose.matrix(), bT1, learning_motions(SCENE))
    images = simulate_images(PLANT.K, PLANT.bTc, poses, SCENE.model_points())
    ids = SCENE.feature_ids()
    dicts = {
        r: {int(i): (float(u), float(v)) for i, (u, v) in zip(ids, uv, strict=True)}
        for r, uv in images.items()
    }
    prm = Params.of(reconstruct(dicts, Center.centroid))
    a = prm.arrays()
    plan = plan_image_trajectory(
        a["G01"],
        a["g0"],
        a["g01"],
        a["initial_points"],
        a["initial_depths"],
        sigmas_for(points),
        normalisation=a["normalisation"],
        desired_points=a["desired_points"],
    )
    return plan[..., :2], plan[..., 2]


def pose_errors(T: np.ndarray) -> tuple[float, float]:
    return float(np.linalg.norm(T[:3, 3] - bT1[:3, 3])), rotation_angle(T[:3, :3].T @ bT1[:3, :3])


def test_sixty_points_converge_to_the_papers_pose_inside_the_joint_limits() -> None:
    uv, _ = planned(60)
    run = servo(PLANT, Q0, uv, DEFAULT)
    assert run.converged
    assert run.stop_reason == "converged"
    assert run.reference_reached == len(uv) - 1
    assert np.linalg.norm(run.features[-1] - uv[-1].ravel()) <= 0.1
    dp, dr = pose_errors(run.poses[-1])
    assert dp <= 1e-3
    assert dr <= 1e-3
    assert np.all(np.abs(run.q) < math.pi)
    # the log is consistent with the plant
    uv_end, _ = PLANT.project(run.q[-1])
    np.testing.assert_allclose(run.features[-1], uv_end.ravel(), atol=1e-9)
    np.testing.assert_allclose(run.poses[-1], PLANT.robot.fkine(run.q[-1]), atol=1e-12)
    np.testing.assert_allclose(run.time, np.arange(run.iterations + 1) * DEFAULT.step)


def test_references_are_taken_in_turn_below_the_threshold() -> None:
    uv, _ = planned(30)
    run = servo(PLANT, Q0, uv, DEFAULT)
    refs = uv.reshape(len(uv), -1)
    idx = run.reference_index
    assert idx[0] == 1  # step 0 is the start image itself: passed at once
    assert np.all(np.diff(idx) >= 0)
    assert np.all(np.diff(idx) <= 1)
    for k in np.flatnonzero(np.diff(idx)) + 1:
        # switched at k: the image at k was within the threshold of the previous reference
        assert np.linalg.norm(run.features[k] - refs[idx[k] - 1]) < DEFAULT.threshold_px
    np.testing.assert_allclose(run.error_norm, np.linalg.norm(run.features - refs[idx], axis=1))
    assert run.error_norm[-1] < DEFAULT.final_threshold_px


def test_direct_run_reaches_the_pose_but_spins_the_joints() -> None:
    """No intermediate points (Fig. 3): with this controller the pose is reached, far outside (-π, π)."""
    uv, _ = planned(0)
    run = servo(PLANT, Q0, uv, DEFAULT)
    assert run.converged
    assert np.abs(run.q).max() > 2 * math.pi


def test_exact_estimate_is_the_true_jacobian() -> None:
    uv, _ = planned(30)
    true = servo(PLANT, Q0, uv, DEFAULT)
    same = servo(
        PLANT,
        Q0,
        uv,
        DEFAULT,
        Estimate(K=PLANT.K.copy(), bTc=PLANT.bTc.copy(), depth_factor=1.0 + 1e-15),
    )
    assert same.iterations == true.iterations
    np.testing.assert_allclose(same.q, true.q, atol=1e-9)


def test_estimated_jacobian_with_planned_depths_tolerates_calibration_errors() -> None:
    """Eq. (46): K 30 % off, camera pose 10° and 0.2 m off, depths from the scale-free plan."""
    uv, depths = planned(60)
    bTc_hat = perturbed_pose(PLANT.bTc, math.radians(10.0), 0.2)
    scale = float((np.linalg.inv(bTc_hat) @ PLANT.robot.fkine(Q0))[2, 3])
    est = Estimate(
        K=perturbed_intrinsics(PLANT.K, 0.3), bTc=bTc_hat, reference_depths=depths * scale
    )
    run = servo(PLANT, Q0, uv, DEFAULT, est)
    assert run.converged
    dp, dr = pose_errors(run.poses[-1])
    assert dp <= 1e-3
    assert dr <= 1e-3
    assert np.all(np.abs(run.q) < math.pi)


def test_an_unreachable_reference_is_left_at_its_least_squares_minimum() -> None:
    """A reference off the rigid motion (as from noisy learned images) does not stall the run.

    The robot gets as close as it can (the reducible error falls below the threshold), the
    summary counts it, and the run goes on to the goal.
    """
    uv, _ = planned(10)
    bad = uv.copy()
    bad[6, 0] += 40.0  # one point of reference 6 off the rigid motion
    run = servo(PLANT, Q0, bad, DEFAULT)
    assert run.converged
    assert run.reference_reached == 11
    assert run.references_at_minimum == 1
    assert 30.0 < run.largest_minimum_error_px < 45.0  # the irreducible part of the 40 px
    ref6 = run.error_norm[run.reference_index == 6]
    assert ref6.min() > 30.0  # never reached in the ordinary sense
    exact = servo(PLANT, Q0, uv, DEFAULT)
    assert exact.references_at_minimum == 0
    assert exact.first_reference == 1
    dp = np.linalg.norm(run.poses[-1][:3, 3] - exact.poses[-1][:3, 3])
    assert dp < 1e-4


def test_a_reference_the_plant_cannot_approach_stalls_and_says_where() -> None:
    """Stalling stays for a run that cannot make progress.

    Here the features must leave a reference that the robot is pinned against by a joint
    step limit of ~0.
    """
    uv, _ = planned(10)
    run = servo(PLANT, Q0, uv, ServoSettings(max_joint_step=1e-12, stall_window=50))
    assert not run.converged
    assert run.stop_reason == "stalled"
    assert "reference 1 of 0..11" in run.stop_detail
    assert run.iterations < 1000


def test_iteration_cap() -> None:
    uv, _ = planned(60)
    run = servo(PLANT, Q0, uv, ServoSettings(max_iterations=25))
    assert run.stop_reason == "iteration_cap"
    assert not run.converged
    assert run.iterations == 25
    assert len(run.q) == 26
    assert "iteration cap 25" in run.stop_detail


def test_joint_step_limit() -> None:
    uv, _ = planned(0)
    run = servo(PLANT, Q0, uv, ServoSettings(max_joint_step=0.01, max_iterations=200))
    assert np.abs(np.diff(run.q, axis=0)).max() <= 0.01 + 1e-12


def test_pinv_at_the_singular_start_stays_finite() -> None:
    uv, _ = planned(60)
    run = servo(PLANT, Q0, uv, ServoSettings(inverse=Inverse.pinv, max_iterations=50))
    assert np.all(np.isfinite(run.q))


class Slider:
    """A 3-joint prismatic stand-in robot: ``bT_e`` = translation by ``q``."""

    n = 3
    qr = np.zeros(3)

    def fkine(self, q: np.ndarray) -> np.ndarray:
        T = np.eye(4)
        T[:3, 3] = q
        return T

    def jacob0(self, q: np.ndarray) -> np.ndarray:
        return np.vstack([np.eye(3), np.zeros((3, 3))])


def test_features_behind_the_camera_stop_the_run() -> None:
    square = np.array([[-0.1, -0.1, 1.0], [0.1, -0.1, 1.0], [0.1, 0.1, 1.0], [-0.1, 0.1, 1.0]])
    # Slider is a duck-typed stand-in for a Manipulator (n, qr, fkine, jacob0), not a subclass
    plant = Plant(robot=Slider(), K=PLANT.K, bTc=np.eye(4), model_points=square)  # type: ignore[arg-type]
    start, _ = plant.project(np.zeros(3))
    goal, _ = plant.project(np.array([0.0, 0.0, -0.5]))  # twice as large: half the depth
    # gain x step = 3: every step overshoots, the points are pushed through the camera
    run = servo(plant, np.zeros(3), np.stack([start, goal]), ServoSettings(gain=300.0, step=0.01))
    assert run.stop_reason == "diverged"
    assert not run.converged
    assert "left the front of the camera" in run.stop_detail
    assert np.all(np.isfinite(run.features))
    assert np.all(plant.project(run.q[-1])[1] > 0)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("gain", 0.0),
        ("step", -1.0),
        ("threshold_px", math.nan),
        ("max_iterations", 0),
        ("damping", -1.0),
        ("max_joint_step", 0.0),
        ("stall_window", 0),
        ("stall_ratio", 1.0),
    ],
)
def test_settings_problems(field: str, value: float) -> None:
    settings = ServoSettings(**{field: value})  # type: ignore[arg-type]  # each field in turn
    assert [f for f, _ in settings.problems()] == [field]
    assert DEFAULT.problems() == []


def test_a_start_behind_the_camera_is_refused() -> None:
    from vplan_cli.errors import DegenerateGeometryError

    behind = np.array([[0.0, 0.0, -1.0], [0.1, 0.0, -1.0]])
    # Slider is a duck-typed stand-in for a Manipulator (n, qr, fkine, jacob0), not a subclass
    plant = Plant(robot=Slider(), K=PLANT.K, bTc=np.eye(4), model_points=behind)  # type: ignore[arg-type]
    with pytest.raises(DegenerateGeometryError, match="behind the camera"):
        servo(plant, np.zeros(3), np.zeros((2, 2, 2)), DEFAULT)


def test_long_runs_keep_every_iteration() -> None:
    """More iterations than the first allocation (4096 rows)."""
    uv, _ = planned(10)
    bad = uv.copy()
    bad[3, 0] += 40.0
    run = servo(PLANT, Q0, bad, ServoSettings(stall_window=5000))
    assert run.stop_reason == "stalled"
    assert run.iterations > 5000
    assert (
        len(run.q)
        == len(run.poses)
        == len(run.features)
        == len(run.error_norm)
        == run.iterations + 1
    )
    np.testing.assert_allclose(run.poses[-1], PLANT.robot.fkine(run.q[-1]), atol=1e-12)
    np.testing.assert_allclose(run.features[4096], PLANT.project(run.q[4096])[0].ravel(), atol=1e-9)


def test_an_unreachable_desired_image_converges_at_its_least_squares_minimum() -> None:
    """Noise (0.005 px) on the learned desired image: the last reference cannot be met to 0.01 px.

    The servo must stop at the minimum of the feature error (``Jᵀ f̃ ≈ 0``), as converged,
    next to the true pose, instead of stalling or running to the cap.
    """
    uv, _ = planned(60)
    noisy = uv.copy()
    noisy[-1] += np.random.default_rng(3).normal(0.0, 0.005, noisy[-1].shape)
    run = servo(PLANT, Q0, noisy, DEFAULT)
    assert run.converged, run.stop_detail
    assert "least-squares minimum" in run.stop_detail
    remaining = np.linalg.norm(run.features[-1] - noisy[-1].ravel())
    assert DEFAULT.final_threshold_px < remaining < 0.1
    dp, dr = pose_errors(run.poses[-1])
    assert dp <= 1e-3
    assert dr <= 1e-3
    assert run.iterations < 2000


def test_undamped_start_at_the_singular_qr_does_not_diverge() -> None:
    """``damping 0`` at the wrist singularity: not reported as diverged at iteration 0.

    JᵀJ is singular, the truncated pseudo-inverse takes those steps.
    """
    uv, _ = planned(30)
    run = servo(PLANT, Q0, uv, ServoSettings(damping=0.0, max_iterations=300))
    assert run.singular_steps >= 1
    assert run.stop_reason != "diverged"
    assert run.iterations > 10
    assert run.first_reference == 1
