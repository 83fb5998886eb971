"""The library under ``vplan figures``: paper numbering, measurements, the Figs. 3–8 panels."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.io.runlog_samples import sample_run, write_sample_bag
from vplan_cli.io.runlog_reader import read_run_log
from vplan_cli.io.trajectory import Trajectory
from vplan_cli.plots import drawing
from vplan_cli.plots import figures as fg
from vplan_cli.plots.run_metrics import path_deviation


def _traj(steps: int, N: int = 2) -> Trajectory:
    sig = np.linspace(0.0, 1.0, steps)
    uv = np.zeros((steps, N, 2)) + sig[:, None, None]
    return Trajectory(sigmas=sig, ids=np.arange(1, N + 1), uv=uv)


def _run(name: str, steps: int | None) -> drawing.FigureRun:
    traj = None if steps is None else _traj(steps)
    # paper_figures picks runs by their trajectories alone: no log is needed (nor read)
    return drawing.FigureRun(name, name, log=None, trajectory=traj)  # type: ignore[arg-type]


def test_paper_numbering_by_point_count() -> None:
    runs = [
        _run("r0", 2),
        _run("r30", 32),
        _run("r80", 82),
        _run("p0", 2),
        _run("k80", 82),
        _run("free", None),
        _run("r7", 9),
    ]
    got = drawing.paper_figures(runs)
    want = {
        "fig2": (2, 2),
        "fig2_k80": (2, 4),
        "fig3": (3, 0),
        "fig3_p0": (3, 3),
        "fig4": (4, 1),
        "fig8": (8, 2),
        "fig8_k80": (8, 4),
    }
    want |= {f"fig{n}": (n, 2) for n in (9, 10, 11, 12)}
    want |= {f"fig{n}_k80": (n, 4) for n in (9, 10, 11, 12)}
    assert got == want  # 40, 50, 60 points not run: no Figs. 5-7; 7 points: no number
    # without 80 points the longest run stands for Figs. 2, 9-12
    assert drawing.paper_figures([_run("a", 2), _run("b", 9)])["fig10"] == (10, 1)
    assert drawing.paper_figures([_run("a", 2), _run("free", None)]) == {"fig3": (3, 0)}


def test_path_deviation_against_dense_sampling() -> None:
    rng = np.random.default_rng(3)
    planned = rng.uniform(-100, 100, (7, 3, 2))
    followed = rng.uniform(-120, 120, (50, 3, 2))
    t = np.linspace(0.0, 1.0, 1001)[:, None, None, None]
    dense = (planned[:-1][None] + t * (planned[1:] - planned[:-1])[None]).reshape(-1, 3, 2)
    brute = np.linalg.norm(followed[:, None] - dense[None], axis=-1).min(axis=1)
    got = path_deviation(followed, planned, chunk=16)
    assert np.all(got <= brute + 1e-9)
    np.testing.assert_allclose(got, brute, atol=0.2)  # sampling step < 0.3 px
    on_path = planned[2:3] + 0.3 * (planned[3:4] - planned[2:3])
    np.testing.assert_allclose(path_deviation(on_path, planned), 0.0, atol=1e-9)


def test_servo_results_figure_plots_its_input() -> None:
    rng = np.random.default_rng(5)
    its = np.arange(30)
    err = rng.normal(0, 50, (30, 6))
    joints = rng.normal(0, 1, (30, 6))
    limits = np.tile([-np.pi, np.pi], (6, 1))
    fig = fg.servo_results_figure(its, err, [4, 5, 9], its, joints, list("abcdef"), limits, "T")
    top, bottom = fig.axes[:2]
    lines = {ln.get_gid(): ln for ax in fig.axes for ln in ax.get_lines()}
    for i, fid in enumerate((4, 5, 9)):
        np.testing.assert_array_equal(lines[f"error-u-{fid}"].get_ydata(), err[:, 2 * i])
        np.testing.assert_array_equal(lines[f"error-v-{fid}"].get_ydata(), err[:, 2 * i + 1])
    for j in range(6):
        np.testing.assert_array_equal(lines[f"joint-{j + 1}"].get_ydata(), joints[:, j])
    assert top.get_title().startswith("(a) Image feature error")
    assert bottom.get_title().startswith("(b) Joint trajectories")
    assert fig.get_suptitle() == "T"


def test_measure_run_against_the_log(tmp_path: Path) -> None:
    sample = sample_run(iterations=24, features=2, periods=3, seed=2)
    log = read_run_log(write_sample_bag(tmp_path / "planned.bag", sample))
    uv = np.linspace(sample.features[0], sample.references[-1], 32).reshape(32, 2, 2)
    traj = Trajectory(sigmas=np.linspace(0, 1, 32), ids=np.array([3, 8]), uv=uv)
    rep = drawing.measure_run(drawing.FigureRun("planned", "30 points", log, traj))
    assert rep.points == 30
    assert rep.iterations == 23
    final = np.linalg.norm(sample.features[-1] - uv[-1].ravel())
    assert rep.final_error_px == pytest.approx(final)
    assert rep.desired_source == "the trajectory's last step"
    np.testing.assert_allclose(rep.joint_min, sample.joints.min(axis=0))
    np.testing.assert_allclose(rep.joint_max, sample.joints.max(axis=0))
    assert len(rep.period_end_errors) == 3
    assert rep.final_position_error_m is None  # no scene, no desired pose
    dev = path_deviation(sample.features.reshape(24, 2, 2), uv).max()
    assert rep.max_path_deviation_px == pytest.approx(dev)
