"""The ``vplan figures`` command: the paper's section 4 figures from run logs and trajectories.

Parses, reads the files, makes one call (:func:`vplan_cli.plots.drawing.draw_figures`) and
reports.
"""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from vplan_cli import interrupts
from vplan_cli.errors import InputError, UsageError, about

DPI_RANGE = (10, 1200)
"""--dpi: beyond 1200 a figure is hundreds of megapixels (100000 crashed matplotlib)."""

PAIRING_TOLERANCE_PX = 5.0
"""A run starts at its trajectory's step 0 (vplan servo checks it with --start-tolerance)."""


class FigureFormat(StrEnum):
    """``--format`` values."""

    png = "png"
    pdf = "pdf"
    svg = "svg"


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
            metavar="TRAJ.csv",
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
            metavar="TEXT",
            help="Legend label of each run, in order (default: its name).",
            show_default=False,
        ),
    ] = None,
    fmt: Annotated[FigureFormat, typer.Option("--format", help="Image format.")] = FigureFormat.png,
    dpi: Annotated[
        int, typer.Option("--dpi", help="Resolution of raster output, dots per inch.")
    ] = 150,
    paper: Annotated[
        bool,
        typer.Option(
            "--paper-figures",
            help="Also write figN.EXT, the paper's Fig. N (2-12), picking runs by the "
            "intermediate points of their trajectories.",
        ),
    ] = False,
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
      fig2.EXT ... fig12.EXT   the paper's figures by number (--paper-figures)

    Give --trajectory once (used for every run) or once per run (paired in
    order); with no run, only TRAJ_planned is drawn. f_d in RUN_error is the
    trajectory's last step, else the scene's desired image, else the run's
    last reference. Joint limits: the scene's robot, else (-pi, pi). With
    --paper-figures, Fig. 3 is the run with 0 intermediate points, Figs. 4-8
    those with 30, 40, 50, 60, 80; Figs. 2 and 9-12 show the run with the
    most points; another run with the same count gets figN_RUN. All figures
    appear together, or none does.
    """  # noqa: D301  click reads the backspace character "\b" as "do not rewrap"
    run_paths = list(runs or [])
    traj_paths = list(trajectory or [])
    labels = list(label or [])
    _check_usage(run_paths, traj_paths, labels, dpi)

    import numpy as np

    from vplan_cli.io.files import read_model
    from vplan_cli.io.runlog_reader import read_run_log
    from vplan_cli.io.scene import Scene
    from vplan_cli.io.trajectory import read_trajectory
    from vplan_cli.plots import drawing

    if out.exists() and not out.is_dir():
        msg = "exists and is not a directory"
        raise InputError(msg, out)
    trajs = {path: read_trajectory(path) for path in dict.fromkeys(traj_paths)}
    scn = read_model(scene, Scene) if scene is not None else None
    paired = traj_paths * len(run_paths) if len(traj_paths) == 1 else traj_paths
    loaded = []
    for r, path in enumerate(run_paths):
        log = read_run_log(path)
        traj_path = paired[r] if paired else None
        traj = trajs[traj_path] if traj_path is not None else None
        if traj is not None and traj.uv.shape[1] != log.feature_count:
            msg = f"has {traj.uv.shape[1]} features, the run {path} has {log.feature_count}"
            raise InputError(msg, traj_path)
        if traj is not None and traj_path is not None and len(log.features.values):
            start = log.features.values[0].reshape(-1, 2)
            offset = float(np.linalg.norm(traj.uv[0] - start, axis=1).max())
            if offset > PAIRING_TOLERANCE_PX:
                msg = (
                    f"is not a trajectory of the run {path}: its step 0 is {offset:.3g} px from "
                    f"the run's first image (tolerance {PAIRING_TOLERANCE_PX:g} px, as servo's "
                    "--start-tolerance); give each run its own --trajectory"
                )
                raise InputError(msg, traj_path)
        if scn is not None and scene is not None:
            if len(scn.features) != log.feature_count:
                msg = f"has {len(scn.features)} features, the run {path} has {log.feature_count}"
                raise InputError(msg, scene)
            with about(scene):
                drawing.joint_limits(log, scn)
        name = _stem(path)
        loaded.append(drawing.FigureRun(name, labels[r] if labels else name, log, traj))

    planned = [(_stem(path), traj) for path, traj in trajs.items()]
    names = drawing.figure_names([n for n, _ in planned], loaded, scn, paper)
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        msg_0 = f"two inputs would write the same figure {duplicates[0]}; rename one"
        raise UsageError(msg_0, "RUNBAG")

    from rich.console import Console
    from rich.progress import Progress

    from vplan_cli.io.files import Outputs

    inputs = [*run_paths, *traj_paths, scene]
    with Outputs(inputs) as probe:  # every destination checked before anything is drawn
        for name in names:
            probe.file(out / f"{name}.{fmt.value}", "--out")
        probe.check()
    console = Console(stderr=True)
    with (
        Outputs(inputs) as outs,
        Progress(console=console, transient=True, disable=not console.is_terminal) as progress,
    ):
        task = progress.add_task("drawing figures", total=len(names))
        result = drawing.draw_figures(
            out,
            planned,
            loaded,
            scn,
            fmt=fmt.value,
            dpi=dpi,
            paper=paper,
            advance=lambda: progress.advance(task),
            outputs=outs,
        )
        outs.commit()
        interrupts.finished()  # only the report is left
    for report in result.runs:
        typer.echo(report.line())
    for number, name in sorted(result.paper.items()):
        typer.echo(f"Fig. {number}: from {name}")
    if paper and not result.paper:
        typer.echo("no paper figure: --paper-figures needs runs with their --trajectory")
    written = ", ".join(p.name for p in result.paths)
    count = len(result.paths)
    typer.echo(f"wrote {count} figure{'' if count == 1 else 's'} to {out}: {written}")


def _check_usage(runs: list[Path], trajs: list[Path], labels: list[str], dpi: int) -> None:
    if not runs and not trajs:
        msg = "give at least one run log or --trajectory"
        raise UsageError(msg, "RUNBAG")
    if not DPI_RANGE[0] <= dpi <= DPI_RANGE[1]:
        msg = f"must be in [{DPI_RANGE[0]}, {DPI_RANGE[1]}], got {dpi}"
        raise UsageError(msg, "--dpi")
    if labels and len(labels) != len(runs):
        msg = f"given {len(labels)} times for {len(runs)} run(s); give it once per run"
        raise UsageError(msg, "--label")
    if runs and len(trajs) not in (0, 1, len(runs)):
        msg = f"given {len(trajs)} times for {len(runs)} runs; give it once, or once per run"
        raise UsageError(msg, "--trajectory")


def _stem(path: Path) -> str:
    known = (".bag", ".mcap", ".db3", ".csv")
    return path.name[: -len(path.suffix)] if path.suffix in known else path.name
