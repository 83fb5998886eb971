"""The ``vplan servo`` command: follow a planned trajectory with the simulated PUMA560 (§3–4)."""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from vplan_cli.errors import InputError, UsageError, about

if TYPE_CHECKING:
    import numpy as np

    from vplan_cli.core.servo import Estimate, Plant, ServoRun, ServoSettings
    from vplan_cli.io.runlog import RunRecord
    from vplan_cli.io.scene import Scene
    from vplan_cli.io.summary import EstimateReport, Summary
    from vplan_cli.io.trajectory import Trajectory

EXIT_NOT_CONVERGED = 3
"""docs/contract.md: the run ended without converging; log and summary are written."""


class InverseChoice(StrEnum):
    """``--inverse``: the J⁺ of eq. (45)."""

    dls = "dls"
    pinv = "pinv"


class JacobianChoice(StrEnum):
    """``--jacobian``: the true J (eq. 45) or an estimate from perturbed parameters (eq. 46)."""

    true = "true"
    estimated = "estimated"


class DepthChoice(StrEnum):
    """``--depth``: the depths ẑ of the estimated Jacobian."""

    true = "true"
    planned = "planned"
    constant = "constant"


_OPTION = {
    "gain": "--gain",
    "step": "--step",
    "threshold_px": "--threshold",
    "final_threshold_px": "--final-threshold",
    "max_iterations": "--max-iterations",
    "damping": "--damping",
    "max_joint_step": "--max-joint-step",
    "stall_window": "--stall-window",
    "stall_ratio": "--stall-ratio",
}


def servo(
    trajectory: Annotated[Path, typer.Argument(help="Trajectory CSV (vplan plan).")],
    scene: Annotated[
        Path,
        typer.Option("--scene", help="Scene file (JSON): camera, features, robot, desired pose."),
    ],
    out: Annotated[
        Path, typer.Option("--out", help="Bag log: *.bag ROS1, *.mcap or a directory ROS2 (mcap).")
    ],
    summary: Annotated[
        Path | None, typer.Option("--summary", help="Summary JSON to write.")
    ] = None,
    gain: Annotated[float, typer.Option("--gain", help="λ of eq. (45), 1/s.")] = 20.0,
    step: Annotated[float, typer.Option("--step", help="Fixed integration step Δt, s.")] = 0.01,
    threshold: Annotated[
        float,
        typer.Option("--threshold", help="Switch to the next reference below this error, px."),
    ] = 0.5,
    final_threshold: Annotated[
        float,
        typer.Option(
            "--final-threshold", help="Converged below this error to the last reference, px."
        ),
    ] = 0.01,
    max_iterations: Annotated[int, typer.Option("--max-iterations", help="Iteration cap.")] = 20000,
    inverse: Annotated[
        InverseChoice,
        typer.Option(
            "--inverse", help="dls: damped least squares; pinv: pseudo-inverse (the paper)."
        ),
    ] = InverseChoice.dls,
    damping: Annotated[
        float, typer.Option("--damping", help="μ of dls: (JᵀJ + μ²I)⁻¹Jᵀ, px/rad.")
    ] = 0.5,
    max_joint_step: Annotated[
        float | None,
        typer.Option(
            "--max-joint-step", help="Limit every joint's step to this, rad per iteration."
        ),
    ] = None,
    stall_window: Annotated[
        int,
        typer.Option(
            "--stall-window", help="Stop as stalled after this many iterations without progress."
        ),
    ] = 500,
    stall_ratio: Annotated[
        float,
        typer.Option(
            "--stall-ratio", help="Progress = the error falls below this fraction of its best."
        ),
    ] = 0.99,
    jacobian: Annotated[
        JacobianChoice, typer.Option("--jacobian", help="true (eq. 45) or estimated (eq. 46).")
    ] = JacobianChoice.true,
    intrinsics_error: Annotated[
        float,
        typer.Option(
            "--intrinsics-error",
            help="Estimated K: focal lengths, skew x (1+e), principal point x (1-e).",
        ),
    ] = 0.0,
    camera_rotation_error: Annotated[
        float,
        typer.Option(
            "--camera-rotation-error", help="Estimated camera pose rotated by this, degrees."
        ),
    ] = 0.0,
    camera_translation_error: Annotated[
        float,
        typer.Option(
            "--camera-translation-error", help="Estimated camera pose shifted by this, metres."
        ),
    ] = 0.0,
    depth: Annotated[
        DepthChoice | None,
        typer.Option(
            "--depth",
            help="Depths of the estimated J: planned (trajectory, scale-free; the default), "
            "constant, true.",
        ),
    ] = None,
    depth_error: Annotated[
        float, typer.Option("--depth-error", help="Estimated depths x (1+e).")
    ] = 0.0,
    start_tolerance: Annotated[
        float,
        typer.Option(
            "--start-tolerance",
            help="Largest allowed distance between step 0 and the scene's initial image, px.",
        ),
    ] = 5.0,
) -> None:
    """Servo the scene's robot along a planned image trajectory (eq. 35–46).

    Exit 0 when converged, 3 when the run ended without converging (log and summary
    are written either way).
    """

    from vplan_cli.core.servo import ServoSettings

    settings = ServoSettings(
        gain=gain,
        step=step,
        threshold_px=threshold,
        final_threshold_px=final_threshold,
        max_iterations=max_iterations,
        inverse=inverse.value,
        damping=damping,
        max_joint_step=max_joint_step,
        stall_window=stall_window,
        stall_ratio=stall_ratio,
    )
    for field, problem in settings.problems():
        raise UsageError(problem, _OPTION[field])
    _check_estimate_options(
        jacobian,
        intrinsics_error,
        camera_rotation_error,
        camera_translation_error,
        depth,
        depth_error,
    )
    if not (math.isfinite(start_tolerance) and start_tolerance > 0):
        raise UsageError(f"must be a finite number > 0, got {start_tolerance}", "--start-tolerance")
    if summary is not None and summary.resolve() == out.resolve():
        raise UsageError("must differ from --out", "--summary")

    from vplan_cli.core.servo import servo as run_servo
    from vplan_cli.io.files import write_model
    from vplan_cli.io.runlog import check_log_target

    check_log_target(out)
    setup = _load(trajectory, scene, start_tolerance)
    estimate, estimate_report = None, None
    if jacobian is JacobianChoice.estimated:
        estimate, estimate_report = _estimate(
            setup,
            intrinsics_error,
            camera_rotation_error,
            camera_translation_error,
            depth or DepthChoice.planned,
            depth_error,
        )
    run = run_servo(setup.plant, setup.q0, setup.traj.uv, settings, estimate)
    report = _summarise(setup, run, settings, jacobian, estimate_report, out)
    refs = setup.traj.uv.reshape(len(setup.traj.uv), -1)
    _write_log(out, _record(run, refs, settings))
    if summary is not None:
        write_model(summary, report)
    _report(report, out, summary)
    if not run.converged:
        raise typer.Exit(EXIT_NOT_CONVERGED)


@dataclass(frozen=True)
class _Setup:
    """The checked inputs of a run."""

    trajectory: Path
    scene: Path
    scn: Scene
    traj: Trajectory
    plant: Plant
    q0: np.ndarray
    start_offset_px: float
    desired_offset_px: float


def _load(trajectory: Path, scene: Path, start_tolerance: float) -> _Setup:
    """Read the scene and trajectory; check that they belong together."""
    import numpy as np

    from vplan_cli.core.geometry import project
    from vplan_cli.core.kinematics import manipulator
    from vplan_cli.core.servo import Plant
    from vplan_cli.core.simulation import features_in_camera
    from vplan_cli.io.files import read_model
    from vplan_cli.io.scene import Scene
    from vplan_cli.io.trajectory import read_trajectory

    scn = read_model(scene, Scene)
    traj = read_trajectory(trajectory)
    if scn.robot is None:
        raise InputError("has no robot: vplan servo needs robot.model and robot.q_initial", scene)
    scene_ids = {int(i) for i in scn.feature_ids()}
    traj_ids = {int(i) for i in traj.ids}
    if scene_ids != traj_ids:
        missing, extra = sorted(scene_ids - traj_ids), sorted(traj_ids - scene_ids)
        msg = (
            f"feature ids {sorted(traj_ids)} do not match the ids {sorted(scene_ids)} of the "
            f"scene {scene} (missing {missing}, extra {extra})"
        )
        raise InputError(msg, trajectory)
    with about(scene):
        try:
            robot = manipulator(scn.robot.model, scn.robot.remove_pedestal)
        except ValueError as err:
            raise InputError(str(err)) from None
        by_id = {f.id: f.position for f in scn.features}
        points = np.array([by_id[int(i)] for i in traj.ids], dtype=float)  # id order
        K = np.asarray(scn.camera.K, dtype=float)
        bTc = scn.camera.pose.matrix()
        plant = Plant(robot=robot, K=K, bTc=bTc, model_points=points)
        q0 = np.asarray(scn.robot.q_initial, dtype=float)
        uv0, _ = plant.project(q0)
        uv1, _ = project(K, features_in_camera(bTc, scn.desired_pose.matrix(), points))
    start_offset = float(np.linalg.norm(traj.uv[0] - uv0, axis=1).max())
    if start_offset > start_tolerance:
        msg = (
            f"step 0 is {start_offset:.3g} px from the initial image of the scene {scene} at "
            f"robot.q_initial (tolerance {start_tolerance:g} px, --start-tolerance): was it "
            "planned for another scene?"
        )
        raise InputError(msg, trajectory)
    desired_offset = float(np.linalg.norm(traj.uv[-1] - uv1, axis=1).max())
    if desired_offset > start_tolerance:
        _warn(
            f"{trajectory}: the last step is {desired_offset:.3g} px from the desired image of "
            f"{scene}; the servo regulates to the last step"
        )
    start_pose_error = float(
        np.linalg.norm(robot.fkine(q0)[:3, 3] - scn.initial_pose.matrix()[:3, 3])
    )
    if start_pose_error > 1e-3:
        _warn(
            f"{scene}: fkine(robot.q_initial) is {start_pose_error * 1e3:.3g} mm from initial_pose"
        )
    return _Setup(trajectory, scene, scn, traj, plant, q0, start_offset, desired_offset)


def _summarise(
    setup: _Setup,
    run: ServoRun,
    settings: ServoSettings,
    jacobian: JacobianChoice,
    estimate_report: EstimateReport | None,
    out: Path,
) -> Summary:
    """The summary of a run: errors against the scene's desired pose, joint ranges."""
    import numpy as np

    from vplan_cli.core.geometry import rotation_angle
    from vplan_cli.io.summary import ControllerReport, Summary

    assert setup.scn.robot is not None
    limits = setup.scn.robot.limits()
    qmin, qmax = run.q.min(axis=0), run.q.max(axis=0)
    bT1 = setup.scn.desired_pose.matrix()
    T_end = run.poses[-1]
    return Summary(
        converged=run.converged,
        iterations=run.iterations,
        stop_reason=run.stop_reason,
        stop_detail=run.stop_detail,
        final_feature_error_px=float(np.linalg.norm(run.features[-1] - setup.traj.uv[-1].ravel())),
        final_position_error_m=float(np.linalg.norm(T_end[:3, 3] - bT1[:3, 3])),
        final_rotation_error_rad=rotation_angle(T_end[:3, :3].T @ bT1[:3, :3]),
        reference_count=len(setup.traj.sigmas),
        reference_reached=run.reference_reached,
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
            jacobian=jacobian.value,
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
        trajectory=str(setup.trajectory),
        scene=str(setup.scene),
        log=str(out),
    )


def _check_estimate_options(
    jacobian: JacobianChoice,
    intrinsics_error: float,
    rotation_deg: float,
    translation_m: float,
    depth: DepthChoice | None,
    depth_error: float,
) -> None:
    values = {
        "--intrinsics-error": intrinsics_error,
        "--camera-rotation-error": rotation_deg,
        "--camera-translation-error": translation_m,
        "--depth-error": depth_error,
    }
    for option, value in values.items():
        if not math.isfinite(value):
            raise UsageError(f"must be a finite number, got {value}", option)
        if jacobian is JacobianChoice.true and value != 0.0:
            raise UsageError("needs --jacobian estimated", option)
    if jacobian is JacobianChoice.true and depth is not None:
        raise UsageError("needs --jacobian estimated", "--depth")
    if not -1.0 < intrinsics_error < 1.0:
        raise UsageError(f"must be in (-1, 1), got {intrinsics_error}", "--intrinsics-error")
    if depth_error <= -1.0:
        raise UsageError(f"must be > -1, got {depth_error}", "--depth-error")


def _estimate(
    setup: _Setup,
    intrinsics_error: float,
    rotation_deg: float,
    translation_m: float,
    depth: DepthChoice,
    depth_error: float,
) -> tuple[Estimate, EstimateReport]:
    """The controller's K̂, bT̂c and ẑ of eq. (46)."""
    import numpy as np

    from vplan_cli.core.geometry import invert
    from vplan_cli.core.jacobian import perturbed_intrinsics, perturbed_pose
    from vplan_cli.core.servo import Estimate
    from vplan_cli.io.summary import EstimateReport

    K_hat = perturbed_intrinsics(setup.plant.K, intrinsics_error)
    bTc_hat = perturbed_pose(setup.plant.bTc, math.radians(rotation_deg), translation_m)
    bT0 = setup.plant.robot.fkine(setup.q0)
    planned_depths = setup.traj.depths
    trajectory = setup.trajectory
    factor = 1.0 + depth_error
    scale = None
    ref_depths = None
    if depth is not DepthChoice.true:
        # The plan's depths are scaled (mean initial depth 1): the metric scale is the
        # estimated camera's depth of the end-effector origin at the start.
        scale = float((invert(bTc_hat) @ bT0)[2, 3])
        if not scale > 0:
            msg = "the estimated camera sees the end-effector behind it (--camera-rotation-error)"
            raise UsageError(msg, "--camera-rotation-error")
        if depth is DepthChoice.planned:
            if planned_depths is None or not np.all(np.isfinite(planned_depths)):
                msg = "has no depth column: use --depth constant or --depth true"
                raise InputError(msg, trajectory)
            if not np.all(planned_depths > 0):
                raise InputError("depth: must be > 0 for --depth planned", trajectory)
            ref_depths = planned_depths * (scale * factor)
        else:
            ref_depths = np.full(setup.traj.uv.shape[:2], scale * factor)
    estimate = Estimate(K=K_hat, bTc=bTc_hat, reference_depths=ref_depths, depth_factor=factor)
    return estimate, EstimateReport(
        intrinsics_error=intrinsics_error,
        camera_rotation_error_deg=rotation_deg,
        camera_translation_error_m=translation_m,
        depth=depth.value,
        depth_error=depth_error,
        depth_scale_m=scale,
    )


def _record(run: ServoRun, references: np.ndarray, settings: ServoSettings) -> RunRecord:
    import numpy as np

    from vplan_cli.io.runlog import RunRecord

    dq = np.zeros_like(run.q)
    dq[:-1] = np.diff(run.q, axis=0) / settings.step
    return RunRecord(
        stamps_ns=np.round(run.time * 1e9).astype(np.int64),
        joint_names=[f"q{j + 1}" for j in range(run.q.shape[1])],
        q=run.q,
        dq=dq,
        poses=run.poses,
        features=run.features,
        reference_index=run.reference_index,
        references=references,
        error_norm=run.error_norm,
    )


def _write_log(out: Path, record: RunRecord) -> None:
    from vplan_cli.io.runlog import write_run_log

    if not sys.stderr.isatty():
        write_run_log(out, record)
        return
    from rich.console import Console
    from rich.progress import Progress

    with Progress(transient=True, console=Console(stderr=True)) as bar:
        task = bar.add_task(f"writing {out.name}", total=len(record.stamps_ns))
        write_run_log(out, record, lambda done, total: bar.update(task, completed=done))


def _warn(text: str) -> None:
    typer.echo(f"warning: {text}", err=True)


def _report(s: Summary, out: Path, summary: Path | None) -> None:
    state = "converged" if s.converged else f"NOT converged ({s.stop_reason})"
    lo, hi = min(s.joint_min), max(s.joint_max)
    typer.echo(
        f"{state} after {s.iterations} iterations ({s.simulated_time_s:.2f} s simulated, "
        f"{s.time_per_iteration_us:.0f} µs/iteration): reference {s.reference_reached} of "
        f"0..{s.reference_count - 1} reached; feature error {s.final_feature_error_px:.3g} px, "
        f"position {s.final_position_error_m * 1e3:.3g} mm, rotation "
        f"{s.final_rotation_error_rad * 1e3:.3g} mrad; joints in [{lo:.2f}, {hi:.2f}] rad, "
        f"{'within' if s.joints_within_limits else 'OUTSIDE'} the scene's limits"
    )
    if not s.converged:
        typer.echo(f"stopped: {s.stop_detail}")
    typer.echo(f"wrote {out}" + (f", {summary}" if summary is not None else ""))
