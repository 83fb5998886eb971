"""The ``vplan servo`` command: follow a planned trajectory with the simulated PUMA560 (§3–4)."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from vplan_cli import interrupts
from vplan_cli.cli.flags import SETTING_FLAGS
from vplan_cli.core.jacobian import DepthSource, JacobianSource
from vplan_cli.core.servo import Inverse, ServoSettings
from vplan_cli.errors import UsageError
from vplan_cli.pipeline.servoing import START_TOLERANCE_PX, EstimateErrors

if TYPE_CHECKING:
    from vplan_cli.io.files import Outputs
    from vplan_cli.io.runlog import RunRecord
    from vplan_cli.io.summary import Summary

EXIT_NOT_CONVERGED = 3
"""docs/contract.md: the run ended without converging; log and summary are written."""


InverseChoice = Inverse
"""``--inverse``: the J⁺ of eq. (45)."""


JacobianChoice = JacobianSource
"""``--jacobian``: the true J (eq. 45) or an estimate from perturbed parameters (eq. 46)."""

DepthChoice = DepthSource
"""``--depth``: the depths ẑ of the estimated Jacobian."""


_SETTINGS = ServoSettings()
"""The defaults of the options are the controller's and the estimate's own."""
_ERRORS = EstimateErrors()

GAIN_BOUND = 1e4
"""--gain, 1/s."""
STEP_BOUND_S = 10.0
"""--step, s."""
THRESHOLD_BOUND_PX = 100.0
"""--threshold, px: a reference farther than this is not reached."""
DAMPING_BOUND = 1e6
"""--damping, px/rad."""
MAX_ITERATIONS = 10_000_000
"""--max-iterations (the run log keeps every iteration)."""
ESTIMATE_BOUNDS = {
    "--camera-rotation-error": 180.0,
    "--camera-translation-error": 10.0,
    "--depth-error": 100.0,
}
"""Largest magnitude of each estimate error (degrees, metres, relative)."""

LOG_BYTES_PER_ITERATION = 8 * 40
"""Memory of one iteration of the run (joints, pose; features add 16 bytes a point), bytes."""


def _check_bounds(values: dict[str, tuple[float | int | None, float, float]]) -> None:
    """Each option in ``(low, high]`` (``None``: not given)."""
    for option, (value, low, high) in values.items():
        if value is None:
            continue
        if not (math.isfinite(value) and low < value <= high):
            msg = f"must be in ({low:g}, {high:g}], got {value}"
            raise UsageError(msg, option)


def servo(
    trajectory: Annotated[
        Path, typer.Argument(metavar="TRAJECTORY", help="Trajectory CSV (vplan plan).")
    ],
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
    gain: Annotated[float, typer.Option("--gain", help="λ of eq. (45), 1/s.")] = _SETTINGS.gain,
    step: Annotated[
        float, typer.Option("--step", help="Fixed integration step Δt, s.")
    ] = _SETTINGS.step,
    threshold: Annotated[
        float,
        typer.Option("--threshold", help="Switch to the next reference below this error, px."),
    ] = _SETTINGS.threshold_px,
    final_threshold: Annotated[
        float,
        typer.Option(
            "--final-threshold", help="Converged below this error to the last reference, px."
        ),
    ] = _SETTINGS.final_threshold_px,
    max_iterations: Annotated[int, typer.Option("--max-iterations", help="Iteration cap.")] = (
        _SETTINGS.max_iterations
    ),
    inverse: Annotated[
        InverseChoice,
        typer.Option(
            "--inverse", help="dls: damped least squares; pinv: pseudo-inverse (the paper)."
        ),
    ] = _SETTINGS.inverse,
    damping: Annotated[
        float | None,
        typer.Option(
            "--damping",
            help=f"μ of dls: (JᵀJ + μ²I)⁻¹Jᵀ, px/rad [default: {_SETTINGS.damping:g}].",
            show_default=False,
        ),
    ] = None,
    max_joint_step: Annotated[
        float | None,
        typer.Option(
            "--max-joint-step", help="Limit every joint's step to this, rad per iteration."
        ),
    ] = _SETTINGS.max_joint_step,
    stall_window: Annotated[
        int,
        typer.Option(
            "--stall-window", help="Stop as stalled after this many iterations without progress."
        ),
    ] = _SETTINGS.stall_window,
    stall_ratio: Annotated[
        float,
        typer.Option(
            "--stall-ratio", help="Progress = the error falls below this fraction of its best."
        ),
    ] = _SETTINGS.stall_ratio,
    jacobian: Annotated[
        JacobianChoice, typer.Option("--jacobian", help="true (eq. 45) or estimated (eq. 46).")
    ] = JacobianChoice.true,
    intrinsics_error: Annotated[
        float,
        typer.Option(
            "--intrinsics-error",
            help="Estimated K: focal lengths, skew x (1+e), principal point x (1-e).",
        ),
    ] = _ERRORS.intrinsics_error,
    camera_rotation_error: Annotated[
        float,
        typer.Option(
            "--camera-rotation-error", help="Estimated camera pose rotated by this, degrees."
        ),
    ] = _ERRORS.camera_rotation_error_deg,
    camera_translation_error: Annotated[
        float,
        typer.Option(
            "--camera-translation-error", help="Estimated camera pose shifted by this, metres."
        ),
    ] = _ERRORS.camera_translation_error_m,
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
    ] = _ERRORS.depth_error,
    start_tolerance: Annotated[
        float,
        typer.Option(
            "--start-tolerance",
            help="Largest allowed distance between step 0 and the scene's initial image, px.",
        ),
    ] = START_TOLERANCE_PX,
) -> None:
    """Servo the scene's robot along a planned image trajectory (eq. 35–46).

    Exit 0 when converged, 3 when the run ended without converging (log and summary
    are written either way).
    """
    if math.isfinite(final_threshold) and math.isfinite(threshold) and final_threshold > threshold:
        msg = f"must not exceed --threshold ({threshold:g} px), got {final_threshold:g}"
        raise UsageError(msg, "--final-threshold")
    if damping is not None and inverse is not InverseChoice.dls:
        msg_0 = "applies to --inverse dls only"
        raise UsageError(msg_0, "--damping")
    _check_bounds(
        {
            "--gain": (gain, 0, GAIN_BOUND),
            "--step": (step, 0, STEP_BOUND_S),
            "--threshold": (threshold, 0, THRESHOLD_BOUND_PX),
            "--final-threshold": (final_threshold, 0, threshold),
            "--damping": (damping, 0, DAMPING_BOUND),
            "--max-joint-step": (max_joint_step, 0, math.pi),
            "--start-tolerance": (start_tolerance, 0, THRESHOLD_BOUND_PX * 100),
            "--max-iterations": (max_iterations, 0, MAX_ITERATIONS),
            "--stall-window": (stall_window, 0, MAX_ITERATIONS),
        }
    )
    damping = _SETTINGS.damping if damping is None else damping
    settings = ServoSettings(
        gain=gain,
        step=step,
        threshold_px=threshold,
        final_threshold_px=final_threshold,
        max_iterations=max_iterations,
        inverse=inverse,
        damping=damping,
        max_joint_step=max_joint_step,
        stall_window=stall_window,
        stall_ratio=stall_ratio,
    )
    for field, problem in settings.problems():
        raise UsageError(problem, SETTING_FLAGS[field])
    _check_estimate_options(
        jacobian,
        intrinsics_error,
        camera_rotation_error,
        camera_translation_error,
        depth,
        depth_error,
    )
    if not (math.isfinite(start_tolerance) and start_tolerance > 0):
        msg_0 = f"must be a finite number > 0, got {start_tolerance}"
        raise UsageError(msg_0, "--start-tolerance")
    from vplan_cli.core.memory import check_memory
    from vplan_cli.io.files import Outputs, is_ros2_bag_dir, read_model, write_model
    from vplan_cli.io.runlog import bag_kind, check_log_target
    from vplan_cli.io.scene import Scene
    from vplan_cli.io.trajectory import read_trajectory
    from vplan_cli.pipeline import servo as run

    check_log_target(out)
    scn = read_model(scene, Scene)
    traj = read_trajectory(trajectory)
    errors = None
    if jacobian is JacobianChoice.estimated:
        errors = EstimateErrors(
            intrinsics_error=intrinsics_error,
            camera_rotation_error_deg=camera_rotation_error,
            camera_translation_error_m=camera_translation_error,
            depth=depth or _ERRORS.depth,
            depth_error=depth_error,
        )
    with Outputs(inputs=[trajectory, scene]) as outs:
        if bag_kind(out) == "ros2-dir":
            outs.tree(out, "ROS2 bag", is_ros2_bag_dir, "--out")
        else:
            outs.file(out, "--out")
        if summary is not None:
            outs.file(summary, "--summary")
        outs.check()
        check_memory(
            max_iterations * (LOG_BYTES_PER_ITERATION + 16 * traj.uv.shape[1]),
            f"a run of up to {max_iterations} iterations",
            "give a smaller --max-iterations",
            "--max-iterations",
        )
        result = run(
            traj,
            scn,
            settings,
            errors,
            start_tolerance_px=start_tolerance,
            log=out,
            trajectory_source=trajectory,
            scene_source=scene,
            warn=_warn,
        )
        _write_log(out, result.record(), outs)
        if summary is not None:
            write_model(summary, result.summary, outs)
        outs.commit()
        interrupts.finished()  # only the report is left
    _report(result.summary, out, summary)
    if not result.run.converged:
        raise typer.Exit(EXIT_NOT_CONVERGED)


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
            msg = f"must be a finite number, got {value}"
            raise UsageError(msg, option)
        bound = ESTIMATE_BOUNDS.get(option)
        if bound is not None and abs(value) > bound:
            msg = f"must be within +-{bound:g}, got {value}"
            raise UsageError(msg, option)
        if jacobian is JacobianChoice.true and value != 0.0:
            msg = "needs --jacobian estimated"
            raise UsageError(msg, option)
    if jacobian is JacobianChoice.true and depth is not None:
        msg = "needs --jacobian estimated"
        raise UsageError(msg, "--depth")
    errors = EstimateErrors(
        intrinsics_error=intrinsics_error,
        camera_rotation_error_deg=rotation_deg,
        camera_translation_error_m=translation_m,
        depth_error=depth_error,
    )
    for field, problem in errors.problems():
        raise UsageError(problem, SETTING_FLAGS[field])


def _write_log(out: Path, record: RunRecord, outs: Outputs) -> None:
    from vplan_cli.io.runlog import write_run_log

    if not sys.stderr.isatty():
        write_run_log(out, record, outputs=outs)
        return
    from rich.console import Console
    from rich.progress import Progress

    with Progress(transient=True, console=Console(stderr=True)) as bar:
        task = bar.add_task(f"writing {out.name}", total=len(record.stamps_ns))
        write_run_log(
            out, record, lambda done, total: bar.update(task, completed=done), outputs=outs
        )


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
