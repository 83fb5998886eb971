"""The ``vplan figures`` command: the paper's section 4 figures from run logs and trajectories."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from vplan_cli.errors import InputError, UsageError, about

if TYPE_CHECKING:
    import numpy as np

    from vplan_cli.io.runlog_reader import RunLog
    from vplan_cli.io.scene import Scene
    from vplan_cli.io.trajectory import Trajectory


class FigureFormat(StrEnum):
    """``--format`` values."""

    png = "png"
    pdf = "pdf"
    svg = "svg"


RUN_FIGURES = ("error", "joints", "image", "reference_error", "pose_error", "path3d")
COMPARISON_FIGURES = ("comparison_joint_ranges", "comparison_error")


@dataclass(frozen=True)
class _Run:
    """One run log with everything drawn from it."""

    name: str
    label: str
    log: RunLog
    trajectory: Trajectory | None
    desired: np.ndarray
    desired_label: str
    limits: np.ndarray


def figures(
    out: Annotated[Path, typer.Option("--out", help="Output directory of the figures.")],
    runs: Annotated[
        list[Path] | None,
        typer.Argument(
            metavar="RUNBAG",
            help="Bag logs of `vplan servo` runs (*.bag, *.mcap, ROS2 bag directories).",
            show_default=False,
        ),
    ] = None,
    trajectory: Annotated[
        list[Path] | None,
        typer.Option(
            "--trajectory",
            "-t",
            help="Trajectory CSV of `vplan plan` (repeatable).",
            show_default=False,
        ),
    ] = None,
    scene: Annotated[
        Path | None,
        typer.Option(
            "--scene", help="Scene file: desired pose (Fig. 11), joint limits.", show_default=False
        ),
    ] = None,
    label: Annotated[
        list[str] | None,
        typer.Option(
            "--label",
            help="Legend label of each run, in order (default: its name).",
            show_default=False,
        ),
    ] = None,
    fmt: Annotated[FigureFormat, typer.Option("--format", help="Image format.")] = FigureFormat.png,
    dpi: Annotated[
        int, typer.Option("--dpi", help="Resolution of raster output, dots per inch.")
    ] = 150,
) -> None:
    """Draw the figures of the paper's section 4 from servo runs and trajectories.

    Files written into OUT (EXT = --format; RUN = a bag's name without .bag or
    .mcap; TRAJ = a trajectory's name without .csv):

    \b
      TRAJ_planned.EXT         planned image trajectories (Fig. 2)
      RUN_error.EXT            image feature error, log scale (Figs. 3a-8a)
      RUN_joints.EXT           joint trajectories and limits (Figs. 3b-8b)
      RUN_image.EXT            followed over planned trajectories (Fig. 9)
      RUN_reference_error.EXT  error at the end of each period (Fig. 10)
      RUN_pose_error.EXT       errors vs the desired pose (Fig. 11, --scene)
      RUN_path3d.EXT           end-effector position path in 3D (Fig. 12)
      comparison_joint_ranges.EXT, comparison_error.EXT  (two runs or more)

    Give --trajectory once (used for every run) or once per run (paired in
    order); with no run, only TRAJ_planned is drawn. f_d in RUN_error is the
    trajectory's last step, else the scene's desired image, else the run's
    last reference. Joint limits: the scene's robot, else (-pi, pi). All
    figures appear together, or none does.
    """
    run_paths = list(runs or [])
    traj_paths = list(trajectory or [])
    labels = list(label or [])
    _check_usage(run_paths, traj_paths, labels, dpi)

    from vplan_cli.io.files import read_model
    from vplan_cli.io.runlog_reader import read_run_log
    from vplan_cli.io.scene import Scene
    from vplan_cli.io.trajectory import read_trajectory

    if out.exists() and not out.is_dir():
        raise InputError("exists and is not a directory", out)
    trajs = {path: read_trajectory(path) for path in dict.fromkeys(traj_paths)}
    scn = read_model(scene, Scene) if scene is not None else None
    paired = traj_paths * len(run_paths) if len(traj_paths) == 1 else traj_paths
    loaded = []
    for r, path in enumerate(run_paths):
        log = read_run_log(path)
        traj_path = paired[r] if paired else None
        traj = trajs[traj_path] if traj_path is not None else None
        if traj is not None and traj_path is not None and traj.uv.shape[1] != log.feature_count:
            msg = f"has {traj.uv.shape[1]} features, the run {path} has {log.feature_count}"
            raise InputError(msg, traj_path)
        if scn is not None and len(scn.features) != log.feature_count:
            msg = f"has {len(scn.features)} features, the run {path} has {log.feature_count}"
            raise InputError(msg, scene)
        desired, desired_label = _desired_features(log, traj, scn, scene)
        limits = _joint_limits(log, scn, scene)
        name = _stem(path)
        loaded.append(
            _Run(name, labels[r] if labels else name, log, traj, desired, desired_label, limits)
        )

    names = [f"{_stem(p)}_planned" for p in trajs] + [
        f"{run.name}_{kind}" for run in loaded for kind in RUN_FIGURES
    ]
    names += list(COMPARISON_FIGURES) if len(loaded) > 1 else []
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise UsageError(
            f"two inputs would write the same figure {duplicates[0]}; rename one", "RUNBAG"
        )

    summaries = _draw(out, fmt.value, dpi, trajs, loaded, scn)
    for line in summaries:
        typer.echo(line)


def _check_usage(runs: list[Path], trajs: list[Path], labels: list[str], dpi: int) -> None:
    if not runs and not trajs:
        raise UsageError("give at least one run log or --trajectory", "RUNBAG")
    if dpi <= 0:
        raise UsageError(f"must be > 0, got {dpi}", "--dpi")
    if labels and len(labels) != len(runs):
        raise UsageError(
            f"given {len(labels)} times for {len(runs)} run(s); give it once per run", "--label"
        )
    if runs and len(trajs) not in (0, 1, len(runs)):
        msg = f"given {len(trajs)} times for {len(runs)} runs; give it once, or once per run"
        raise UsageError(msg, "--trajectory")


def _stem(path: Path) -> str:
    known = (".bag", ".mcap", ".db3", ".csv")
    return path.name[: -len(path.suffix)] if path.suffix in known else path.name


def _draw(
    out: Path,
    fmt: str,
    dpi: int,
    trajs: dict[Path, Trajectory],
    runs: list[_Run],
    scn: Scene | None,
) -> list[str]:
    """Draw and save every figure; returns one summary line per run and the list written."""
    import numpy as np
    from rich.console import Console
    from rich.progress import Progress

    from vplan_cli.plots import figures as fg
    from vplan_cli.plots import run_metrics as rm

    total = (
        len(trajs)
        + len(runs) * len(RUN_FIGURES)
        + (len(COMPARISON_FIGURES) if len(runs) > 1 else 0)
    )
    console = Console(stderr=True)
    lines: list[str] = []
    curves: list[tuple[np.ndarray, np.ndarray]] = []
    ranges: list[tuple[np.ndarray, np.ndarray]] = []
    with (
        Progress(console=console, transient=True, disable=not console.is_terminal) as progress,
        fg.FigureSet(out, fmt, dpi) as figs,
    ):
        task = progress.add_task("drawing figures", total=total)

        def add(name: str, fig: Any) -> None:
            figs.add(name, fig)
            progress.advance(task)

        for path, traj in trajs.items():
            add(
                f"{_stem(path)}_planned",
                fg.planned_image_trajectory_figure(traj.uv, traj.ids.tolist(), path.name),
            )

        for run in runs:
            log = run.log
            fstamps = log.features.stamps
            its = np.arange(len(log.features))
            error = rm.feature_error(log.features.values, run.desired)
            logged = (rm.iterations_of(log.error_norm.stamps, fstamps), log.error_norm.values[:, 0])
            add(
                f"{run.name}_error",
                fg.feature_error_figure(
                    its, error, logged, f"{run.label}: image feature error", run.desired_label
                ),
            )

            j_its = rm.iterations_of(log.joints.stamps, fstamps)
            add(
                f"{run.name}_joints",
                fg.joint_trajectory_figure(
                    j_its,
                    log.joints.values,
                    log.joint_names,
                    run.limits,
                    f"{run.label}: joint trajectories",
                ),
            )

            ids = (
                run.trajectory.ids.tolist()
                if run.trajectory is not None
                else _feature_ids(log, scn)
            )
            planned = run.trajectory.uv if run.trajectory is not None else None
            add(
                f"{run.name}_image",
                fg.followed_image_trajectory_figure(log.feature_points(), ids, planned, run.label),
            )

            active = rm.active_references(fstamps, log.reference.stamps)
            periods = rm.regulation_periods(log.features.values, log.reference.values, active)
            period_errors = np.array([p.end_error for p in periods])
            steps = None
            if run.trajectory is not None and periods:
                period_refs = log.reference.values[[p.reference for p in periods]]
                planned_rows = run.trajectory.uv.reshape(len(run.trajectory.uv), -1)
                steps = rm.trajectory_steps(period_refs, planned_rows)
            add(
                f"{run.name}_reference_error",
                fg.reference_error_figure(
                    period_errors, f"{run.label}: error at the end of each regulation period", steps
                ),
            )

            p_its = rm.iterations_of(log.ee_pose.stamps, fstamps)
            pose_note = ""
            if scn is not None:
                bT1 = scn.desired_pose.matrix()
                trans, rot = rm.pose_errors(log.positions(), log.quaternions(), bT1)
                add(
                    f"{run.name}_pose_error",
                    fg.pose_error_figure(
                        p_its, trans, rot, f"{run.label}: end-effector pose error"
                    ),
                )
                t_end, r_end = np.linalg.norm(trans[-1]), np.linalg.norm(rot[-1])
                pose_note = f", final pose error {t_end:.3g} m {r_end:.3g} rad"
            desired_position = scn.desired_pose.matrix()[:3, 3] if scn is not None else None
            add(
                f"{run.name}_path3d",
                fg.end_effector_path_figure(log.positions(), desired_position, run.label),
            )

            lo, hi = rm.joint_ranges(log.joints.values)
            curves.append((its, error))
            ranges.append((lo, hi))
            worst = max((p.end_error for p in periods), default=float("nan"))
            lines.append(
                f"{run.label}: {len(its) - 1} iterations, final ||f - f_d|| {error[-1]:.3g} px, "
                f"joints [{np.nanmin(lo):.3f}, {np.nanmax(hi):.3f}] rad, {len(periods)} "
                f"regulation period(s) (largest end error {worst:.3g} px){pose_note}"
            )

        if len(runs) > 1:
            labels = [run.label for run in runs]
            names = runs[0].log.joint_names
            if all(len(run.log.joint_names) == len(names) for run in runs):
                limits = runs[0].limits
                lows = np.array([r[0] for r in ranges])
                highs = np.array([r[1] for r in ranges])
                add(
                    "comparison_joint_ranges",
                    fg.joint_range_comparison_figure(labels, lows, highs, names, limits),
                )
            add("comparison_error", fg.error_comparison_figure(labels, curves))
    written = ", ".join(p.name for p in figs.paths)
    lines.append(f"wrote {len(figs.paths)} figures to {out}: {written}")
    return lines


def _feature_ids(log: RunLog, scn: Scene | None) -> list[int]:
    """Feature ids of a run: the scene's (sorted, as logged), else 0..N-1."""
    if scn is not None:
        return sorted(int(i) for i in scn.feature_ids())
    return list(range(log.feature_count))


def _desired_features(
    log: RunLog, traj: Trajectory | None, scn: Scene | None, scene_path: Path | None
) -> tuple[np.ndarray, str]:
    """The constant desired features ``f_d`` (2N,) in id order, and where they came from."""
    import numpy as np

    if traj is not None:
        return traj.uv[-1].reshape(-1), "||f - f_d||, f_d =\nthe trajectory's last step"
    if scn is not None and scene_path is not None:
        from vplan_cli.core.geometry import project
        from vplan_cli.core.simulation import features_in_camera

        with about(scene_path):
            cam = features_in_camera(
                scn.camera.pose.matrix(), scn.desired_pose.matrix(), scn.model_points()
            )
            uv, _ = project(np.asarray(scn.camera.K, dtype=float), cam)
        order = np.argsort(scn.feature_ids())
        return uv[order].reshape(-1), "||f - f_d||, f_d =\nthe scene's desired image"
    return log.reference.values[-1], "||f - f_d||, f_d =\nthe last logged reference"


def _joint_limits(log: RunLog, scn: Scene | None, scene_path: Path | None) -> np.ndarray:
    """(J, 2) joint limits: the scene robot's, else (-pi, pi)."""
    import numpy as np

    J = len(log.joint_names)
    if scn is not None and scn.robot is not None:
        limits = scn.robot.limits()
        if len(limits) != J:
            msg = f"its robot has {len(limits)} joints, the run {log.source} has {J}"
            raise InputError(msg, scene_path)
        return limits
    return np.tile([-np.pi, np.pi], (J, 1))
