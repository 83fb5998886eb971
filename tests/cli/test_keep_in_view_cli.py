"""``vplan plan --keep-in-view``: the workcell-edge scenario end to end, and bad input.

data/scenes/workcell_edge.json is the workcell with a desired pose whose default plan
leaves the 1280x1024 image (make_workcell_edge_scene.py): the kept-in-view plan stays
inside, and the servo along it keeps every feature in view and converges.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from tests.cli.conftest import REPO, Vplan
from vplan_cli.io.files import read_model
from vplan_cli.io.inview import PlanRecord
from vplan_cli.io.runlog_reader import read_run_log
from vplan_cli.io.trajectory import read_trajectory

EDGE_SCENE = REPO / "data" / "scenes" / "workcell_edge.json"
WIDTH, HEIGHT = 1280, 1024


@pytest.fixture(scope="module")
def edge_params(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from vplan_cli.cli.main import main

    out = tmp_path_factory.mktemp("edge")
    for args in (
        ["simulate", str(EDGE_SCENE), "--out", str(out / "sim")],
        ["reconstruct", str(out / "sim" / "features.json"), "--out", str(out / "params.json")],
    ):
        with pytest.raises(SystemExit) as exc:
            main(args)
        assert exc.value.code in (0, None)
    return out / "params.json"


def _inside(uv: np.ndarray, margin: float = 0.0) -> bool:
    return bool(
        np.all(uv[..., 0] >= margin)
        and np.all(uv[..., 0] <= WIDTH - 1 - margin)
        and np.all(uv[..., 1] >= margin)
        and np.all(uv[..., 1] <= HEIGHT - 1 - margin)
    )


def test_the_image_size_travels_from_the_scene_to_the_params(edge_params: Path) -> None:
    params = json.loads(edge_params.read_text())
    assert params["image_size"] == {"width": WIDTH, "height": HEIGHT}


def test_workcell_edge_servo_keeps_every_feature_in_view(
    tmp_path: Path,
    edge_params: Path,
    vplan: Vplan,
) -> None:
    default = tmp_path / "default.csv"
    assert vplan("plan", edge_params, "--points", 30, "--out", default).code == 0
    assert not _inside(read_trajectory(default).uv), "the scenario's default plan must leave"

    kept = tmp_path / "kept.csv"
    res = vplan(
        "plan", edge_params, "--points", 30, "--keep-in-view", "auto", "--margin", 20, "--out", kept
    )
    assert res.code == 0, res.err
    assert "the default plan leaves the image" in res.out
    traj = read_trajectory(kept)
    assert _inside(traj.uv, 20.0)
    record = read_model(tmp_path / "kept.plan.json", PlanRecord)
    assert record.searched
    assert record.trajectory == "kept.csv"
    assert record.image.width == WIDTH
    assert record.image.margin_px == 20.0
    assert record.chosen.worst_margin_px >= 20.0 > record.default.worst_margin_px
    assert record.default.worst_margin_px == pytest.approx(
        float(
            np.min(
                [
                    read_trajectory(default).uv[..., 0].min(),
                    WIDTH - 1 - read_trajectory(default).uv[..., 0].max(),
                    read_trajectory(default).uv[..., 1].min(),
                    HEIGHT - 1 - read_trajectory(default).uv[..., 1].max(),
                ]
            )
        ),
        abs=1e-6,
    )

    bag, summary = tmp_path / "run.mcap", tmp_path / "summary.json"
    res = vplan("servo", kept, "--scene", EDGE_SCENE, "--out", bag, "--summary", summary)
    assert res.code == 0, res.err
    assert json.loads(summary.read_text())["converged"]
    seen = read_run_log(bag).features.values.reshape(-1, traj.uv.shape[1], 2)
    assert _inside(seen), "a feature left the image during the servo run"


def test_the_default_plan_in_view_is_written_unchanged(
    tmp_path: Path,
    edge_params: Path,
    vplan: Vplan,
) -> None:
    plain, kept = tmp_path / "plain.csv", tmp_path / "kept.csv"
    assert vplan("plan", edge_params, "--points", 5, "--out", plain).code == 0
    res = vplan("plan", edge_params, "--points", 5, "--keep-in-view", "4000x4000", "--out", kept)
    assert res.code == 0, res.err
    assert "the default plan stays in view" in res.out
    assert list(csv.reader(plain.open())) == list(csv.reader(kept.open()))
    assert not read_model(tmp_path / "kept.plan.json", PlanRecord).searched


@pytest.mark.parametrize(
    ("args", "code", "source", "match"),
    [
        (["--keep-in-view", "1280"], 2, "--keep-in-view", "WIDTHxHEIGHT"),
        (["--keep-in-view", "0x1024"], 2, "--keep-in-view", "> 1 px"),
        (["--margin", "5"], 2, "--margin", "needs --keep-in-view"),
        (["--keep-in-view", "1280x1024", "--margin", "-1"], 2, "--margin", ">= 0"),
        (["--keep-in-view", "1280x1024", "--margin", "600"], 2, "--margin", "leaves nothing"),
        (["--keep-in-view", "1280x1024", "--margin", "400"], 1, "", "observed"),
        (["--keep-in-view", "1000x1024"], 1, "", "px outside"),
    ],
)
def test_bad_input_writes_nothing(
    tmp_path: Path,
    edge_params: Path,
    vplan: Vplan,
    args: list[str],
    code: int,
    source: str,
    match: str,
) -> None:
    out = tmp_path / "t.csv"
    res = vplan("plan", edge_params, "--points", 10, "--out", out, *args)
    assert res.code == code, res.err
    line = res.err.strip()
    assert len(line.splitlines()) == 1, res.err
    assert line.startswith("error: "), res.err
    assert source in line, line
    assert match in line, line
    assert not out.exists()
    assert not (tmp_path / "t.plan.json").exists()
    assert not list(tmp_path.glob(".t*")), "temporary left behind"


def test_auto_needs_a_recorded_image_size(tmp_path: Path, vplan: Vplan) -> None:
    sim = tmp_path / "sim"
    assert vplan("simulate", REPO / "data" / "scenes" / "paper.json", "--out", sim).code == 0
    params = tmp_path / "params.json"
    assert vplan("reconstruct", sim / "features.json", "--out", params).code == 0
    if json.loads(params.read_text()).get("image_size") is not None:
        pytest.skip("the paper scene records an image size")
    res = vplan(
        "plan", params, "--points", 3, "--keep-in-view", "auto", "--out", tmp_path / "t.csv"
    )
    assert res.code == 2
    assert "records no image size" in res.err
