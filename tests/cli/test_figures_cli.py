"""``vplan figures`` end to end on synthetic run logs, trajectories and the paper scene."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from tests.io.runlog_samples import SampleRun, sample_run, write_sample_bag
from vplan_cli.cli.main import main
from vplan_cli.io.trajectory import Trajectory, write_trajectory

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "data" / "scenes" / "paper.json"
VPLAN = Path(sys.executable).parent / "vplan"
MAGIC = {"png": b"\x89PNG\r\n\x1a\n", "pdf": b"%PDF-", "svg": b"<?xml"}
RUN_KINDS = ("error", "joints", "image", "reference_error", "pose_error", "path3d")


def _vplan(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as info:
        main(argv)
    out, err = capsys.readouterr()
    code = info.value.code
    return (code if isinstance(code, int) else 1), out, err


def _trajectory(path: Path, run: SampleRun, steps: int = 6) -> Trajectory:
    """A planned trajectory from the run's first features to a known desired image."""
    N = run.features.shape[1] // 2
    start = run.features[0].reshape(N, 2)
    end = run.references[-1].reshape(N, 2)
    sig = np.linspace(0.0, 1.0, steps)
    uv = start[None] + sig[:, None, None] * (end - start)[None]
    traj = Trajectory(sigmas=sig, ids=np.arange(1, N + 1), uv=uv)
    write_trajectory(path, traj)
    return traj


@dataclass(frozen=True)
class Inputs:
    """Two sample runs written as bags, and a trajectory from each run's start."""

    a: Path
    b: Path
    run_a: SampleRun
    run_b: SampleRun
    traj: Path
    traj_b: Path
    plan: Trajectory


@pytest.fixture
def inputs(tmp_path: Path) -> Inputs:
    run_a = sample_run(iterations=40, features=8, periods=4, seed=1)
    run_b = sample_run(iterations=24, features=8, periods=3, seed=2)
    bag_a = write_sample_bag(tmp_path / "run_30.bag", run_a)
    bag_b = write_sample_bag(tmp_path / "run_60", run_b)
    traj = tmp_path / "traj.csv"
    plan = _trajectory(traj, run_a)
    traj_b = tmp_path / "traj_b.csv"
    _trajectory(traj_b, run_b)
    return Inputs(a=bag_a, b=bag_b, run_a=run_a, run_b=run_b, traj=traj, traj_b=traj_b, plan=plan)


def test_every_figure_of_two_runs(
    tmp_path: Path, inputs: Inputs, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "figs"
    argv = ["figures", str(inputs.a), str(inputs.b), "-t", str(inputs.traj)]
    argv += ["-t", str(inputs.traj_b)]
    argv += [
        "--scene",
        str(PAPER),
        "--out",
        str(out),
        "--dpi",
        "40",
        "--label",
        "30 points",
        "--label",
        "60",
    ]
    code, stdout, stderr = _vplan(argv, capsys)
    assert code == 0, stderr
    expected = {"traj_planned.png", "traj_b_planned.png"}
    expected |= {"comparison_joint_ranges.png", "comparison_error.png"}
    expected |= {f"{run}_{kind}.png" for run in ("run_30", "run_60") for kind in RUN_KINDS}
    assert {p.name for p in out.iterdir()} == expected
    for path in out.iterdir():
        assert path.read_bytes()[:8] == MAGIC["png"]
    # the summary reports the error to the trajectory's last step, measured independently
    plan, run_a = inputs.plan, inputs.run_a
    final = np.linalg.norm(run_a.features[-1] - plan.uv[-1].reshape(-1))
    assert f"30 points: 39 iterations, final ||f - f_d|| {final:.3g} px" in stdout
    lo, hi = run_a.joints.min(), run_a.joints.max()
    assert f"joints [{lo:.3f}, {hi:.3f}] rad, 4 regulation period(s)" in stdout
    assert "60: 23 iterations" in stdout
    assert f"wrote {len(expected)} figures to {out}" in stdout


def test_trajectories_only(
    tmp_path: Path, inputs: Inputs, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "figs"
    code, _stdout, stderr = _vplan(
        ["figures", "-t", str(inputs.traj), "--out", str(out), "--format", "svg"], capsys
    )
    assert code == 0, stderr
    assert [p.name for p in out.iterdir()] == ["traj_planned.svg"]
    assert (out / "traj_planned.svg").read_bytes()[:5] == MAGIC["svg"]


def test_one_run_without_scene_as_pdf(
    tmp_path: Path, inputs: Inputs, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "figs"
    code, stdout, stderr = _vplan(
        ["figures", str(inputs.b), "--out", str(out), "--format", "pdf"], capsys
    )
    assert code == 0, stderr
    kinds = [k for k in RUN_KINDS if k != "pose_error"]  # no desired pose without --scene
    assert sorted(p.name for p in out.iterdir()) == sorted(f"run_60_{k}.pdf" for k in kinds)
    for path in out.iterdir():
        assert path.read_bytes()[:5] == MAGIC["pdf"]
    # without a trajectory or scene, f_d is the last logged reference
    run_b = inputs.run_b
    final = np.linalg.norm(run_b.features[-1] - run_b.references[-1])
    assert f"final ||f - f_d|| {final:.3g} px" in stdout


def _bad_bag(tmp_path: Path) -> list[str]:
    bag = tmp_path / "bad.bag"
    bag.write_bytes(b"not a bag")
    return [str(bag)]


def _missing_topic(tmp_path: Path) -> list[str]:
    bag = write_sample_bag(tmp_path / "miss.mcap", sample_run(features=8), skip=("/vplan/ee_pose",))
    return [str(bag)]


def _wrong_trajectory(tmp_path: Path) -> list[str]:
    run = sample_run(features=3)
    bag = write_sample_bag(tmp_path / "r.bag", sample_run(features=8))
    traj = tmp_path / "t3.csv"
    _trajectory(traj, run)
    return [str(bag), "-t", str(traj)]


def _wrong_scene(tmp_path: Path) -> list[str]:
    bag = write_sample_bag(tmp_path / "r.bag", sample_run(features=3))
    return [str(bag), "--scene", str(PAPER)]


def _same_names(tmp_path: Path) -> list[str]:
    (tmp_path / "x").mkdir()
    one = write_sample_bag(tmp_path / "r.bag", sample_run())
    two = write_sample_bag(tmp_path / "x" / "r.mcap", sample_run())
    return [str(one), str(two)]


def _run_called_comparison(tmp_path: Path) -> list[str]:
    one = write_sample_bag(tmp_path / "comparison.bag", sample_run())
    two = write_sample_bag(tmp_path / "other.bag", sample_run())
    return [str(one), str(two)]


def _two_trajectories_three_runs(tmp_path: Path) -> list[str]:
    bag = str(write_sample_bag(tmp_path / "r.bag", sample_run()))
    return [bag, bag, bag, "-t", "a.csv", "-t", "b.csv"]


@pytest.mark.parametrize(
    ("make", "code", "message"),
    [
        (_bad_bag, 1, "error: {tmp}/bad.bag: cannot read bag: "),
        (
            _missing_topic,
            1,
            "error: {tmp}/miss.mcap: no topic '/vplan/ee_pose' in bag; topics in bag: "
            "/vplan/error_norm (std_msgs/msg/Float64), /vplan/features (std_msgs/msg/Float64MultiArray), "
            "/vplan/joint_states (sensor_msgs/msg/JointState), /vplan/reference (std_msgs/msg/Float64MultiArray)",
        ),
        (_wrong_trajectory, 1, "error: {tmp}/t3.csv: has 3 features, the run {tmp}/r.bag has 8"),
        (_wrong_scene, 1, "error: {scene}: has 8 features, the run {tmp}/r.bag has 3"),
        (_same_names, 2, "error: RUNBAG: two inputs would write the same figure r_"),
        (
            _run_called_comparison,
            2,
            "error: RUNBAG: two inputs would write the same figure comparison_error",
        ),
        (_two_trajectories_three_runs, 2, "error: --trajectory: given 2 times for 3 runs"),
        (lambda tmp: [], 2, "error: RUNBAG: give at least one run log or --trajectory"),
        (lambda tmp: ["x.bag", "--dpi", "0"], 2, "error: --dpi: must be in [10, 1200], got 0"),
        (
            lambda tmp: ["x.bag", "--label", "a", "--label", "b"],
            2,
            "error: --label: given 2 times for 1 run(s)",
        ),
        (lambda tmp: ["x.bag", "--format", "jpg"], 2, "error: --format: "),
        (lambda tmp: ["{tmp}/none.bag"], 1, "error: {tmp}/none.bag: no such file or directory"),
    ],
)
def test_errors_are_one_line_and_leave_nothing(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    make: Callable[[Path], list[str]],
    code: int,
    message: str,
) -> None:
    args = [a.format(tmp=tmp_path) for a in make(tmp_path)]
    out = tmp_path / "figs"
    got, _stdout, stderr = _vplan(["figures", *args, "--out", str(out)], capsys)
    assert got == code, stderr
    assert stderr.count("\n") == 1
    assert stderr.startswith(message.format(tmp=tmp_path, scene=PAPER)), stderr
    assert not out.exists()


def test_missing_out_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, stderr = _vplan(["figures", "x.bag"], capsys)
    assert code == 2
    assert "--out" in stderr


def test_console_script_unreadable_bag(tmp_path: Path) -> None:
    bag = tmp_path / "run.mcap"
    bag.write_bytes(b"\x89MCAP0\r\n garbage")
    out = tmp_path / "figs"
    proc = subprocess.run(
        [str(VPLAN), "figures", str(bag), "--out", str(out)], capture_output=True, text=True
    )
    assert proc.returncode == 1
    assert proc.stderr.startswith(f"error: {bag}: cannot read bag: ")
    assert proc.stderr.count("\n") == 1
    assert "Traceback" not in proc.stderr
    assert not out.exists()


def test_matplotlib_and_rosbags_are_imported_only_by_the_command() -> None:
    code = (
        "import sys; import vplan_cli.cli.app; "
        "heavy = [m for m in ('matplotlib', 'rosbags') if m in sys.modules]; "
        "print(heavy); sys.exit(1 if heavy else 0)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_out_that_is_a_file(
    tmp_path: Path, inputs: Inputs, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "figs"
    out.write_text("x")
    code, _, stderr = _vplan(["figures", "-t", str(inputs.traj), "--out", str(out)], capsys)
    assert code == 1
    assert stderr == f"error: {out}: exists and is not a directory\n"
    assert out.read_text() == "x"
