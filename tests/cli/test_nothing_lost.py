"""Nothing lost (issue 9): outputs that are inputs, foreign directories, failed commits.

Every case runs the command in-process and checks that it fails with one line, and that
every file that was there before is byte for byte as it was, with no temporary left.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from tests.cli.conftest import PAPER_SCENE, REPO, Result, Vplan
from tests.io.test_outputs import snapshot, temporaries

WORKCELL = REPO / "data" / "scenes" / "workcell.json"


def tiny_scene() -> dict[str, Any]:
    """The workcell scene at 1/8 resolution (160x128): rendered in a fraction of a second."""
    scene: dict[str, Any] = json.loads(WORKCELL.read_text())
    K = scene["camera"]["K"]
    scene["camera"]["K"] = [[K[0][0] / 8, 0, K[0][2] / 8], [0, K[1][1] / 8, K[1][2] / 8], [0, 0, 1]]
    scene["camera"]["width"], scene["camera"]["height"] = 160, 128
    scene["imaging"] = {**scene.get("imaging", {}), "supersample": 2}
    return scene


def one_line(res: Result, code: int, *fragments: str) -> None:
    assert res.code == code, (res.code, res.err)
    assert res.err.count("\n") == 1, res.err
    assert res.err.startswith("error: "), res.err
    assert "Traceback" not in res.err
    assert TMP not in res.err
    for fragment in fragments:
        assert fragment in res.err, res.err


TMP = ".vplan-"


def test_an_output_that_is_an_input_is_refused(chain: Path, vplan: Vplan) -> None:
    f, p, t = chain / "features.json", chain / "p.json", chain / "t.csv"
    os.link(p, chain / "p_hard.json")
    (chain / "scenes").mkdir()
    scene_as_features = chain / "scenes" / "features.json"
    scene_as_features.write_text(PAPER_SCENE.read_text())
    before = snapshot(chain)
    cases = [
        (("reconstruct", f, "--out", f), "would overwrite the input"),
        (("reconstruct", f, "--out", chain / "." / "features.json"), "the same file"),
        (("plan", p, "--points", 2, "--out", p), "would overwrite"),
        (("plan", p, "--points", 2, "--out", chain / "p_hard.json"), "the same file"),
        (("simulate", scene_as_features, "--out", chain / "scenes"), "would overwrite"),
        (("figures", "-t", t, "--out", chain, "--format", "csv"), "--format"),
    ]
    for args, match in cases:
        one_line(vplan(*args), 2, match)
    assert snapshot(chain) == before
    assert temporaries(chain) == []


def test_servo_refuses_to_overwrite_its_scene_or_its_log(chain: Path, vplan: Vplan) -> None:
    scene = chain / "scene.json"
    scene.write_text(PAPER_SCENE.read_text())
    before = snapshot(chain)
    t = chain / "t.csv"
    base = ("servo", t, "--scene", scene)
    one_line(vplan(*base, "--out", chain / "r.mcap", "--summary", scene), 2, "--summary", "input")
    one_line(vplan(*base, "--out", chain / "r.mcap", "--summary", chain / "r.mcap"), 2, "also")
    one_line(vplan(*base, "--out", chain / "run.json"), 1, "not *.json")
    one_line(vplan(*base, "--out", scene), 1)
    assert snapshot(chain) == before


def test_simulate_keeps_a_foreign_directory_given_as_bag(tmp_path: Path, vplan: Vplan) -> None:
    scene = tmp_path / "tiny.json"
    scene.write_text(json.dumps(tiny_scene()))
    bag = tmp_path / "mine"
    bag.mkdir()
    (bag / "notes.txt").write_text("precious")
    before = snapshot(tmp_path)
    one_line(vplan("simulate", scene, "--out", tmp_path / "sim", "--bag", bag), 1, "not a ROS2 bag")
    assert snapshot(tmp_path) == before
    (tmp_path / "afile").write_text("x")
    res = vplan("simulate", scene, "--out", tmp_path / "afile" / "sim")
    one_line(res, 1, "is a file, not a directory")


def _fail_rename_to(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """The first rename onto ``name`` fails (the roll-back's rename back then works)."""
    real: Callable[..., Any] = os.rename
    failed: list[bool] = []

    def rename(src: Any, dst: Any) -> None:
        if Path(dst).name == name and not failed:
            failed.append(True)
            raise PermissionError(13, "Permission denied", str(dst))
        real(src, dst)

    monkeypatch.setattr(os, "rename", rename)


@pytest.mark.parametrize("unwritable", ["capture.json", "features.json", "desired.png", "cam"])
def test_simulate_over_an_earlier_run_commits_all_or_nothing(
    tmp_path: Path, vplan: Vplan, monkeypatch: pytest.MonkeyPatch, unwritable: str
) -> None:
    scene = tmp_path / "tiny.json"
    data = tiny_scene()
    scene.write_text(json.dumps(data))
    args = ("simulate", scene, "--out", tmp_path / "sim", "--bag", tmp_path / "cam")
    assert vplan(*args).code == 0
    (tmp_path / "sim" / "notes.txt").write_text("mine")
    before = snapshot(tmp_path)
    data["imaging"]["noise_grey"] = 7.0  # every image and the bag differ from the first run
    scene.write_text(json.dumps(data))
    before[scene.name] = scene.read_bytes()
    _fail_rename_to(unwritable, monkeypatch)
    one_line(vplan(*args, "--seed", 3), 1, "Permission denied", "nothing was written")
    monkeypatch.undo()
    assert snapshot(tmp_path) == before
    assert temporaries(tmp_path) == []


def test_servo_with_an_unwritable_summary_leaves_no_log(
    chain: Path, vplan: Vplan, monkeypatch: pytest.MonkeyPatch
) -> None:
    before = snapshot(chain)
    _fail_rename_to("s.json", monkeypatch)
    args = ("servo", chain / "t.csv", "--scene", PAPER_SCENE, "--max-iterations", 50)
    one_line(vplan(*args, "--out", chain / "r", "--summary", chain / "s.json"), 1, "s.json")
    monkeypatch.undo()
    assert snapshot(chain) == before


def test_capture_over_an_earlier_capture_keeps_it_when_the_json_fails(
    tmp_path: Path, vplan: Vplan, monkeypatch: pytest.MonkeyPatch
) -> None:
    scene = tmp_path / "tiny.json"
    scene.write_text(json.dumps(tiny_scene()))
    bag = tmp_path / "cam.bag"
    assert vplan("simulate", scene, "--out", tmp_path / "sim", "--bag", bag).code == 0
    frames = ["--frame", "initial=0", "--frame", "translated=1", "--frame", "desired=3"]
    args = ("capture", bag, "--topic", "/camera/image_raw", *frames, "--out", tmp_path / "cap")
    assert vplan(*args).code == 0
    later = ["--frame", "initial=4", "--frame", "translated=2", "--frame", "desired=1"]
    args2 = ("capture", bag, "--topic", "/camera/image_raw", *later, "--out", tmp_path / "cap")
    before = snapshot(tmp_path)
    _fail_rename_to("capture.json", monkeypatch)
    one_line(vplan(*args2), 1, "capture.json", "nothing was written")
    monkeypatch.undo()
    assert snapshot(tmp_path) == before
    one_line(
        vplan("capture", bag, "--topic", "/camera/image_raw", *frames, "--out", bag), 1, "file"
    )
    assert snapshot(tmp_path) == before
