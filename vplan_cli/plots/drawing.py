"""Draw the figures of servo runs and planned trajectories (paper §4, Figs. 2–12).

The library under ``vplan figures``: :func:`draw_figures` takes the file models (run logs,
trajectories, the scene), draws every figure named by content (``RUN_error``, ...), the
cross-run comparisons and, on request, the paper's figures by number (``fig2`` … ``fig12``),
and returns what it measured on each run (:class:`RunReport`). :func:`measure_run` gives the
same numbers without drawing (used by the reproduction report).

Which run is which paper figure (:func:`paper_figures`): Fig. 3 is the run planned with 0
intermediate points, Figs. 4–8 those with 30, 40, 50, 60 and 80, and Figs. 2 and 9–12 show
the run with the most intermediate points (80 in the paper). The point count of a run is that
of its trajectory (steps - 2). Another run with the same count gets ``figN_<run name>``.

matplotlib is imported only when figures are drawn.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from vplan_cli.errors import InputError
from vplan_cli.plots import run_metrics as rm

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from vplan_cli.io.files import Outputs
    from vplan_cli.io.runlog_reader import RunLog
    from vplan_cli.io.scene import Scene
    from vplan_cli.io.trajectory import Trajectory

RUN_FIGURES = ("error", "joints", "image", "reference_error", "pose_error", "path3d")
COMPARISON_FIGURES = ("comparison_joint_ranges", "comparison_error")

#: Intermediate points of the runs of the paper's Figs. 3–8.
PAPER_POINTS: dict[int, int] = {3: 0, 4: 30, 5: 40, 6: 50, 7: 60, 8: 80}
#: Figures the paper draws from the run with the most intermediate points (80).
PAPER_LONGEST = (2, 9, 10, 11, 12)
#: The paper's captions (§4).
PAPER_CAPTIONS: dict[int, str] = {
    2: "Fig. 2  Desired reference trajectories of the feature points in the image space",
    3: "Fig. 3  Visual servoing results for the case with no intermediate points",
    **{
        n: f"Fig. {n}  Visual servoing results for the case with {p} intermediate points"
        for n, p in PAPER_POINTS.items()
        if p
    },
    9: "Fig. 9  Followed trajectories of the image features obtained by visual servoing",
    10: "Fig. 10  Regulation error at the end of each regulation period",
    11: "Fig. 11  End-effector errors between the current and the constant desired poses",
    12: "Fig. 12  Position trajectory of the robot end-effector in 3D space",
}
#: The paper's bound on the errors at the end of the regulation periods (Fig. 10), px.
PAPER_PERIOD_BOUND_PX = 0.1


@dataclass(frozen=True)
class FigureRun:
    """One servo run to draw.

    Attributes:
        name: names its files (``<name>_error.png``, ...), e.g. the bag's stem.
        label: legend and title label.
        log: the run log.
        trajectory: the trajectory it followed, when known (f_d, planned overlay, steps).
    """

    name: str
    label: str
    log: RunLog
    trajectory: Trajectory | None = None

    @property
    def points(self) -> int | None:
        """Intermediate points of its trajectory (steps - 2), None without one."""
        return None if self.trajectory is None else len(self.trajectory.uv) - 2


@dataclass(frozen=True)
class RunReport:
    """What one run reached, as the figures show it.

    Attributes:
        name: the run's name.
        label: the run's label.
        points: intermediate points of its trajectory, None when not given.
        iterations: control iterations (logged feature messages - 1).
        final_error_px: ``||f - f_d||`` at the last iteration, pixels.
        desired_source: where ``f_d`` came from (trajectory, scene or last reference).
        joint_min: (J,) smallest value of every joint over the run, rad.
        joint_max: (J,) largest value of every joint, rad.
        period_end_errors: (P,) ``||f - f_ref||`` at the end of each regulation period, px.
        period_steps: (P,) trajectory step of each period's reference, None if unknown.
        final_position_error_m: ``||p - p_1||`` at the end (None without the scene).
        final_rotation_error_rad: rotation angle of ``R R_1^T`` at the end (None likewise).
        max_path_deviation_px: largest distance of a followed feature from its planned
            polyline over the run, pixels (None without a trajectory).
    """

    name: str
    label: str
    points: int | None
    iterations: int
    final_error_px: float
    desired_source: str
    joint_min: np.ndarray
    joint_max: np.ndarray
    period_end_errors: np.ndarray
    period_steps: np.ndarray | None
    final_position_error_m: float | None
    final_rotation_error_rad: float | None
    max_path_deviation_px: float | None

    def line(self) -> str:
        """One summary line, as ``vplan figures`` prints it."""
        worst = float(np.max(self.period_end_errors)) if len(self.period_end_errors) else np.nan
        text = (
            f"{self.label}: {self.iterations} iterations, final ||f - f_d|| "
            f"{self.final_error_px:.3g} px, joints [{np.nanmin(self.joint_min):.3f}, "
            f"{np.nanmax(self.joint_max):.3f}] rad, {len(self.period_end_errors)} "
            f"regulation period(s) (largest end error {worst:.3g} px)"
        )
        if self.final_position_error_m is not None and self.final_rotation_error_rad is not None:
            text += (
                f", final pose error {self.final_position_error_m:.3g} m "
                f"{self.final_rotation_error_rad:.3g} rad"
            )
        return text


@dataclass(frozen=True)
class FiguresResult:
    """The figures written and the measurements behind them.

    Attributes:
        paths: every figure file written, in drawing order.
        runs: one report per run, in the order given.
        paper: paper figure number -> the run (name) or trajectory it was drawn from.
    """

    paths: list[Path]
    runs: list[RunReport]
    paper: dict[int, str]


def desired_features(
    log: RunLog, trajectory: Trajectory | None, scene: Scene | None
) -> tuple[np.ndarray, str]:
    """The constant desired features ``f_d`` (2N,) in id order, and where they came from.

    The trajectory's last step when given, else the scene's desired image (eq. 8), else the
    run's last logged reference.
    """
    if trajectory is not None:
        return trajectory.uv[-1].reshape(-1), "the trajectory's last step"
    if scene is not None:
        from vplan_cli.core.geometry import project
        from vplan_cli.core.simulation import features_in_camera

        cam = features_in_camera(
            scene.camera.pose.matrix(), scene.desired_pose.matrix(), scene.model_points()
        )
        uv, _ = project(np.asarray(scene.camera.K, dtype=float), cam)
        order = np.argsort(scene.feature_ids())
        return uv[order].reshape(-1), "the scene's desired image"
    return log.reference.values[-1], "the last logged reference"


def joint_limits(log: RunLog, scene: Scene | None) -> np.ndarray:
    """(J, 2) joint limits: the scene robot's, else (-pi, pi)."""
    J = len(log.joint_names)
    if scene is not None and scene.robot is not None:
        limits = scene.robot.limits()
        if len(limits) != J:
            msg = f"its robot has {len(limits)} joints, the run {log.source} has {J}"
            raise InputError(msg)
        return limits
    return np.tile([-np.pi, np.pi], (J, 1))


def feature_ids(run: FigureRun, scene: Scene | None) -> list[int]:
    """Feature ids of a run: its trajectory's, else the scene's (sorted), else 0..N-1."""
    if run.trajectory is not None:
        return [int(i) for i in run.trajectory.ids]
    if scene is not None:
        return sorted(int(i) for i in scene.feature_ids())
    return list(range(run.log.feature_count))


def check_run(run: FigureRun, scene: Scene | None) -> None:
    """Refuse a run whose trajectory or scene has another number of features.

    Raises:
        InputError: naming the run; the caller attaches the file.
    """
    N = run.log.feature_count
    if run.trajectory is not None and run.trajectory.uv.shape[1] != N:
        msg = f"the trajectory has {run.trajectory.uv.shape[1]} features, the run has {N}"
        raise InputError(msg)
    if scene is not None and len(scene.features) != N:
        msg_0 = f"the scene has {len(scene.features)} features, the run has {N}"
        raise InputError(msg_0)


@dataclass(frozen=True)
class _Measured:
    """The arrays behind one run's figures."""

    report: RunReport
    iterations: np.ndarray
    error: np.ndarray
    desired: np.ndarray
    periods: list[rm.RegulationPeriod]
    translation: np.ndarray | None
    rotation: np.ndarray | None


def _measure(run: FigureRun, scene: Scene | None) -> _Measured:
    check_run(run, scene)
    log = run.log
    desired, source = desired_features(log, run.trajectory, scene)
    error = rm.feature_error(log.features.values, desired)
    its = np.arange(len(log.features))
    active = rm.active_references(log.features.stamps, log.reference.stamps)
    periods = rm.regulation_periods(log.features.values, log.reference.values, active)
    steps = None
    if run.trajectory is not None and periods:
        refs = log.reference.values[[p.reference for p in periods]]
        steps = rm.trajectory_steps(refs, run.trajectory.uv.reshape(len(run.trajectory.uv), -1))
    trans = rot = None
    t_end = r_end = None
    if scene is not None:
        trans, rot = rm.pose_errors(log.positions(), log.quaternions(), scene.desired_pose.matrix())
        t_end, r_end = float(np.linalg.norm(trans[-1])), float(np.linalg.norm(rot[-1]))
    deviation = None
    if run.trajectory is not None:
        deviation = float(np.max(rm.path_deviation(log.feature_points(), run.trajectory.uv)))
    lo, hi = rm.joint_ranges(log.joints.values)
    report = RunReport(
        name=run.name,
        label=run.label,
        points=run.points,
        iterations=len(its) - 1,
        final_error_px=float(error[-1]),
        desired_source=source,
        joint_min=lo,
        joint_max=hi,
        period_end_errors=np.array([p.end_error for p in periods]),
        period_steps=steps,
        final_position_error_m=t_end,
        final_rotation_error_rad=r_end,
        max_path_deviation_px=deviation,
    )
    return _Measured(report, its, error, desired, periods, trans, rot)


def measure_run(run: FigureRun, scene: Scene | None = None) -> RunReport:
    """The numbers ``vplan figures`` reports for one run, without drawing anything."""
    return _measure(run, scene).report


def paper_figures(runs: Sequence[FigureRun]) -> dict[str, tuple[int, int]]:
    """Which paper figure each run gives: ``{file name: (figure number, run index)}``.

    Figs. 3–8 by the point counts of :data:`PAPER_POINTS` (the first run with that count is
    ``figN``, a later one ``figN_<name>``); Figs. 2, 9–12 from the runs with the most
    intermediate points (at least one), named likewise. Runs without a trajectory give none.
    """
    chosen: dict[str, tuple[int, int]] = {}
    for number, points in PAPER_POINTS.items():
        matching = [r for r, run in enumerate(runs) if run.points == points]
        for k, r in enumerate(matching):
            chosen[f"fig{number}" if k == 0 else f"fig{number}_{runs[r].name}"] = (number, r)
    counts = [run.points for run in runs if run.points is not None and run.points > 0]
    if counts:
        longest = [r for r, run in enumerate(runs) if run.points == max(counts)]
        for number in PAPER_LONGEST:
            for k, r in enumerate(longest):
                chosen[f"fig{number}" if k == 0 else f"fig{number}_{runs[r].name}"] = (number, r)
    return dict(sorted(chosen.items(), key=lambda kv: (kv[1][0], kv[0])))


def figure_names(
    trajectory_names: Sequence[str],
    runs: Sequence[FigureRun],
    scene: Scene | None,
    paper: bool = False,
) -> list[str]:
    """The names (without extension) of the figures :func:`draw_figures` writes."""
    names = [f"{name}_planned" for name in trajectory_names]
    kinds = [k for k in RUN_FIGURES if scene is not None or k != "pose_error"]
    names += [f"{run.name}_{kind}" for run in runs for kind in kinds]
    names += list(COMPARISON_FIGURES) if len(runs) > 1 else []
    if paper:
        chosen = paper_figures(runs).items()
        names += [n for n, (num, _) in chosen if scene is not None or num != 11]
    return names


def draw_figures(
    out: Path,
    trajectories: Sequence[tuple[str, Trajectory]],
    runs: Sequence[FigureRun],
    scene: Scene | None = None,
    *,
    fmt: str = "png",
    dpi: int = 150,
    paper: bool = False,
    advance: Callable[[], None] | None = None,
    outputs: Outputs | None = None,
) -> FiguresResult:
    """Draw every figure into ``out``: all of them appear, or none does.

    Args:
        out: the output directory (created when missing).
        trajectories: ``(name, trajectory)`` pairs, each drawn as ``<name>_planned`` (Fig. 2).
        runs: the servo runs (Figs. 3–12 per run, comparisons for two runs or more).
        scene: desired pose (Fig. 11), joint limits, f_d without a trajectory.
        fmt: ``png``, ``pdf`` or ``svg``.
        dpi: resolution of raster output.
        paper: also write the paper's figures by number (``fig2`` … ``fig12``).
        advance: called once per figure drawn (progress).
        outputs: the command's output transaction to stage the figures in (the caller
            commits); without it they are committed together when drawn.

    Returns:
        The files written, one report per run and the runs behind the paper's figures.

    Raises:
        InputError: a run whose trajectory, scene or robot does not match it.
        UsageError: two inputs would write the same figure.
    """
    from vplan_cli.errors import UsageError
    from vplan_cli.plots import figures as fg

    names = figure_names([name for name, _ in trajectories], runs, scene, paper)
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        msg = f"two inputs would write the same figure {duplicates[0]}; rename one"
        raise UsageError(msg)
    measured = [_measure(run, scene) for run in runs]
    limits = [joint_limits(run.log, scene) for run in runs]
    tick = advance or (lambda: None)
    assigned: dict[int, str] = {}

    with fg.FigureSet(out, fmt, dpi, outputs) as figs:

        def add(name: str, fig: Figure) -> None:
            figs.add(name, fig)
            tick()

        for name, traj in trajectories:
            add(f"{name}_planned", fg.planned_image_trajectory_figure(traj.uv, _ids(traj), name))
        for run, m, lim in zip(runs, measured, limits, strict=True):
            for kind, fig in _run_figures(run, m, lim, scene).items():
                add(f"{run.name}_{kind}", fig)
        if len(runs) > 1:
            labels = [run.label for run in runs]
            joint_names = runs[0].log.joint_names
            if all(len(run.log.joint_names) == len(joint_names) for run in runs):
                lows = np.array([m.report.joint_min for m in measured])
                highs = np.array([m.report.joint_max for m in measured])
                add(
                    "comparison_joint_ranges",
                    fg.joint_range_comparison_figure(labels, lows, highs, joint_names, limits[0]),
                )
            curves = [(m.iterations, m.error) for m in measured]
            add("comparison_error", fg.error_comparison_figure(labels, curves))
        if paper:
            for name, (number, r) in paper_figures(runs).items():
                if number == 11 and scene is None:
                    continue
                add(name, _paper_figure(number, runs[r], measured[r], limits[r], scene))
                assigned.setdefault(number, runs[r].name)
    return FiguresResult(list(figs.paths), [m.report for m in measured], assigned)


def _ids(traj: Trajectory) -> list[int]:
    return [int(i) for i in traj.ids]


def _run_figures(
    run: FigureRun, m: _Measured, limits: np.ndarray, scene: Scene | None
) -> dict[str, Figure]:
    """The figures of one run named by content (see :data:`RUN_FIGURES`)."""
    from vplan_cli.plots import figures as fg

    log = run.log
    fstamps = log.features.stamps
    logged = (rm.iterations_of(log.error_norm.stamps, fstamps), log.error_norm.values[:, 0])
    out: dict[str, Figure] = {
        "error": fg.feature_error_figure(
            m.iterations,
            m.error,
            logged,
            f"{run.label}: image feature error",
            f"||f - f_d||, f_d =\n{m.report.desired_source}",
        ),
        "joints": fg.joint_trajectory_figure(
            rm.iterations_of(log.joints.stamps, fstamps),
            log.joints.values,
            log.joint_names,
            limits,
            f"{run.label}: joint trajectories",
        ),
        "image": fg.followed_image_trajectory_figure(
            log.feature_points(),
            feature_ids(run, scene),
            None if run.trajectory is None else run.trajectory.uv,
            run.label,
        ),
        "reference_error": fg.reference_error_figure(
            m.report.period_end_errors,
            f"{run.label}: error at the end of each regulation period",
            m.report.period_steps,
        ),
    }
    p_its = rm.iterations_of(log.ee_pose.stamps, fstamps)
    if m.translation is not None and m.rotation is not None:
        out["pose_error"] = fg.pose_error_figure(
            p_its, m.translation, m.rotation, f"{run.label}: end-effector pose error"
        )
    desired = scene.desired_pose.matrix()[:3, 3] if scene is not None else None
    out["path3d"] = fg.end_effector_path_figure(log.positions(), desired, run.label)
    return out


def _paper_figure(
    number: int, run: FigureRun, m: _Measured, limits: np.ndarray, scene: Scene | None
) -> Figure:
    """The paper's Fig. ``number`` drawn from ``run``."""
    from vplan_cli.plots import figures as fg

    log = run.log
    caption = f"{PAPER_CAPTIONS[number]}\n(ours: {run.label})"
    fstamps = log.features.stamps
    if number == 2:
        assert run.trajectory is not None
        return fg.planned_image_trajectory_figure(run.trajectory.uv, _ids(run.trajectory), caption)
    if number in PAPER_POINTS:
        return fg.servo_results_figure(
            m.iterations,
            log.features.values - m.desired[None, :],
            feature_ids(run, scene),
            rm.iterations_of(log.joints.stamps, fstamps),
            log.joints.values,
            log.joint_names,
            limits,
            caption,
        )
    if number == 9:
        uv = None if run.trajectory is None else run.trajectory.uv
        return fg.followed_image_trajectory_figure(
            log.feature_points(), feature_ids(run, scene), uv, caption
        )
    if number == 10:
        bound = (f"the paper's bound, {PAPER_PERIOD_BOUND_PX} px", PAPER_PERIOD_BOUND_PX)
        return fg.reference_error_figure(
            m.report.period_end_errors, caption, m.report.period_steps, bounds=[bound]
        )
    if number == 11:
        assert m.translation is not None
        assert m.rotation is not None
        p_its = rm.iterations_of(log.ee_pose.stamps, fstamps)
        return fg.pose_error_figure(p_its, m.translation, m.rotation, caption)
    desired = scene.desired_pose.matrix()[:3, 3] if scene is not None else None
    return fg.end_effector_path_figure(log.positions(), desired, caption)  # Fig. 12
