r"""The reproduction report of the paper's section 4: every number measured from the runs.

``make figures`` runs the paper scene (plan and servo for every point count, the direct run
with the plain and the damped pseudo-inverse, a plan about the paper's κ = 0 centre), draws
the figures and then calls this module, which fills the template ``docs/REPRODUCTION.md.in``
(``${name}`` placeholders, :class:`string.Template`) with what the run files hold::

    python -m vplan_cli.reproduction --runs out/paper-runs --scene data/scenes/paper.json \
        --points "0 30 40 50 60 80" --figures out/figures --out REPRODUCTION.md

Files read in ``--runs`` (as the Makefile names them): ``params.json``,
``params_kappa0.json``, and for every run ``R`` in ``N`` (a point count), ``0_pinv`` and
``kappa0``: ``run_R.mcap``, ``summary_R.json``, ``trajectory_R.csv`` (``trajectory_0.csv``
for ``0_pinv``). A run that is missing is reported as not run; a placeholder the template
names but this module does not fill is an error, so the report cannot silently go stale.
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import string
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vplan_cli.errors import InputError, VplanError
from vplan_cli.io.files import atomic_path, read_model
from vplan_cli.io.params import Params
from vplan_cli.io.scene import Scene
from vplan_cli.io.summary import Summary
from vplan_cli.plots.drawing import (
    PAPER_LONGEST,
    PAPER_PERIOD_BOUND_PX,
    PAPER_POINTS,
    FigureRun,
    RunReport,
    measure_run,
)

DIRECT_PINV = "0_pinv"
#: Largest deviation of the followed from the planned features called "almost the same", px.
ALMOST_SAME_PX = 1.0
KAPPA0 = "kappa0"
THRESHOLD = "threshold01"


@dataclass(frozen=True)
class Run:
    """One run's summary (``vplan servo --summary``) and what the figures measure on it."""

    key: str
    label: str
    summary: Summary
    report: RunReport
    path_length_m: float
    straight_m: float


def load_run(
    runs: Path, key: str, label: str, scene: Scene, trajectory: str | None = None
) -> Run | None:
    """The run ``key`` of the directory ``runs``, or None when it was not run.

    Its trajectory is ``trajectory_<trajectory or key>.csv``.
    """
    from vplan_cli.io.runlog_reader import read_run_log
    from vplan_cli.io.trajectory import read_trajectory

    bag, summary = runs / f"run_{key}.mcap", runs / f"summary_{key}.json"
    traj = runs / f"trajectory_{trajectory or key}.csv"
    if not (bag.exists() and summary.exists() and traj.exists()):
        return None
    figure_run = FigureRun(f"run_{key}", label, read_run_log(bag), read_trajectory(traj))
    p = figure_run.log.positions()
    length = float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))
    return Run(
        key,
        label,
        read_model(summary, Summary),
        measure_run(figure_run, scene),
        length,
        float(np.linalg.norm(p[-1] - p[0])),
    )


def _g(x: float | None, digits: int = 3) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{x:.{digits}g}"


def _range(report: RunReport) -> str:
    return f"[{np.nanmin(report.joint_min):.2f}, {np.nanmax(report.joint_max):.2f}]"


def _stop(run: Run) -> str:
    s = run.summary
    return "converged" if s.converged else f"not converged ({s.stop_reason})"


def _largest_period_error(run: Run, last: bool = False) -> float:
    errors = run.report.period_end_errors
    if last:
        return float(errors[-1]) if len(errors) else math.nan
    return float(np.max(errors[:-1])) if len(errors) > 1 else math.nan


def _outcome(run: Run | None, what: str) -> str:
    """One sentence: how a run ended, its errors and its joint range."""
    if run is None:
        return f"{what}: not run."
    s, r = run.summary, run.report
    pi = "inside" if s.joints_within_pi else "outside"
    return (
        f"{what}: {_stop(run)} after {s.iterations} iterations, final ‖f − f_d‖ = "
        f"{_g(s.final_feature_error_px)} px, end-effector {_g(s.final_position_error_m * 1e3)} mm"
        f" and {_g(s.final_rotation_error_rad * 1e3)} mrad from the desired pose; joints in "
        f"{_range(r)} rad, {pi} (−π, π)."
    )


def _threshold_sentence(run: Run | None) -> str:
    """Fig. 10 again with the paper's 0.1 px as the switching threshold."""
    if run is None:
        return f"The run with `--threshold {PAPER_PERIOD_BOUND_PX:g}` was not run."
    inter = run.report.period_end_errors[:-1]
    return (
        f"With `--threshold {PAPER_PERIOD_BOUND_PX:g}` ({run.label}): {_stop(run)} after "
        f"{run.summary.iterations} iterations; {int(np.sum(inter < PAPER_PERIOD_BOUND_PX))} of "
        f"{len(inter)} intermediate periods end below {PAPER_PERIOD_BOUND_PX:g} px (largest "
        f"{_g(_largest_period_error(run))} px); joints in {_range(run.report)} rad "
        f"(`fig10_run_threshold01.png`)."
    )


def _span(path: Path) -> str:
    from vplan_cli.io.trajectory import read_trajectory

    uv = read_trajectory(path).uv
    return (
        f"u [{uv[..., 0].min():.0f}, {uv[..., 0].max():.0f}], "
        f"v [{uv[..., 1].min():.0f}, {uv[..., 1].max():.0f}] px"
    )


def _spans(runs_dir: Path, points: Sequence[int], kappa0: Run | None) -> str:
    """The image span of the κ = 0 plan against the centroid plan of the same points."""
    if kappa0 is None or kappa0.report.points is None:
        return ""
    centroid = runs_dir / f"trajectory_{kappa0.report.points}.csv"
    if kappa0.report.points not in points or not centroid.exists():
        return ""
    return (
        f"The κ = 0 plan spans {_span(runs_dir / 'trajectory_kappa0.csv')}, the centroid plan "
        f"{_span(centroid)}."
    )


def runs_table(runs: Sequence[Run]) -> str:
    """The table of every run: controller, outcome, errors, joint range, periods."""
    head = (
        "| run | inverse | centre | outcome | iterations | final ‖f − f_d‖ (px) | position "
        "(mm) | rotation (mrad) | joints (rad) | in (−π, π) | periods | largest end error, "
        "intermediate / last (px) | largest deviation from the plan (px) | threshold (px) |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    )
    rows = [head]
    for run in runs:
        s, r = run.summary, run.report
        rows.append(
            f"| {run.label} | {s.controller.inverse} | {_centre_of(run)} | {_stop(run)} | "
            f"{s.iterations} | {_g(s.final_feature_error_px)} | "
            f"{_g(s.final_position_error_m * 1e3)} | {_g(s.final_rotation_error_rad * 1e3)} | "
            f"{_range(r)} | {'yes' if s.joints_within_pi else 'no'} | "
            f"{len(r.period_end_errors)} | {_g(_largest_period_error(run))} / "
            f"{_g(_largest_period_error(run, last=True))} | {_g(r.max_path_deviation_px)} | "
            f"{s.controller.threshold_px:g} |"
        )
    return "\n".join(rows)


def _centre_of(run: Run) -> str:
    return "κ = 0 (paper)" if run.key == KAPPA0 else "centroid"


def joints_table(runs: Sequence[Run]) -> str:
    """Per-joint ranges of every run (rad)."""
    J = len(runs[0].report.joint_min) if runs else 0
    head = "| run | " + " | ".join(f"q{j + 1}" for j in range(J)) + " |"
    rows = [head, "|---|" + "---|" * J]
    for run in runs:
        r = run.report
        cells = [f"[{lo:.2f}, {hi:.2f}]" for lo, hi in zip(r.joint_min, r.joint_max, strict=True)]
        rows.append(f"| {run.label} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def period_errors(runs: Sequence[Run]) -> str:
    """The regulation error at the end of every reference of every run (px)."""
    blocks = []
    for run in runs:
        r = run.report
        steps = (
            r.period_steps if r.period_steps is not None else np.arange(len(r.period_end_errors))
        )
        cells = ", ".join(
            f"{int(k)}: {e:.3g}" for k, e in zip(steps, r.period_end_errors, strict=True)
        )
        blocks.append(
            f"- **{run.label}** ({len(r.period_end_errors)} regulated; reference step: "
            f"error) {cells}"
        )
    return "\n".join(blocks)


def joint_trend(planned: Sequence[Run]) -> str:
    """How the joint ranges of the planned runs change with the number of points."""
    if not planned:
        return "No planned run (FIGURE_POINTS has no count above 0)."
    spans = [float(np.nanmax(r.report.joint_max) - np.nanmin(r.report.joint_min)) for r in planned]
    parts = ", ".join(
        f"{r.report.points} points {_range(r.report)} (span {s:.3f})"
        for r, s in zip(planned, spans, strict=True)
    )
    spread = max(spans) - min(spans)
    if spread < 1e-2:
        verdict = (
            f"*Differs*: the ranges agree to {spread:.2g} rad; with our controller more points "
            "do not lower them, already the fewest points give the smallest range"
        )
    elif all(b <= a + 1e-9 for a, b in itertools.pairwise(spans)):
        verdict = "*Reproduced*: the spans shrink (or stay) as the number of points grows"
    else:
        verdict = "*Differs*: the spans do not shrink monotonically with the number of points"
    return f"{verdict}. {parts}."


def verdicts(
    direct: Run | None,
    pinv: Run | None,
    planned: Sequence[Run],
    longest: Run | None,
    threshold: Run | None = None,
) -> dict[str, str]:
    """Whether each testable claim of §4 holds on our runs, decided from the numbers."""
    out: dict[str, str] = {}
    runs = [r for r in (direct, pinv) if r is not None]
    stuck = [r for r in runs if not r.summary.converged]
    outside = [r for r in runs if not r.summary.joints_within_pi]
    if not runs:
        out["claim1_verdict"] = "*Not run.*"
    elif stuck and outside:
        names = ", ".join(r.label for r in stuck)
        out["claim1_verdict"] = f"*Reproduced* (runs that did not converge: {names})."
    elif outside:
        out["claim1_verdict"] = (
            "*Partly reproduced*: the joints leave (−π, π), but no direct run ends in a local "
            "minimum: each reaches the desired image."
        )
    else:
        out["claim1_verdict"] = "*Not reproduced*: the direct runs stay inside (−π, π)."
    converged = all(r.summary.converged for r in planned)
    out["claim2_verdict"] = (
        "*Not run.*"
        if not planned
        else ("*Reproduced*: every planned run converges." if converged else "*Not reproduced*.")
    )
    inside = all(r.summary.joints_within_pi for r in planned)
    out["claim3_inside"] = (
        "with ours the joints stay inside (−π, π) for every planned run"
        if inside
        else "with ours some planned runs leave (−π, π) (table above)"
    )
    if longest is None:
        out["claim5_verdict"] = out["claim4_verdict"] = out["claim6_verdict"] = "*Not run.*"
    else:
        dev = longest.report.max_path_deviation_px
        close = dev is not None and dev < ALMOST_SAME_PX
        out["claim4_verdict"] = (
            f"*Reproduced* (closer than {ALMOST_SAME_PX:g} px)."
            if close
            else f"*Not reproduced* (farther than {ALMOST_SAME_PX:g} px)."
        )
        reached = longest.summary.converged and longest.summary.final_position_error_m < 1e-3
        out["claim6_verdict"] = (
            "*Reproduced* (within 1 mm)." if reached else "*Not reproduced* (not within 1 mm)."
        )

        def below(run: Run) -> bool:
            inter = run.report.period_end_errors[:-1]
            return bool(len(inter)) and bool(np.all(inter < PAPER_PERIOD_BOUND_PX))

        bound = f"{PAPER_PERIOD_BOUND_PX:g} px"
        if below(longest):
            out["claim5_verdict"] = "*Reproduced.*"
        elif threshold is not None and threshold.summary.converged and below(threshold):
            out["claim5_verdict"] = (
                f"*Reproduced with `--threshold {PAPER_PERIOD_BOUND_PX:g}`*; with our default "
                f"threshold the end errors are below that threshold, not below {bound}."
            )
        else:
            out["claim5_verdict"] = f"*Not reproduced at the paper's {bound}.*"
    return out


@dataclass(frozen=True)
class JacobianCheck:
    """Relative errors of three image Jacobians against finite differences (eq. 44)."""

    ours: float
    typo: float
    unshifted: float
    singular_values: np.ndarray


def jacobian_check(scene: Scene, q: np.ndarray, h: float = 1e-6) -> JacobianCheck:
    """``||J - J_fd|| / ||J_fd||`` at ``q`` for three Jacobians.

    Our Jacobian, the paper's ``J_img,v`` as printed (k1 in the v rows), and ``jacob0`` used
    without referring it to the base origin.
    """
    from vplan_cli.core.geometry import invert, project, skew
    from vplan_cli.core.jacobian import image_jacobian, spatial_jacobian, twist_transform
    from vplan_cli.core.kinematics import manipulator
    from vplan_cli.core.simulation import features_in_camera

    if scene.robot is None:
        msg = "has no robot: the Jacobian check needs one"
        raise InputError(msg)
    robot = manipulator(scene.robot.model, scene.robot.remove_pedestal)
    K = np.asarray(scene.camera.K, dtype=float)
    bTc = scene.camera.pose.matrix()
    model = scene.model_points()

    def pixels(qq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return project(K, features_in_camera(bTc, robot.fkine(qq), model))

    uv, z = pixels(q)
    fd = np.empty((2 * len(uv), len(q)))
    for j in range(len(q)):
        dq = np.zeros(len(q))
        dq[j] = h
        fd[:, j] = (pixels(q + dq)[0] - pixels(q - dq)[0]).reshape(-1) / (2 * h)
    J0, bTe = robot.jacob0(q), robot.fkine(q)
    chain = twist_transform(invert(bTc))
    ours = image_jacobian(K, uv, z) @ chain @ spatial_jacobian(J0, bTe[:3, 3])
    typo_img = image_jacobian(K, uv, z)
    rows = K[0] - uv[:, 1:] * K[2]  # the printed J_img,v: k1 where k2 belongs
    m = np.c_[uv, np.ones(len(uv))] @ np.linalg.inv(K).T
    typo_img[1::2, :3] = rows / z[:, None]
    typo_img[1::2, 3:] = -np.einsum("ri,rij->rj", rows, skew(m))
    typo = typo_img @ chain @ spatial_jacobian(J0, bTe[:3, 3])
    unshifted = image_jacobian(K, uv, z) @ chain @ J0

    def rel(J: np.ndarray) -> float:
        return float(np.linalg.norm(J - fd) / np.linalg.norm(fd))

    return JacobianCheck(rel(ours), rel(typo), rel(unshifted), np.linalg.svd(fd, compute_uv=False))


def _learning(scene: Scene) -> dict[str, str]:
    L = scene.learning
    t = np.asarray(L.translation, dtype=float)

    def vec(x: Sequence[float]) -> str:
        return "(" + ", ".join(f"{c:g}" for c in x) + ")"

    r1, r2 = L.rotation, L.rotation2
    return {
        "learning_translation": f"{vec(list(t))} m ({np.linalg.norm(t) * 100:.1f} cm)",
        "learning_rotation": f"{r1.angle_deg:g}° about {vec(r1.axis)}",
        "learning_rotation2": "none" if r2 is None else f"{r2.angle_deg:g}° about {vec(r2.axis)}",
    }


def _figure_links(figures: Path, out: Path) -> dict[str, str]:
    links = {}
    for number in range(2, 13):
        path = figures / f"fig{number}.png"
        rel = os.path.relpath(path, out.parent)
        links[f"fig{number}_file"] = f"[`{rel}`]({rel})" if path.exists() else "not drawn"
    return links


def values(
    runs_dir: Path, scene_path: Path, points: Sequence[int], figures: Path, out: Path
) -> dict[str, str]:
    """Every placeholder of the template, measured from the run files."""
    scene = read_model(scene_path, Scene)
    params = read_model(runs_dir / "params.json", Params)
    loaded = [load_run(runs_dir, str(n), f"{n} points", scene) for n in points]
    main = [run for run in loaded if run is not None]
    by_points = {r.report.points: r for r in main}
    direct = by_points.get(0)
    pinv = load_run(runs_dir, DIRECT_PINV, "0 points, plain pinv", scene, "0")
    planned = [r for r in main if (r.report.points or 0) > 0]
    longest = max(planned, key=lambda r: r.report.points or 0) if planned else None
    k0_label = f"{longest.report.points if longest else '?'} points, κ = 0 centre"
    kappa0 = load_run(runs_dir, KAPPA0, k0_label, scene)
    last = str(points[-1]) if points else "0"
    t01_label = f"{last} points, threshold {PAPER_PERIOD_BOUND_PX:g} px"
    t01 = load_run(runs_dir, THRESHOLD, t01_label, scene, last)
    every = [*main, *(r for r in (pinv, t01, kappa0) if r is not None)]
    if not every:
        msg = "holds no run (run_N.mcap, summary_N.json, trajectory_N.csv)"
        raise InputError(msg, runs_dir)
    ctrl = every[0].summary.controller
    v: dict[str, str] = {
        "scene": str(scene_path),
        "points": " ".join(str(n) for n in points),
        "centre": params.center,
        "theta_deg": f"{params.rotation_angle_deg:.2f}",
        "inverse": ctrl.inverse,
        "damping": f"{ctrl.damping:g}",
        "gain": f"{ctrl.gain:g}",
        "step_s": f"{ctrl.step_s:g}",
        "threshold_px": f"{ctrl.threshold_px:g}",
        "final_threshold_px": f"{ctrl.final_threshold_px:g}",
        "max_iterations": str(ctrl.max_iterations),
        "paper_bound_px": f"{PAPER_PERIOD_BOUND_PX:g}",
        "runs_table": runs_table(every),
        "joints_table": joints_table(every),
        "period_errors": period_errors(every),
        "direct_damped": _outcome(direct, "Damped pseudo-inverse"),
        "direct_pinv": _outcome(pinv, "Plain pseudo-inverse (`--inverse pinv`)"),
        "kappa0": _outcome(kappa0, f"κ = 0 centre, {k0_label.split(',')[0]}"),
        "threshold_run": _threshold_sentence(t01),
        "kappa0_span": _spans(runs_dir, points, kappa0),
        "joint_trend": joint_trend(planned),
        "longest": "no planned run" if longest is None else f"{longest.report.points} points",
        **_learning(scene),
        **_figure_links(figures, out),
    }
    for number, n in PAPER_POINTS.items():
        if number == 3:
            continue
        v[f"fig{number}_measured"] = _outcome(by_points.get(n), f"{n} points")
    if longest is not None:
        r, s = longest.report, longest.summary
        inter = r.period_end_errors[:-1]
        v["fig9_measured"] = (
            f"{r.points} points: the followed features stay within "
            f"{_g(r.max_path_deviation_px)} px of the planned polylines over the whole run "
            f"(the largest distance of any feature at any iteration)."
        )
        v["fig10_measured"] = (
            f"{r.points} points: {len(r.period_end_errors)} regulation periods; at the end of "
            f"the intermediate ones the error is at most {_g(_largest_period_error(longest))} px "
            f"(mean {_g(float(np.mean(inter)) if len(inter) else math.nan)} px; "
            f"{int(np.sum(inter < PAPER_PERIOD_BOUND_PX))} of {len(inter)} below "
            f"{PAPER_PERIOD_BOUND_PX:g} px), at the end of the last one "
            f"{_g(_largest_period_error(longest, last=True))} px."
        )
        v["fig11_measured"] = (
            f"{r.points} points: final position error {_g(s.final_position_error_m * 1e3)} mm, "
            f"rotation error {_g(s.final_rotation_error_rad * 1e3)} mrad."
        )
        v["fig12_measured"] = (
            f"{r.points} points: the end-effector travels {longest.path_length_m:.3f} m for a "
            f"straight-line distance of {longest.straight_m:.3f} m (ratio "
            f"{longest.path_length_m / max(longest.straight_m, 1e-12):.3f}); "
            + v["fig11_measured"].split(": ", 1)[1]
        )
        q = np.asarray(scene.robot.q_initial if scene.robot else [], dtype=float)
    else:
        for number in (9, 10, 11, 12):
            v[f"fig{number}_measured"] = "not run (no planned run)."
        q = np.asarray(scene.robot.q_initial if scene.robot else [], dtype=float)
    v.update(verdicts(direct, pinv, planned, longest, t01))
    devs = [(r.report.points, r.report.max_path_deviation_px) for r in planned]
    v["dev_fewest"] = f"{_g(devs[0][1])} px ({devs[0][0]} points)" if devs else "–"
    v["dev_most"] = f"{_g(devs[-1][1])} px ({devs[-1][0]} points)" if devs else "–"
    check = jacobian_check(scene, q)
    v["jacobian_ours"] = f"{check.ours:.2g}"
    v["jacobian_typo"] = f"{check.typo * 100:.0f} %"
    v["jacobian_unshifted"] = f"{check.unshifted * 100:.0f} %"
    sv = check.singular_values
    v["jacobian_rank"] = (
        f"rank {int(np.sum(sv > 1e-6 * sv[0]))} of {len(sv)} (singular values "
        f"{sv[0]:.3g} … {sv[-1]:.2g} px/rad)"
    )
    offsets = [r.summary.desired_image_offset_px for r in main]
    v["desired_offset"] = f"{max(offsets):.1e} px" if offsets else "–"
    v["fig_longest"] = ", ".join(f"Fig. {n}" for n in PAPER_LONGEST)
    return v


def render(template: str, fields: dict[str, str]) -> str:
    """Fill ``${name}`` placeholders; an unknown placeholder is an error (nothing stale)."""
    try:
        return string.Template(template).substitute(fields)
    except KeyError as err:
        msg = f"names ${{{err.args[0]}}}, which the generator does not fill"
        raise InputError(msg) from None


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry: fill the template from the runs and write the report atomically."""
    parser = argparse.ArgumentParser(prog="python -m vplan_cli.reproduction", description=__doc__)
    parser.add_argument("--runs", type=Path, required=True, help="directory of the runs")
    parser.add_argument("--scene", type=Path, required=True, help="the scene file of the runs")
    parser.add_argument("--points", required=True, help='point counts run, e.g. "0 30 80"')
    parser.add_argument("--figures", type=Path, required=True, help="directory of the figures")
    parser.add_argument("--template", type=Path, default=Path("docs/REPRODUCTION.md.in"))
    parser.add_argument("--out", type=Path, required=True, help="the report to write")
    args = parser.parse_args(argv)
    try:
        points = [int(p) for p in args.points.split()]
    except ValueError:
        print(f"error: --points: not integers: {args.points!r}", file=sys.stderr)
        return 2
    try:
        try:
            template = args.template.read_text(encoding="utf-8")
        except OSError as err:
            msg = f"cannot read: {err.strerror}"
            raise InputError(msg, args.template) from None
        fields = values(args.runs, args.scene, points, args.figures, args.out)
        try:
            text = render(template, fields)
        except InputError as err:
            err.source = str(args.template)
            raise
        with atomic_path(args.out) as tmp:
            tmp.write_text(text, encoding="utf-8")
    except VplanError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    print(f"wrote {args.out} from {len(fields)} measured fields")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
