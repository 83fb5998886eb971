"""The stages of vplan as Python functions: file models in, file models out.

One function per stage, as the ``vplan`` commands run them, without typer and without
printing (warnings go to a ``warn`` callback, by default a ``VplanWarning``)::

    simulate(scene, noise, seed)              -> Simulation(features, rendered)
    capture(bag, topic, frames, camera_info)  -> CapturedFrames(capture, files, read)
    extract(capture, images, refinement)      -> Extraction(features, dropped, missing)
    capture_still(bag, topic, roles, out)     -> StillCapture(target, segments, info)
    reconstruct(features, center, refine)     -> Params
    plan(params, points)                      -> Trajectory
    plan_in_view(params, points, size, margin) -> KeptInView(trajectory, record)
    servo(trajectory, scene, settings, estimate) -> ServoResult(run, summary)
    figures(out, trajectories, runs, scene, paper=...) -> FiguresResult(paths, runs, paper)

Reading and writing the files is the I/O layer's (``vplan_cli.io``: ``read_model``,
``write_model``, ``read_trajectory``, ...). Errors are the hierarchy of ``vplan_cli.errors``.
Heavy modules (roboticstoolbox, OpenCV, rosbags) are imported only by the stages that need them.
"""

from __future__ import annotations

from vplan_cli.pipeline.capturing import CapturedFrames, capture, capture_still
from vplan_cli.pipeline.extraction import (
    Extraction,
    RoleCentres,
    extract,
    load_frames,
    load_images,
    measure_roles,
    tag_centres,
)
from vplan_cli.pipeline.planning import KeptInView, plan, plan_in_view
from vplan_cli.pipeline.reconstruction import reconstruct
from vplan_cli.pipeline.servoing import (
    EstimateErrors,
    ServoResult,
    ServoSetup,
    controller_estimate,
    servo,
    servo_setup,
    summarise,
)
from vplan_cli.pipeline.simulation import (
    RenderedLearning,
    Simulation,
    learning_poses_of,
    recording_frames,
    recording_length,
    render_learning,
    simulate,
)
from vplan_cli.plots.drawing import FigureRun, FiguresResult, RunReport
from vplan_cli.plots.drawing import draw_figures as figures

__all__ = [
    "CapturedFrames",
    "EstimateErrors",
    "Extraction",
    "FigureRun",
    "FiguresResult",
    "KeptInView",
    "RenderedLearning",
    "RoleCentres",
    "RunReport",
    "ServoResult",
    "ServoSetup",
    "Simulation",
    "capture",
    "capture_still",
    "controller_estimate",
    "extract",
    "figures",
    "learning_poses_of",
    "load_frames",
    "load_images",
    "measure_roles",
    "plan",
    "plan_in_view",
    "reconstruct",
    "recording_frames",
    "recording_length",
    "render_learning",
    "servo",
    "servo_setup",
    "simulate",
    "summarise",
    "tag_centres",
]
