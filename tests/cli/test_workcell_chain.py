"""The whole image chain on the 1280x1024 workcell scene, in each bag format.

simulate --bag -> capture -> extract -> reconstruct -> plan; the extracted features must
match the exact projections, and the plan must start and end on them.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.cli.conftest import REPO

WORKCELL = REPO / "data" / "scenes" / "workcell.json"
ROLES = ("initial", "translated", "rotated", "desired", "rotated2")


def _features(path: Path) -> dict[str, dict[int, np.ndarray]]:
    raw = json.loads(path.read_text())["images"]
    return {
        r: {p["id"]: np.array([p["u"], p["v"]]) for p in img["points"]} for r, img in raw.items()
    }


def _rms(got: dict[str, dict[int, np.ndarray]], truth: dict[str, dict[int, np.ndarray]]) -> float:
    assert set(got) == set(truth)
    errors = [got[r][i] - truth[r][i] for r in truth for i in truth[r]]
    return float(np.sqrt(np.mean(np.sum(np.square(errors), axis=1))))


@pytest.mark.parametrize(
    ("bag_name", "storage", "topic"),
    [
        ("cell.bag", None, "/camera/image_raw"),
        ("cell_mcap", "mcap", "/camera/image_raw/compressed"),
        ("cell_sqlite", "sqlite3", "/camera/image_raw"),
    ],
)
def test_workcell_runs_from_a_bag_to_a_plan(
    vplan: Any, tmp_path: Path, bag_name: str, storage: str | None, topic: str
) -> None:
    bag = tmp_path / bag_name
    extra = [] if storage is None else ["--bag-storage", storage]
    sim = vplan("simulate", WORKCELL, "--out", tmp_path / "sim", "--bag", bag, *extra)
    assert sim.code == 0, sim.err
    assert f"({storage or 'ros1'})" in sim.out
    assert sim.err == ""

    # by index for Image topics, by time (2 s apart) for the compressed one
    specs = [
        f"{r}={k}" if "compressed" not in topic else f"{r}=@{2 * k}" for k, r in enumerate(ROLES)
    ]
    frames = [arg for spec in specs for arg in ("--frame", spec)]
    cap = vplan(
        "capture",
        bag,
        "--topic",
        topic,
        "--camera-info",
        "/camera/camera_info",
        *frames,
        "--out",
        tmp_path / "cap",
    )
    assert cap.code == 0, cap.err
    capture = json.loads((tmp_path / "cap" / "capture.json").read_text())
    assert capture["source"]["storage"] == (storage or "ros1")
    assert capture["images"]["initial"]["camera"]["width"] == 1280

    ext = vplan("extract", tmp_path / "cap" / "capture.json", "--out", tmp_path / "features.json")
    assert ext.code == 0, ext.err
    truth = _features(tmp_path / "sim" / "features.json")
    got = _features(tmp_path / "features.json")
    # measured 0.007 px RMS (noise 1.5 grey levels, blur 0.7 px); 0.05 px leaves room, not slack
    assert _rms(got, truth) < 0.05

    rec = vplan("reconstruct", tmp_path / "features.json", "--out", tmp_path / "params.json")
    assert rec.code == 0, rec.err
    params = json.loads((tmp_path / "params.json").read_text())
    assert params["rotation_angle_deg"] == pytest.approx(
        25.0, abs=0.1
    )  # the scene's desired rotation

    plan = vplan("plan", tmp_path / "params.json", "--points", 20, "--out", tmp_path / "traj.csv")
    assert plan.code == 0, plan.err
    with (tmp_path / "traj.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 22 * 8
    for step, role in ((0, "initial"), (21, "desired")):
        planned = {
            int(r["id"]): np.array([float(r["u"]), float(r["v"])])
            for r in rows
            if int(r["step"]) == step
        }
        assert max(np.linalg.norm(planned[i] - truth[role][i]) for i in truth[role]) < 0.2


def test_workcell_scene_keeps_its_promises() -> None:
    """1280x1024, 8 AprilTag 36h11 tags on a non-coplanar fixture, all seen whole and apart."""
    from vplan_cli.core.rendering import (
        robot_through_poses,
        tag_models,
        tag_views,
        visibility_problems,
    )
    from vplan_cli.core.simulation import learning_poses
    from vplan_cli.io.files import read_model
    from vplan_cli.io.scene import Scene, learning_motions

    scene = read_model(WORKCELL, Scene)
    assert (scene.camera.width, scene.camera.height) == (1280, 1024)
    assert scene.markers is not None
    assert scene.markers.dictionary == "apriltag_36h11"
    assert scene.robot is not None
    assert scene.robot.remove_pedestal
    assert len(scene.markers.tags) == 8
    centred = scene.model_points() - scene.model_points().mean(axis=0)
    singular = np.linalg.svd(centred, compute_uv=False)
    assert singular[2] / singular[0] > 0.05  # not coplanar
    poses = learning_poses(
        scene.initial_pose.matrix(), scene.desired_pose.matrix(), learning_motions(scene)
    )
    assert set(poses) == set(ROLES)
    robot_through_poses(
        np.asarray(scene.robot.q_initial), poses, scene.robot.limits()
    )  # raises if not
    ids = scene.feature_ids()
    models = tag_models(ids, scene.model_points(), *scene.tag_axes(), scene.markers.size_m)
    for bTe in poses.values():
        views = tag_views(np.asarray(scene.camera.K), scene.camera.pose.matrix(), bTe, models)
        assert visibility_problems(1280, 1024, views, margin_px=20.0) == []
