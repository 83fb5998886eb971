"""Figure builders for the paper's section 4 (Figs. 2–12), and an atomic figure writer.

Every builder takes arrays and returns a :class:`matplotlib.figure.Figure` (no pyplot, no
global state, the Agg canvas); :class:`FigureSet` saves figures so that all of them appear
at once or none does. Each data line carries a ``gid`` (``feature-3``, ``joint-1``, ...)
naming what it shows, so that a figure can be checked against its input.

This module imports matplotlib at its top: import it only where figures are drawn.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import matplotlib

matplotlib.use("Agg")

import numpy as np
from matplotlib.figure import Figure

from vplan_cli.errors import InputError, StageError
from vplan_cli.io.files import Outputs, atomic_path

FORMATS = ("png", "pdf", "svg")
SIZE = (7.6, 4.6)
AXES = ("x", "y", "z")


def save_atomically(fig: Figure, path: Path, fmt: str, dpi: int) -> None:
    """Write one figure through a temporary renamed at the end (outside a :class:`FigureSet`).

    Raises:
        StageError: the file cannot be written.
    """
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format=fmt, dpi=dpi)
    except OSError as err:
        msg = f"cannot write: {err.strerror}"
        raise StageError(msg, path) from None


def _figure(size: tuple[float, float] = SIZE) -> Figure:
    return Figure(figsize=size, layout="constrained")


def _colours(n: int) -> list[Any]:
    from matplotlib import colormaps

    cmap = colormaps["tab10" if n <= 10 else "tab20"]
    return [cmap(i % cmap.N) for i in range(n)]


def _outside_legend(ax: Any) -> None:
    """A legend to the right of the axes, clear of the data (and quick: no "best" search)."""
    ax.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)


def _joint_axis(ax: Any, values: np.ndarray, limits: np.ndarray) -> None:
    """Symmetric-log joint axis when joints spin far past their limits, linear otherwise.

    Linear within the largest limit, logarithmic beyond it, so that a run spinning to
    thousands of radians does not flatten the runs that stay within (-pi, pi).
    """
    finite = np.asarray(values, dtype=float)
    finite = finite[np.isfinite(finite)]
    bound = float(np.max(np.abs(limits)))
    if finite.size and bound > 0 and float(np.max(np.abs(finite))) > 10 * bound:
        ax.set_yscale("symlog", linthresh=bound, linscale=2.0)
        ax.set_ylabel(f"{ax.get_ylabel()}, log beyond ±{bound:.3g}")


def _log_axis(ax: Any, values: Sequence[np.ndarray]) -> None:
    """Log scale when every finite value is positive, linear otherwise."""
    finite = [v[np.isfinite(v)] for v in values]
    if all(len(v) == 0 or np.all(v > 0) for v in finite) and any(len(v) for v in finite):
        ax.set_yscale("log")


def planned_image_trajectory_figure(uv: np.ndarray, ids: Sequence[int], title: str) -> Figure:
    """Fig. 2: the planned image trajectory of every feature, start and end marked.

    Args:
        uv: (S, N, 2) planned pixels, step 0 the initial image, step S-1 the desired one.
        ids: the N feature ids.
        title: the figure title.
    """
    fig = _figure((7.4, 5.6))
    ax = fig.add_subplot()
    colours = _colours(len(ids))
    for i, fid in enumerate(ids):
        ax.plot(
            uv[:, i, 0],
            uv[:, i, 1],
            "-",
            marker=".",
            ms=3,
            lw=1,
            color=colours[i],
            label=f"id {fid}",
            gid=f"planned-{fid}",
        )
    ax.plot(
        uv[0, :, 0], uv[0, :, 1], "o", ms=7, mfc="none", color="k", label="initial", gid="initial"
    )
    ax.plot(
        uv[-1, :, 0], uv[-1, :, 1], "s", ms=7, mfc="none", color="k", label="desired", gid="desired"
    )
    _image_axes(ax)
    ax.set_title(f"{title}\nplanned image trajectories, {uv.shape[0] - 2} intermediate points")
    _outside_legend(ax)
    return fig


def _image_axes(ax: Any) -> None:
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.invert_yaxis()
    ax.grid(True, lw=0.3)


def feature_error_figure(
    iterations: np.ndarray,
    error_to_desired: np.ndarray | None,
    logged: tuple[np.ndarray, np.ndarray] | None,
    title: str,
    desired_label: str = "||f - f_d||\n(constant desired)",
) -> Figure:
    """Figs. 3a–8a: the image feature error against the iteration, log scale.

    Args:
        iterations: (M,) iteration numbers of ``error_to_desired``.
        error_to_desired: (M,) ``||f - f_d||`` to the constant desired features, or None.
        logged: ``(iterations, values)`` of ``/vplan/error_norm``, or None.
        title: the figure title.
        desired_label: legend of ``error_to_desired`` (names where ``f_d`` came from).
    """
    fig = _figure((8.4, 4.6))
    ax = fig.add_subplot()
    shown = []
    if error_to_desired is not None:
        ax.plot(
            iterations,
            error_to_desired,
            "-",
            lw=1.4,
            color="C0",
            label=desired_label,
            gid="error-desired",
        )
        shown.append(np.asarray(error_to_desired))
    if logged is not None:
        ax.plot(
            logged[0],
            logged[1],
            "--",
            lw=1,
            color="C1",
            label="/vplan/error_norm",
            gid="error-logged",
        )
        shown.append(np.asarray(logged[1]))
    _log_axis(ax, shown)
    ax.set_xlabel("iteration")
    ax.set_ylabel("image feature error (px)")
    ax.grid(True, lw=0.3)
    _outside_legend(ax)
    ax.set_title(title)
    return fig


def joint_trajectory_figure(
    iterations: np.ndarray, joints: np.ndarray, names: Sequence[str], limits: np.ndarray, title: str
) -> Figure:
    """Figs. 3b–8b: the joint trajectories against the iteration, the joint limits drawn.

    Args:
        iterations: (M,) iteration numbers.
        joints: (M, J) joint positions, rad.
        names: the J joint names.
        limits: (J, 2) lower and upper limits, rad.
        title: the figure title.
    """
    fig = _figure()
    ax = fig.add_subplot()
    _draw_joints(ax, iterations, joints, names, limits)
    ax.set_title(title)
    return fig


def _draw_joints(
    ax: Any, iterations: np.ndarray, joints: np.ndarray, names: Sequence[str], limits: np.ndarray
) -> None:
    colours = _colours(len(names))
    for j, name in enumerate(names):
        ax.plot(
            iterations,
            joints[:, j],
            "-",
            lw=1.2,
            color=colours[j],
            label=name,
            gid=f"joint-{j + 1}",
        )
    lims = np.asarray(limits, dtype=float)
    if np.allclose(lims, lims[:1]):
        ax.axhline(
            lims[0, 0], ls="--", color="k", lw=1, label=_limits_label(lims[0]), gid="limit-lower"
        )
        ax.axhline(lims[0, 1], ls="--", color="k", lw=1, gid="limit-upper")
    else:
        for j in range(len(lims)):
            ax.axhline(lims[j, 0], ls=":", color=colours[j], lw=0.8, gid=f"limit-lower-{j + 1}")
            ax.axhline(lims[j, 1], ls=":", color=colours[j], lw=0.8, gid=f"limit-upper-{j + 1}")
    ax.set_xlabel("iteration")
    ax.set_ylabel("joint angle (rad)")
    _joint_axis(ax, joints, lims)
    ax.grid(True, lw=0.3)
    _outside_legend(ax)


def servo_results_figure(
    iterations: np.ndarray,
    feature_errors: np.ndarray,
    ids: Sequence[int],
    joint_iterations: np.ndarray,
    joints: np.ndarray,
    names: Sequence[str],
    limits: np.ndarray,
    title: str,
) -> Figure:
    """Figs. 3–8 as the paper lays them out.

    (a) the error ``f - f_d`` per image coordinate to the constant desired features, (b) the
    joint trajectories, both against the iteration.

    Args:
        iterations: (M,) iteration numbers of ``feature_errors``.
        feature_errors: (M, 2N) ``f - f_d`` (u0, v0, u1, v1, ...), pixels.
        ids: the N feature ids.
        joint_iterations: (K,) iteration numbers of ``joints``.
        joints: (K, J) joint positions, rad.
        names: the J joint names.
        limits: (J, 2) lower and upper joint limits, rad.
        title: the figure title (the paper's caption).
    """
    fig = _figure((8.4, 7.6))
    top, bottom = fig.subplots(2, 1)
    colours = _colours(len(ids))
    err = np.asarray(feature_errors, dtype=float).reshape(len(iterations), -1, 2)
    for i, fid in enumerate(ids):
        for c, (axis, style) in enumerate((("u", "-"), ("v", "--"))):
            top.plot(
                iterations,
                err[:, i, c],
                style,
                lw=1.0,
                color=colours[i],
                label=f"id {fid}" if c == 0 else None,
                gid=f"error-{axis}-{fid}",
            )
    top.plot([], [], "-", color="grey", label="u (solid)")
    top.plot([], [], "--", color="grey", label="v (dashed)")
    top.axhline(0.0, color="k", lw=0.5)
    top.set_xlabel("iteration")
    top.set_ylabel("f - f_d (px)")
    top.grid(True, lw=0.3)
    _outside_legend(top)
    final = float(np.linalg.norm(err[-1])) if len(err) else math.nan
    top.set_title(
        "(a) Image feature error between the current and the constant desired image features"
        f"\n(final ||f - f_d|| = {final:.3g} px)",
        fontsize="medium",
    )
    _draw_joints(bottom, joint_iterations, joints, names, limits)
    q = np.asarray(joints, dtype=float)
    lo = float(np.nanmin(q)) if q.size else math.nan
    hi = float(np.nanmax(q)) if q.size else math.nan
    bottom.set_title(f"(b) Joint trajectories (range [{lo:.3g}, {hi:.3g}] rad)", fontsize="medium")
    fig.suptitle(title)
    return fig


def _limits_label(lim: np.ndarray) -> str:
    if np.allclose(lim, [-math.pi, math.pi]):
        return "limits (-π, π)"
    return f"limits ({lim[0]:.3g}, {lim[1]:.3g})"


def followed_image_trajectory_figure(
    followed: np.ndarray, ids: Sequence[int], planned: np.ndarray | None, title: str
) -> Figure:
    """Fig. 9: the image trajectories the servo followed, over the planned ones when given.

    Args:
        followed: (M, N, 2) current features per iteration, pixels.
        ids: the N feature ids.
        planned: (S, N, 2) planned trajectory, or None.
        title: the figure title.
    """
    fig = _figure((7.4, 5.6))
    ax = fig.add_subplot()
    colours = _colours(len(ids))
    for i, fid in enumerate(ids):
        if planned is not None:
            ax.plot(
                planned[:, i, 0],
                planned[:, i, 1],
                ":",
                marker=".",
                ms=4,
                lw=0.8,
                color=colours[i],
                alpha=0.7,
                gid=f"planned-{fid}",
            )
        ax.plot(
            followed[:, i, 0],
            followed[:, i, 1],
            "-",
            lw=1.2,
            color=colours[i],
            label=f"id {fid}",
            gid=f"followed-{fid}",
        )
    ax.plot(
        followed[0, :, 0],
        followed[0, :, 1],
        "o",
        ms=7,
        mfc="none",
        color="k",
        label="start",
        gid="start",
    )
    ax.plot(followed[-1, :, 0], followed[-1, :, 1], "x", ms=7, color="k", label="end", gid="end")
    if planned is not None:
        ax.plot([], [], ":", marker=".", color="grey", label="planned")
    _image_axes(ax)
    ax.set_title(
        f"{title}\nfollowed image trajectories"
        + (" (solid) over the planned ones (dotted)" if planned is not None else "")
    )
    _outside_legend(ax)
    return fig


def reference_error_figure(
    period_errors: np.ndarray,
    title: str,
    steps: np.ndarray | None = None,
    bounds: Sequence[tuple[str, float]] = (),
) -> Figure:
    """Fig. 10: the error to each reference at the end of its regulation period.

    Args:
        period_errors: (P,) ``||f - f_ref||`` at the end of each period, pixels.
        title: the figure title.
        steps: (P,) the trajectory step of each period's reference, when known; the
            periods are numbered 1..P otherwise.
        bounds: ``(label, px)`` levels drawn as horizontal dashed lines.
    """
    fig = _figure()
    ax = fig.add_subplot()
    x = np.arange(1, len(period_errors) + 1) if steps is None else np.asarray(steps)
    ax.plot(x, period_errors, "o-", ms=3, lw=0.8, color="C0", gid="period-error")
    for b, (label, level) in enumerate(bounds):
        ax.axhline(level, ls="--", lw=1, color=f"C{b + 1}", label=label, gid=f"bound-{b}")
    if bounds:
        _outside_legend(ax)
    _log_axis(ax, [np.asarray(period_errors)])
    ax.set_xlabel("regulation period" if steps is None else "reference: trajectory step")
    ax.set_ylabel("error at the end of the period (px)")
    ax.grid(True, lw=0.3)
    worst = float(np.nanmax(period_errors)) if len(period_errors) else math.nan
    ax.set_title(f"{title}\n{len(period_errors)} periods, largest end error {worst:.3g} px")
    return fig


def pose_error_figure(
    iterations: np.ndarray, translation: np.ndarray, rotation: np.ndarray, title: str
) -> Figure:
    """Fig. 11: translational and rotational end-effector errors against the desired pose.

    Args:
        iterations: (M,) iteration numbers.
        translation: (M, 3) ``p - p_1``, metres, base frame.
        rotation: (M, 3) rotation vector of ``R R_1^T``, rad, base frame.
        title: the figure title.
    """
    fig = _figure((7.0, 6.4))
    top, bottom = fig.subplots(2, 1, sharex=True)
    for a, name in enumerate(AXES):
        top.plot(
            iterations,
            translation[:, a],
            "-",
            lw=1.2,
            color=f"C{a}",
            label=f"e{name}",
            gid=f"translation-{name}",
        )
        bottom.plot(
            iterations,
            rotation[:, a],
            "-",
            lw=1.2,
            color=f"C{a}",
            label=f"θu {name}",
            gid=f"rotation-{name}",
        )
    top.set_ylabel("(a) translational error (m)")
    bottom.set_ylabel("(b) rotational error (rad)")
    bottom.set_xlabel("iteration")
    for ax in (top, bottom):
        ax.grid(True, lw=0.3)
        _outside_legend(ax)
        ax.axhline(0.0, color="k", lw=0.5)
    t_end = float(np.linalg.norm(translation[-1]))
    r_end = float(np.linalg.norm(rotation[-1]))
    top.set_title(f"{title}\nfinal position error {t_end:.3g} m, rotation error {r_end:.3g} rad")
    return fig


def end_effector_path_figure(
    positions: np.ndarray, desired: np.ndarray | None, title: str
) -> Figure:
    """Fig. 12: the position path of the end-effector in 3D (robot base frame).

    Args:
        positions: (M, 3) end-effector positions, metres.
        desired: (3,) desired position, or None.
        title: the figure title.
    """
    fig = _figure((6.4, 5.8))
    ax = fig.add_subplot(projection="3d")
    ax.plot(
        positions[:, 0],
        positions[:, 1],
        positions[:, 2],
        "-",
        lw=1.4,
        color="C0",
        label="path",
        gid="path",
    )
    ax.plot(
        positions[:1, 0],
        positions[:1, 1],
        positions[:1, 2],
        "o",
        color="C2",
        label="start",
        gid="start",
    )
    ax.plot(
        positions[-1:, 0],
        positions[-1:, 1],
        positions[-1:, 2],
        "x",
        ms=8,
        color="C3",
        label="end",
        gid="end",
    )
    if desired is not None:
        ax.plot(
            [desired[0]],
            [desired[1]],
            [desired[2]],
            "*",
            ms=10,
            mfc="none",
            color="k",
            label="desired",
            gid="desired",
        )
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(fontsize="small", loc="upper right")
    ax.set_title(f"{title}\nend-effector position path (base frame)")
    return fig


def joint_range_comparison_figure(
    labels: Sequence[str],
    lows: np.ndarray,
    highs: np.ndarray,
    names: Sequence[str],
    limits: np.ndarray,
) -> Figure:
    """The range of every joint over each run, side by side (the claim of Figs. 3–8).

    Args:
        labels: the R run labels.
        lows: (R, J) smallest joint values, rad.
        highs: (R, J) largest joint values, rad.
        names: the J joint names.
        limits: (J, 2) joint limits, rad.
    """
    fig = _figure((8.4, 4.8))
    ax = fig.add_subplot()
    R, J = np.asarray(lows).shape
    width = 0.8 / R
    colours = _colours(R)
    for r, label in enumerate(labels):
        x = np.arange(J) + (r - (R - 1) / 2) * width
        ax.bar(
            x,
            highs[r] - lows[r],
            width * 0.9,
            bottom=lows[r],
            color=colours[r],
            label=label,
            gid=f"range-{r}",
        )
    lims = np.asarray(limits, dtype=float)
    for j in range(J):
        ax.hlines(
            lims[j], j - 0.45, j + 0.45, colors="k", linestyles="--", lw=1, gid=f"limits-{j + 1}"
        )
    ax.set_xticks(np.arange(J), list(names))
    ax.set_ylabel("joint range over the run (rad)")
    _joint_axis(ax, np.concatenate([np.ravel(lows), np.ravel(highs)]), lims)
    ax.grid(True, axis="y", lw=0.3)
    _outside_legend(ax)
    ax.set_title("joint ranges per run (dashed: joint limits)")
    return fig


def error_comparison_figure(
    labels: Sequence[str], curves: Sequence[tuple[np.ndarray, np.ndarray]]
) -> Figure:
    """The image feature error of several runs against the iteration, log scale.

    Args:
        labels: the R run labels.
        curves: R pairs ``(iterations, error)``.
    """
    fig = _figure()
    ax = fig.add_subplot()
    colours = _colours(len(labels))
    for r, (label, (its, err)) in enumerate(zip(labels, curves, strict=True)):
        ax.plot(its, err, "-", lw=1.2, color=colours[r], label=label, gid=f"run-{r}")
    _log_axis(ax, [np.asarray(c[1]) for c in curves])
    ax.set_xlabel("iteration")
    ax.set_ylabel("||f - f_d|| (px)")
    ax.grid(True, lw=0.3)
    _outside_legend(ax)
    ax.set_title("image feature error to the desired features per run")
    return fig


class FigureSet:
    """Save figures into a directory all at once: staged beside their targets, renamed together.

    Use as a context manager; :meth:`add` renders a figure immediately into the output
    transaction (``outputs``, or one of its own committed when the block ends without
    error); the targets appear only when it commits, and nothing is left when it does not.
    """

    def __init__(
        self,
        directory: Path,
        fmt: str = "png",
        dpi: int = 150,
        outputs: Outputs | None = None,
    ) -> None:
        if fmt not in FORMATS:
            msg = f"unknown figure format {fmt!r}, expected one of {', '.join(FORMATS)}"
            raise InputError(msg, setting="format")
        self.directory = directory
        self.fmt = fmt
        self.dpi = dpi
        self.paths: list[Path] = []
        self._own = outputs is None
        self._outputs = Outputs() if outputs is None else outputs

    def __enter__(self) -> FigureSet:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._own:
            try:
                if exc_type is None:
                    self._outputs.commit()
            finally:
                self._outputs.abort()

    def target(self, name: str) -> Path:
        """The path a figure called ``name`` is written to: ``DIR/<name>.<format>``."""
        return self.directory / f"{name}.{self.fmt}"

    def add(self, name: str, fig: Figure) -> Path:
        """Render ``fig`` as ``DIR/<name>.<format>`` (appears when the set commits)."""
        path = self.target(name)
        if path in self.paths:
            msg = f"two figures would be written to {path}"
            raise StageError(msg)
        if path not in self._outputs.paths:
            self._outputs.file(path)
        tmp = self._outputs.stage(path)
        try:
            fig.savefig(tmp, format=self.fmt, dpi=self.dpi)
        except OSError as err:
            msg_0 = f"cannot write: {err.strerror}"
            raise StageError(msg_0, path) from None
        self.paths.append(path)
        return path
