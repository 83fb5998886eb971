"""Figure builders plot exactly their input; FigureSet writes valid files, all or none."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from matplotlib.container import BarContainer
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.scale import SymmetricalLogTransform
from mpl_toolkits.mplot3d.art3d import Line3D

from vplan_cli.errors import InputError, StageError
from vplan_cli.plots import figures as fg


def _line(fig: Figure, gid: str) -> Line2D:
    found = [ln for ax in fig.axes for ln in ax.get_lines() if ln.get_gid() == gid]
    assert len(found) == 1, f"{gid}: {len(found)} lines"
    return found[0]


def _xyz(fig: Figure, gid: str) -> np.ndarray:
    line = _line(fig, gid)
    assert isinstance(line, Line3D), f"{gid}: not a 3D line"
    return np.column_stack(line.get_data_3d())


def _xy(fig: Figure, gid: str) -> tuple[np.ndarray, np.ndarray]:
    line = _line(fig, gid)
    return np.asarray(line.get_xdata(), dtype=float), np.asarray(line.get_ydata(), dtype=float)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(7)


def test_planned_image_trajectory(rng: np.random.Generator) -> None:
    uv = rng.uniform(-900, -300, (12, 3, 2))
    ids = [4, 7, 9]
    fig = fg.planned_image_trajectory_figure(uv, ids, "traj")
    for i, fid in enumerate(ids):
        x, y = _xy(fig, f"planned-{fid}")
        np.testing.assert_array_equal(x, uv[:, i, 0])
        np.testing.assert_array_equal(y, uv[:, i, 1])
    np.testing.assert_array_equal(np.column_stack(_xy(fig, "initial")), uv[0])
    np.testing.assert_array_equal(np.column_stack(_xy(fig, "desired")), uv[-1])
    ax = fig.axes[0]
    assert ax.yaxis_inverted()  # image v axis points down
    assert "10 intermediate points" in ax.get_title()


def test_feature_error_log_scale(rng: np.random.Generator) -> None:
    its = np.arange(50)
    err = np.exp(-its / 5.0) * 300
    logged_its, logged = np.arange(0, 50, 2), rng.uniform(0.1, 10, 25)
    fig = fg.feature_error_figure(its, err, (logged_its, logged), "run")
    np.testing.assert_array_equal(_xy(fig, "error-desired")[1], err)
    np.testing.assert_array_equal(_xy(fig, "error-desired")[0], its)
    np.testing.assert_array_equal(_xy(fig, "error-logged")[0], logged_its)
    np.testing.assert_array_equal(_xy(fig, "error-logged")[1], logged)
    assert fig.axes[0].get_yscale() == "log"


def test_feature_error_with_zeros_stays_linear() -> None:
    fig = fg.feature_error_figure(np.arange(3), np.array([2.0, 1.0, 0.0]), None, "run")
    assert fig.axes[0].get_yscale() == "linear"
    assert [ln.get_gid() for ln in fig.axes[0].get_lines()] == ["error-desired"]


def test_joint_trajectories_and_limits(rng: np.random.Generator) -> None:
    q = rng.uniform(-4, 4, (30, 6))
    its = np.arange(30)
    limits = np.tile([-np.pi, np.pi], (6, 1))
    fig = fg.joint_trajectory_figure(its, q, [f"q{j + 1}" for j in range(6)], limits, "run")
    for j in range(6):
        x, y = _xy(fig, f"joint-{j + 1}")
        np.testing.assert_array_equal(x, its)
        np.testing.assert_array_equal(y, q[:, j])
    assert _xy(fig, "limit-lower")[1].tolist() == [-np.pi, -np.pi]
    assert _xy(fig, "limit-upper")[1].tolist() == [np.pi, np.pi]
    legend_box = fig.axes[0].get_legend()
    assert legend_box is not None
    legend = [t.get_text() for t in legend_box.get_texts()]
    assert "limits (-π, π)" in legend


def test_joints_far_past_their_limits_get_a_symlog_axis() -> None:
    limits = np.tile([-np.pi, np.pi], (2, 1))
    q = np.array([[0.0, 1.0], [-7500.0, 2.0]])
    fig = fg.joint_trajectory_figure(np.arange(2), q, ["a", "b"], limits, "run")
    ax = fig.axes[0]
    assert ax.get_yscale() == "symlog"
    scale = ax.yaxis.get_transform()
    assert isinstance(scale, SymmetricalLogTransform)
    assert scale.linthresh == pytest.approx(np.pi)
    np.testing.assert_array_equal(_xy(fig, "joint-1")[1], q[:, 0])  # the data are unchanged
    fig = fg.joint_trajectory_figure(np.arange(2), q / 1000, ["a", "b"], limits, "run")
    assert fig.axes[0].get_yscale() == "linear"
    lows, highs = np.array([[-7500.0, 0.0], [-1.0, 0.0]]), np.array([[0.0, 10.0], [1.0, 2.0]])
    fig = fg.joint_range_comparison_figure(["0", "60"], lows, highs, ["a", "b"], limits)
    assert fig.axes[0].get_yscale() == "symlog"


def test_joint_limits_that_differ_per_joint() -> None:
    limits = np.array([[-1.0, 1.0], [-2.0, 3.0]])
    fig = fg.joint_trajectory_figure(np.arange(2), np.zeros((2, 2)), ["a", "b"], limits, "run")
    assert _xy(fig, "limit-lower-2")[1].tolist() == [-2.0, -2.0]
    assert _xy(fig, "limit-upper-1")[1].tolist() == [1.0, 1.0]


@pytest.mark.parametrize("with_plan", [True, False])
def test_followed_over_planned(rng: np.random.Generator, with_plan: bool) -> None:
    followed = rng.uniform(0, 500, (40, 4, 2))
    planned = rng.uniform(0, 500, (9, 4, 2)) if with_plan else None
    ids = [0, 1, 2, 3]
    fig = fg.followed_image_trajectory_figure(followed, ids, planned, "run")
    for i in ids:
        np.testing.assert_array_equal(np.column_stack(_xy(fig, f"followed-{i}")), followed[:, i])
        if planned is not None:
            np.testing.assert_array_equal(np.column_stack(_xy(fig, f"planned-{i}")), planned[:, i])
    gids = {ln.get_gid() for ln in fig.axes[0].get_lines()}
    assert any(g and g.startswith("planned-") for g in gids) == with_plan
    assert fig.axes[0].yaxis_inverted()


def test_reference_errors() -> None:
    errs = np.array([0.4, 0.3, 0.49, 0.009])
    fig = fg.reference_error_figure(errs, "run")
    x, y = _xy(fig, "period-error")
    np.testing.assert_array_equal(x, [1, 2, 3, 4])
    np.testing.assert_array_equal(y, errs)
    assert fig.axes[0].get_yscale() == "log"
    assert "largest end error 0.49 px" in fig.axes[0].get_title()


def test_reference_errors_against_trajectory_steps() -> None:
    errs = np.array([0.4, 0.3, 0.01])
    fig = fg.reference_error_figure(errs, "run", steps=np.array([1, 2, 31]))
    x, y = _xy(fig, "period-error")
    np.testing.assert_array_equal(x, [1, 2, 31])
    np.testing.assert_array_equal(y, errs)
    assert fig.axes[0].get_xlabel() == "reference: trajectory step"


def test_pose_errors(rng: np.random.Generator) -> None:
    its = np.arange(20)
    trans, rot = rng.normal(size=(20, 3)), rng.normal(size=(20, 3))
    fig = fg.pose_error_figure(its, trans, rot, "run")
    for a, name in enumerate("xyz"):
        np.testing.assert_array_equal(_xy(fig, f"translation-{name}")[1], trans[:, a])
        np.testing.assert_array_equal(_xy(fig, f"rotation-{name}")[1], rot[:, a])
    assert f"{np.linalg.norm(trans[-1]):.3g} m" in fig.axes[0].get_title()


def test_end_effector_path(rng: np.random.Generator) -> None:
    p = rng.normal(size=(25, 3))
    desired = np.array([0.39, -0.71, 0.06])
    fig = fg.end_effector_path_figure(p, desired, "run")
    np.testing.assert_array_equal(_xyz(fig, "path"), p)
    np.testing.assert_array_equal(_xyz(fig, "desired")[0], desired)
    np.testing.assert_array_equal(_xyz(fig, "end")[0], p[-1])
    assert fig.axes[0].name == "3d"


def test_joint_range_comparison(rng: np.random.Generator) -> None:
    lows = rng.uniform(-5, 0, (3, 6))
    highs = rng.uniform(0, 5, (3, 6))
    limits = np.tile([-np.pi, np.pi], (6, 1))
    fig = fg.joint_range_comparison_figure(
        ["0", "30", "60"], lows, highs, [f"q{j}" for j in range(6)], limits
    )
    ax = fig.axes[0]
    assert len(ax.containers) == 3
    for r, bars in enumerate(ax.containers):
        assert isinstance(bars, BarContainer)
        assert bars.get_label() == ["0", "30", "60"][r]
        bottoms = np.array([b.get_y() for b in bars.patches])
        tops = np.array([b.get_y() + b.get_height() for b in bars.patches])
        np.testing.assert_allclose(bottoms, lows[r])
        np.testing.assert_allclose(tops, highs[r])


def test_error_comparison() -> None:
    curves = [(np.arange(5), np.linspace(10, 1, 5)), (np.arange(8), np.linspace(20, 0.1, 8))]
    fig = fg.error_comparison_figure(["a", "b"], curves)
    for r, (its, err) in enumerate(curves):
        x, y = _xy(fig, f"run-{r}")
        np.testing.assert_array_equal(x, its)
        np.testing.assert_array_equal(y, err)
    assert fig.axes[0].get_yscale() == "log"


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", data[16:24])
    return width, height


MAGIC = {"png": b"\x89PNG\r\n\x1a\n", "pdf": b"%PDF-", "svg": b"<?xml"}


@pytest.mark.parametrize("fmt", ["png", "pdf", "svg"])
def test_figure_set_writes_valid_files(tmp_path: Path, fmt: str) -> None:
    out = tmp_path / "figs"
    with fg.FigureSet(out, fmt, dpi=50) as figs:
        fig = fg.reference_error_figure(np.array([0.1, 0.2]), "run")
        path = figs.add("run_reference_error", fig)
        assert not path.exists()  # appears only when the set closes
    assert path == out / f"run_reference_error.{fmt}"
    assert path.read_bytes()[: len(MAGIC[fmt])] == MAGIC[fmt]
    if fmt == "svg":
        assert b"<svg" in path.read_bytes()[:2000]
    assert sorted(p.name for p in out.iterdir()) == [path.name]


def test_dpi_sets_the_png_size(tmp_path: Path) -> None:
    sizes = {}
    for dpi in (50, 100):
        with fg.FigureSet(tmp_path / str(dpi), "png", dpi=dpi) as figs:
            fig = fg.feature_error_figure(np.arange(3), np.ones(3), None, "run")
            path = figs.add("e", fig)
        sizes[dpi] = _png_size(path)
    w, h = fg.SIZE[0] + 0.8, fg.SIZE[1]  # the error figure is 8.4 x 4.6 in
    assert sizes[50] == (round(w * 50), round(h * 50))
    assert sizes[100] == (round(w * 100), round(h * 100))


def test_figure_set_is_all_or_nothing(tmp_path: Path) -> None:
    out = tmp_path / "figs"

    def fail_after(*names: str) -> None:
        with fg.FigureSet(out, "png", dpi=30) as figs:
            for name in names:
                figs.add(name, fg.reference_error_figure(np.array([1.0]), "run"))
            msg = "boom"
            raise RuntimeError(msg)

    with pytest.raises(RuntimeError, match="boom"):
        fail_after("a", "b")
    assert not out.exists()  # the directory the set created goes too
    out.mkdir()
    (out / "old.png").write_bytes(b"x")
    with pytest.raises(RuntimeError, match="boom"):
        fail_after("a")
    assert [p.name for p in out.iterdir()] == ["old.png"]


def test_figure_set_refuses_a_name_twice_and_unknown_formats(tmp_path: Path) -> None:

    def add_a_twice() -> None:
        with fg.FigureSet(tmp_path, "png", dpi=30) as figs:
            figs.add("a", fg.reference_error_figure(np.array([1.0]), "run"))
            figs.add("a", fg.reference_error_figure(np.array([1.0]), "run"))

    with pytest.raises(StageError, match="two figures"):
        add_a_twice()
    assert list(tmp_path.iterdir()) == []  # existed before: kept, and empty
    with pytest.raises(InputError, match="unknown figure format 'jpg'"):
        fg.FigureSet(tmp_path, "jpg")
