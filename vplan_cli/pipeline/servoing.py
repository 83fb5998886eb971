"""Stage ``servo``: the scene's simulated robot follows a planned image trajectory (§3–4).

:func:`servo` checks that the trajectory belongs to the scene, builds the plant (robot,
camera, feature model) and the controller's estimate (eq. 46), runs the controller of
eq. (45) through every reference, and summarises the run against the scene's desired pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from vplan_cli.core.jacobian import DepthSource, JacobianSource
from vplan_cli.core.servo import ServoSettings
from vplan_cli.errors import InputError, Remedy, Warn, about, warner

if TYPE_CHECKING:
    from vplan_cli.core.servo import Estimate, Plant, ServoRun
    from vplan_cli.io.runlog import RunRecord
    from vplan_cli.io.scene import Scene
    from vplan_cli.io.summary import EstimateReport, Summary
    from vplan_cli.io.trajectory import Trajectory

START_TOLERANCE_PX = 5.0
"""Default largest distance between the trajectory's step 0 and the scene's initial image."""


@dataclass(frozen=True)
class EstimateErrors:
    """The errors of the controller's camera model and depths (eq. 46).

    Attributes:
        intrinsics_error: ``K̂``: focal lengths and skew x (1 + e), principal point x (1 - e).
        camera_rotation_error_deg: ``bT̂_c`` rotated by this about a fixed axis, degrees.
        camera_translation_error_m: ``bT̂_c`` shifted by this along that axis, m.
        depth: where the depths ``ẑ`` come from.
        depth_error: the depths used x (1 + e).
    """

    intrinsics_error: float = 0.0
    camera_rotation_error_deg: float = 0.0
    camera_translation_error_m: float = 0.0
    depth: DepthSource = DepthSource.planned
    depth_error: float = 0.0

    def problems(self) -> list[tuple[str, str]]:
        """``(field, what is wrong)`` for every invalid error (empty when valid)."""
        out: list[tuple[str, str]] = []
        values = {
            "intrinsics_error": self.intrinsics_error,
            "camera_rotation_error_deg": self.camera_rotation_error_deg,
            "camera_translation_error_m": self.camera_translation_error_m,
            "depth_error": self.depth_error,
        }
        out += [
            (k, f"must be a finite number, got {v}")
            for k, v in values.items()
            if not math.isfinite(v)
        ]
        if math.isfinite(self.intrinsics_error) and not -1.0 < self.intrinsics_error < 1.0:
            out.append(("intrinsics_error", f"must be in (-1, 1), got {self.intrinsics_error}"))
        if self.depth_error <= -1.0:
            out.append(("depth_error", f"must be > -1, got {self.depth_error}"))
        return out


@dataclass(frozen=True)
class ServoSetup:
    """The checked inputs of a run.

    Attributes:
        scene: the scene (with a robot).
        trajectory: the planned references, features in id order.
        plant: the simulated robot and true camera; model points in the trajectory's id order.
        q0: (n,) the robot's initial joints, rad.
        start_offset_px: largest distance of step 0 from the initial image at ``q0``, px.
        desired_offset_px: largest distance of the last step from the desired image, px.
        trajectory_source: how the trajectory is named in messages and the summary.
        scene_source: how the scene is named in messages and the summary.
    """

    scene: Scene
    trajectory: Trajectory
    plant: Plant
    q0: np.ndarray
    start_offset_px: float
    desired_offset_px: float
    trajectory_source: str = "trajectory"
    scene_source: str = "scene"


@dataclass(frozen=True)
class ServoResult:
    """A servo run and its summary.

    Attributes:
        run: the run, one row per iteration.
        summary: errors against the scene's desired pose, joint ranges, the controller.
        references: (S, 2N) the reference images, pixels ``u0, v0, u1, v1, ...``.
        step: the integration step Δt, s.
    """

    run: ServoRun
    summary: Summary
    references: np.ndarray = field(repr=False)
    step: float

    def record(self) -> RunRecord:
        """The run as a log record (joint velocities by finite differences, the last 0)."""
        from vplan_cli.io.runlog import RunRecord

        run = self.run
        dq = np.zeros_like(run.q)
        dq[:-1] = np.diff(run.q, axis=0) / self.step
        return RunRecord(
            stamps_ns=np.round(run.time * 1e9).astype(np.int64),
            joint_names=[f"q{j + 1}" for j in range(run.q.shape[1])],
            q=run.q,
            dq=dq,
            poses=run.poses,
            features=run.features,
            reference_index=run.reference_index,
            references=self.references,
            error_norm=run.error_norm,
        )


def servo_setup(
    trajectory: Trajectory,
    scene: Scene,
    start_tolerance_px: float = START_TOLERANCE_PX,
    *,
    trajectory_source: str | Path = "trajectory",
    scene_source: str | Path = "scene",
    warn: Warn | None = None,
) -> ServoSetup:
    """Check that a trajectory and a scene belong together; build the plant.

    Args:
        trajectory: the planned references.
        scene: the scene: camera, features, robot, initial and desired poses.
        start_tolerance_px: the largest allowed distance of step 0 from the initial image.
        trajectory_source: names the trajectory in errors and warnings (e.g. its file).
        scene_source: names the scene in errors and warnings.
        warn: receives the warnings (last step far from the desired image, ``q_initial``
            not at the initial pose); default a ``VplanWarning``.

    Raises:
        InputError: no robot, other feature ids, step 0 too far from the initial image,
            an unknown robot model.
    """
    from vplan_cli.core.geometry import project
    from vplan_cli.core.kinematics import manipulator
    from vplan_cli.core.servo import Plant
    from vplan_cli.core.simulation import features_in_camera

    traj_src, scene_src = str(trajectory_source), str(scene_source)
    emit = warner(warn)
    traj = trajectory
    if scene.robot is None:
        msg = "has no robot: vplan servo needs robot.model and robot.q_initial"
        raise InputError(msg, scene_src)
    scene_ids = {int(i) for i in scene.feature_ids()}
    traj_ids = {int(i) for i in traj.ids}
    if scene_ids != traj_ids:
        missing, extra = sorted(scene_ids - traj_ids), sorted(traj_ids - scene_ids)
        msg = (
            f"feature ids {sorted(traj_ids)} do not match the ids {sorted(scene_ids)} of the "
            f"scene {scene_src} (missing {missing}, extra {extra})"
        )
        raise InputError(msg, traj_src)
    with about(scene_src):
        robot = manipulator(scene.robot.model, scene.robot.remove_pedestal)
        by_id = {f.id: f.position for f in scene.features}
        points = np.array([by_id[int(i)] for i in traj.ids], dtype=float)  # id order
        K = np.asarray(scene.camera.K, dtype=float)
        bTc = scene.camera.pose.matrix()
        lens = scene.camera.lens()
        plant = Plant(robot=robot, K=K, bTc=bTc, model_points=points, lens=lens)
        q0 = np.asarray(scene.robot.q_initial, dtype=float)
        uv0, _ = plant.project(q0)
        uv1, _ = project(K, features_in_camera(bTc, scene.desired_pose.matrix(), points))
        if lens is not None:
            uv1 = lens.distort(uv1)
    start_offset = float(np.linalg.norm(traj.uv[0] - uv0, axis=1).max())
    if start_offset > start_tolerance_px:
        msg = (
            f"step 0 is {start_offset:.3g} px from the initial image of the scene {scene_src} at "
            f"robot.q_initial (tolerance {start_tolerance_px:g} px): it looks planned for another "
            "scene"
        )
        raise InputError(msg, traj_src, remedy=Remedy.start_tolerance)
    desired_offset = float(np.linalg.norm(traj.uv[-1] - uv1, axis=1).max())
    if desired_offset > start_tolerance_px:
        emit(
            f"{traj_src}: the last step is {desired_offset:.3g} px from the desired image of "
            f"{scene_src}; the servo regulates to the last step"
        )
    start_pose_error = float(
        np.linalg.norm(robot.fkine(q0)[:3, 3] - scene.initial_pose.matrix()[:3, 3])
    )
    if start_pose_error > 1e-3:
        emit(
            f"{scene_src}: fkine(robot.q_initial) is {start_pose_error * 1e3:.3g} mm from "
            "initial_pose"
        )
    return ServoSetup(scene, traj, plant, q0, start_offset, desired_offset, traj_src, scene_src)


def controller_estimate(
    setup: ServoSetup, errors: EstimateErrors
) -> tuple[Estimate, EstimateReport]:
    """The controller's ``K̂``, ``bT̂_c`` and ``ẑ`` of eq. (46), and their report.

    Raises:
        InputError: the estimated camera sees the end-effector behind it (``setting``
            ``camera_rotation_error_deg``).
        InputError: ``planned`` depths asked of a trajectory without (positive) depths.
    """
    from vplan_cli.core.jacobian import depth_scale, perturbed_intrinsics, perturbed_pose
    from vplan_cli.core.servo import Estimate
    from vplan_cli.io.summary import EstimateReport

    K_hat = perturbed_intrinsics(setup.plant.K, errors.intrinsics_error)
    bTc_hat = perturbed_pose(
        setup.plant.bTc,
        math.radians(errors.camera_rotation_error_deg),
        errors.camera_translation_error_m,
    )
    planned_depths = setup.trajectory.depths
    factor = 1.0 + errors.depth_error
    scale = None
    ref_depths = None
    depth = DepthSource(errors.depth)
    if depth is not DepthSource.true:
        scale = depth_scale(bTc_hat, setup.plant.robot.fkine(setup.q0))
        if not scale > 0:
            msg = "the estimated camera sees the end-effector behind it"
            raise InputError(msg, setting="camera_rotation_error_deg")
        if depth is DepthSource.planned:
            if planned_depths is None or not np.all(np.isfinite(planned_depths)):
                msg = "has no depth column"
                raise InputError(msg, setup.trajectory_source, remedy=Remedy.depth_not_planned)
            if not np.all(planned_depths > 0):
                msg = "depth: must be > 0 for planned depths"
                raise InputError(msg, setup.trajectory_source, remedy=Remedy.depth_not_planned)
            ref_depths = planned_depths * (scale * factor)
        else:
            ref_depths = np.full(setup.trajectory.uv.shape[:2], scale * factor)
    estimate = Estimate(K=K_hat, bTc=bTc_hat, reference_depths=ref_depths, depth_factor=factor)
    return estimate, EstimateReport(
        intrinsics_error=errors.intrinsics_error,
        camera_rotation_error_deg=errors.camera_rotation_error_deg,
        camera_translation_error_m=errors.camera_translation_error_m,
        depth=depth,
        depth_error=errors.depth_error,
        depth_scale_m=scale,
    )


def summarise(
    setup: ServoSetup,
    run: ServoRun,
    settings: ServoSettings,
    estimate_report: EstimateReport | None = None,
    log: str | Path = "",
) -> Summary:
    """The summary of a run: errors against the scene's desired pose, joint ranges."""
    from vplan_cli.core.geometry import rotation_angle
    from vplan_cli.io.summary import ControllerReport, Summary

    assert setup.scene.robot is not None
    limits = setup.scene.robot.limits()
    qmin, qmax = run.q.min(axis=0), run.q.max(axis=0)
    bT1 = setup.scene.desired_pose.matrix()
    T_end = run.poses[-1]
    jacobian = JacobianSource.true if estimate_report is None else JacobianSource.estimated
    return Summary(
        converged=run.converged,
        iterations=run.iterations,
        stop_reason=run.stop_reason,
        stop_detail=run.stop_detail,
        final_feature_error_px=float(
            np.linalg.norm(run.features[-1] - setup.trajectory.uv[-1].ravel())
        ),
        final_position_error_m=float(np.linalg.norm(T_end[:3, 3] - bT1[:3, 3])),
        final_rotation_error_rad=rotation_angle(T_end[:3, :3].T @ bT1[:3, :3]),
        reference_count=len(setup.trajectory.sigmas),
        reference_reached=run.reference_reached,
        first_reference=run.first_reference,
        references_at_minimum=run.references_at_minimum,
        largest_minimum_error_px=run.largest_minimum_error_px,
        singular_steps=run.singular_steps,
        reference_at_stop=int(run.reference_index[-1]),
        final_reference_error_px=float(run.error_norm[-1]),
        joint_min=qmin.tolist(),
        joint_max=qmax.tolist(),
        joint_limits=limits.tolist(),
        joints_within_limits=bool(np.all(qmin > limits[:, 0]) and np.all(qmax < limits[:, 1])),
        joints_within_pi=bool(np.all(qmin > -math.pi) and np.all(qmax < math.pi)),
        start_image_offset_px=setup.start_offset_px,
        desired_image_offset_px=setup.desired_offset_px,
        wall_time_s=run.wall_time_s,
        time_per_iteration_us=run.wall_time_s / max(run.iterations, 1) * 1e6,
        simulated_time_s=float(run.time[-1]),
        controller=ControllerReport(
            jacobian=jacobian,
            inverse=settings.inverse,
            gain=settings.gain,
            step_s=settings.step,
            damping=settings.damping,
            max_joint_step_rad=settings.max_joint_step,
            threshold_px=settings.threshold_px,
            final_threshold_px=settings.final_threshold_px,
            max_iterations=settings.max_iterations,
            stall_window=settings.stall_window,
            stall_ratio=settings.stall_ratio,
        ),
        estimate=estimate_report,
        trajectory=setup.trajectory_source,
        scene=setup.scene_source,
        log=str(log),
    )


def servo(
    trajectory: Trajectory,
    scene: Scene,
    settings: ServoSettings | None = None,
    estimate: EstimateErrors | None = None,
    *,
    start_tolerance_px: float = START_TOLERANCE_PX,
    log: str | Path = "",
    trajectory_source: str | Path = "trajectory",
    scene_source: str | Path = "scene",
    warn: Warn | None = None,
) -> ServoResult:
    """Servo the scene's robot along a planned image trajectory (eq. 35–46).

    Args:
        trajectory: the planned references (``plan``).
        scene: the scene it was planned for (camera, features, robot, desired pose).
        settings: the controller (default :class:`~vplan_cli.core.servo.ServoSettings`).
        estimate: ``None`` for the true Jacobian (eq. 45), else the errors of the
            estimated one (eq. 46).
        start_tolerance_px: see :func:`servo_setup`.
        log: the log's name, recorded in the summary.
        trajectory_source: names the trajectory in errors, warnings and the summary.
        scene_source: names the scene in errors, warnings and the summary.
        warn: receives the warnings of :func:`servo_setup`.

    Returns:
        The run (converged or not: see ``run.converged``) and its summary.

    Raises:
        InputError: invalid settings, or see :func:`servo_setup` and
            :func:`controller_estimate`.
    """
    from vplan_cli.core.servo import servo as run_servo

    settings = ServoSettings() if settings is None else settings
    for name, problem in [*settings.problems(), *(estimate.problems() if estimate else [])]:
        raise InputError(problem, setting=name)
    setup = servo_setup(
        trajectory,
        scene,
        start_tolerance_px,
        trajectory_source=trajectory_source,
        scene_source=scene_source,
        warn=warn,
    )
    est, report = (None, None) if estimate is None else controller_estimate(setup, estimate)
    run = run_servo(setup.plant, setup.q0, setup.trajectory.uv, settings, est)
    return ServoResult(
        run=run,
        summary=summarise(setup, run, settings, report, log),
        references=setup.trajectory.uv.reshape(len(setup.trajectory.uv), -1),
        step=settings.step,
    )
