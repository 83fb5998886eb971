"""``vplan servo`` from the command line: exit codes 0 / 3 / 1 / 2 and what each leaves behind."""

from __future__ import annotations

import csv
import json
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pytest

from tests.cli.conftest import PAPER_SCENE, Vplan, assert_clean_failure
from vplan_cli.io.runlog_reader import read_run_log


@pytest.fixture(scope="module")
def plans(tmp_path_factory: pytest.TempPathFactory) -> dict[int, Path]:
    """Trajectories of the paper scene planned by the real commands (0 and 60 points)."""
    from vplan_cli.cli.main import main

    d = tmp_path_factory.mktemp("plans")
    out: dict[int, Path] = {}
    commands: list[Sequence[object]] = [
        ["simulate", PAPER_SCENE, "--out", d],
        ["reconstruct", d / "features.json", "--out", d / "params.json"],
        *[["plan", d / "params.json", "--points", n, "--out", d / f"t{n}.csv"] for n in (0, 60)],
    ]
    for args in commands:
        with pytest.raises(SystemExit) as exc:
            main([str(a) for a in args])
        assert exc.value.code == 0
    for n in (0, 60):
        out[n] = d / f"t{n}.csv"
    return out


def rewrite(src: Path, dst: Path, change: Callable[[dict[str, str]], dict[str, str]]) -> Path:
    with src.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    with dst.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(change(rows[0]).keys()))
        writer.writeheader()
        writer.writerows(change(r) for r in rows)
    return dst


def test_sixty_points_converge(tmp_path: Path, plans: dict[int, Path], vplan: Vplan) -> None:
    bag, summary = tmp_path / "run.mcap", tmp_path / "summary.json"
    res = vplan("servo", plans[60], "--scene", PAPER_SCENE, "--out", bag, "--summary", summary)
    assert res.code == 0, res.err
    assert res.out.startswith("converged after")
    s = json.loads(summary.read_text())
    assert s["converged"]
    assert s["stop_reason"] == "converged"
    assert s["final_feature_error_px"] <= 0.1
    assert s["final_position_error_m"] <= 1e-3
    assert s["final_rotation_error_rad"] <= 1e-3
    assert s["joints_within_limits"]
    assert s["joints_within_pi"]
    assert s["reference_reached"] == s["reference_count"] - 1 == 61
    assert s["start_image_offset_px"] < 1e-9
    assert s["desired_image_offset_px"] < 1e-6
    assert s["wall_time_s"] > 0
    assert s["controller"]["inverse"] == "dls"
    log = read_run_log(bag)
    assert len(log.features.values) == s["iterations"] + 1
    np.testing.assert_allclose(log.joints.values.min(axis=0), s["joint_min"])
    np.testing.assert_allclose(log.joints.values.max(axis=0), s["joint_max"])
    assert np.linalg.norm(log.features.values[-1] - log.reference.values[-1]) == pytest.approx(
        s["final_feature_error_px"]
    )
    np.testing.assert_allclose(np.diff(log.joints.stamps), 10_000_000)


def test_direct_run_is_reported_outside_the_limits(
    tmp_path: Path, plans: dict[int, Path], vplan: Vplan
) -> None:
    summary = tmp_path / "s.json"
    res = vplan(
        "servo",
        plans[0],
        "--scene",
        PAPER_SCENE,
        "--out",
        tmp_path / "run.bag",
        "--summary",
        summary,
    )
    s = json.loads(summary.read_text())
    assert res.code == (0 if s["converged"] else 3)
    assert not s["joints_within_limits"]
    assert not s["joints_within_pi"]
    assert "OUTSIDE the scene's limits" in res.out


def test_not_converged_exits_3_with_log_and_summary(
    tmp_path: Path, plans: dict[int, Path], vplan: Vplan
) -> None:
    bag, summary = tmp_path / "run.bag", tmp_path / "s.json"
    res = vplan(
        "servo",
        plans[60],
        "--scene",
        PAPER_SCENE,
        "--out",
        bag,
        "--summary",
        summary,
        "--max-iterations",
        40,
    )
    assert res.code == 3, res.err
    s = json.loads(summary.read_text())
    assert not s["converged"]
    assert s["iterations"] == 40
    assert s["stop_reason"] == "iteration_cap"
    assert "iteration cap 40" in s["stop_detail"]
    assert "stopped: iteration cap 40" in res.out
    assert len(read_run_log(bag).joints.values) == 41


def test_estimated_jacobian(tmp_path: Path, plans: dict[int, Path], vplan: Vplan) -> None:
    summary = tmp_path / "s.json"
    res = vplan(
        "servo",
        plans[60],
        "--scene",
        PAPER_SCENE,
        "--out",
        tmp_path / "run_dir",
        "--summary",
        summary,
        "--jacobian",
        "estimated",
        "--intrinsics-error",
        0.3,
        "--camera-rotation-error",
        10,
        "--camera-translation-error",
        0.2,
    )
    s = json.loads(summary.read_text())
    assert res.code == 0, res.out
    assert s["controller"]["jacobian"] == "estimated"
    est = s["estimate"]
    assert est["depth"] == "planned"
    assert est["intrinsics_error"] == 0.3
    assert est["depth_scale_m"] > 1.0
    assert s["final_position_error_m"] <= 1e-3
    assert s["joints_within_pi"]
    assert (tmp_path / "run_dir" / "metadata.yaml").is_file()


def test_ids_must_match_the_scene(tmp_path: Path, plans: dict[int, Path], vplan: Vplan) -> None:
    bad = rewrite(
        plans[60],
        tmp_path / "t.csv",
        lambda r: {**r, "id": str(int(r["id"]) + 10 if r["id"] == "8" else r["id"])},
    )
    outs = [tmp_path / "run.mcap", tmp_path / "s.json"]
    res = vplan("servo", bad, "--scene", PAPER_SCENE, "--out", outs[0], "--summary", outs[1])
    assert_clean_failure(res, 1, str(bad), outs, "missing [8], extra [18]")


def test_trajectory_of_another_scene(tmp_path: Path, plans: dict[int, Path], vplan: Vplan) -> None:
    bad = rewrite(plans[60], tmp_path / "t.csv", lambda r: {**r, "u": str(float(r["u"]) + 30.0)})
    outs = [tmp_path / "run.mcap", tmp_path / "s.json"]
    res = vplan("servo", bad, "--scene", PAPER_SCENE, "--out", outs[0], "--summary", outs[1])
    assert_clean_failure(res, 1, str(bad), outs, "planned for another scene")


def test_planned_depths_need_the_depth_column(
    tmp_path: Path, plans: dict[int, Path], vplan: Vplan
) -> None:
    bare = rewrite(
        plans[60], tmp_path / "t.csv", lambda r: {k: v for k, v in r.items() if k != "depth"}
    )
    outs = [tmp_path / "run.mcap"]
    res = vplan("servo", bare, "--scene", PAPER_SCENE, "--out", outs[0], "--jacobian", "estimated")
    assert_clean_failure(res, 1, str(bare), outs, "no depth column")


def test_scene_without_robot(tmp_path: Path, plans: dict[int, Path], vplan: Vplan) -> None:
    data = json.loads(PAPER_SCENE.read_text())
    del data["robot"]
    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps(data))
    res = vplan("servo", plans[60], "--scene", scene, "--out", tmp_path / "run.mcap")
    assert_clean_failure(res, 1, str(scene), [tmp_path / "run.mcap"], "has no robot")


@pytest.mark.parametrize(
    ("args", "option"),
    [
        (["--gain", "-1"], "--gain"),
        (["--max-iterations", "0"], "--max-iterations"),
        (["--stall-ratio", "1.5"], "--stall-ratio"),
        (["--intrinsics-error", "0.2"], "--intrinsics-error"),
        (["--depth", "constant"], "--depth"),
        (["--jacobian", "estimated", "--intrinsics-error", "1.5"], "--intrinsics-error"),
        (["--inverse", "svd"], "--inverse"),
    ],
)
def test_bad_options(
    tmp_path: Path, plans: dict[int, Path], vplan: Vplan, args: list[str], option: str
) -> None:
    out = tmp_path / "run.mcap"
    res = vplan("servo", plans[60], "--scene", PAPER_SCENE, "--out", out, *args)
    assert_clean_failure(res, 2, option, [out])


def test_missing_trajectory(tmp_path: Path, vplan: Vplan) -> None:
    out = tmp_path / "run.mcap"
    res = vplan("servo", tmp_path / "nope.csv", "--scene", PAPER_SCENE, "--out", out)
    assert_clean_failure(res, 1, str(tmp_path / "nope.csv"), [out], "no such file")


def test_refuses_to_replace_a_directory_that_is_not_a_bag(
    tmp_path: Path, plans: dict[int, Path], vplan: Vplan
) -> None:
    victim = tmp_path / "results"
    victim.mkdir()
    (victim / "keep.txt").write_text("precious")
    summary = tmp_path / "s.json"
    res = vplan("servo", plans[60], "--scene", PAPER_SCENE, "--out", victim, "--summary", summary)
    assert_clean_failure(res, 1, str(victim), [summary], "not a ROS2 bag directory")
    assert (victim / "keep.txt").read_text() == "precious"
