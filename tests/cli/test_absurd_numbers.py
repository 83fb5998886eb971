"""Absurd numbers, nonsense and unclear messages of issue 9: each one line naming the culprit."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from tests.cli.conftest import PAPER_SCENE, Vplan
from tests.cli.test_nothing_lost import one_line
from tests.io.test_outputs import snapshot


def _set(doc: Any, path: str, value: Any) -> Any:
    doc = json.loads(json.dumps(doc))
    *parents, last = path.split(".")
    node = doc
    for part in parents:
        node = node[int(part)] if part.isdigit() else node[part]
    node[int(last) if last.isdigit() else last] = value
    return doc


SCENE = json.loads(PAPER_SCENE.read_text())

SCENE_CASES = [
    ("camera.K.0.0", 1e300, "K"),
    ("learning.rotation.angle_deg", 1e300, "angle_deg"),
    ("camera.width", 100000, "camera.width"),
    ("learning.translation.0", 1e6, "learning.translation"),
    ("camera.K.0.2", "12.5", "valid number"),
    ("features.0.id", 2.0, "valid integer"),
]


@pytest.mark.parametrize(("path", "value", "fragment"), SCENE_CASES)
def test_absurd_scene_numbers(
    tmp_path: Path, vplan: Vplan, path: str, value: Any, fragment: str
) -> None:
    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps(_set(SCENE, path, value)))
    one_line(vplan("simulate", scene, "--out", tmp_path / "o"), 1, fragment)
    assert not (tmp_path / "o").exists()


def test_blur_and_options_of_simulate(tmp_path: Path, vplan: Vplan) -> None:
    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps({**SCENE, "imaging": {"blur_px": 1e4}}))
    one_line(vplan("simulate", scene, "--out", tmp_path / "o"), 1, "blur_px")
    one_line(vplan("simulate", PAPER_SCENE, "--out", tmp_path / "o", "--seed", -1), 2, "--seed")
    one_line(
        vplan("simulate", PAPER_SCENE, "--out", tmp_path / "o", "--noise", 1e300), 2, "--noise"
    )
    assert not (tmp_path / "o").exists()


def _params_cases() -> list[tuple[Callable[[dict[str, Any]], Any], str]]:
    return [
        (lambda d: _set(d, "normalisation", [[1, 0, 0], [0, 0, 0], [0, 0, 1]]), "normalisation"),
        (lambda d: _set(d, "G01", [[0, 0, 0], [0, 0, 0], [0, 0, 0]]), "G01"),
        (lambda d: _set(d, "G01.0.0", 1e300), "G01"),
        (lambda d: _set(d, "ids.1", d["ids"][0]), "duplicate ids"),
    ]


def test_absurd_params_and_points(chain: Path, vplan: Vplan) -> None:
    good = json.loads((chain / "p.json").read_text())
    out = chain / "new.csv"
    for mutate, fragment in _params_cases():
        bad = chain / "bad.json"
        bad.write_text(json.dumps(mutate(good)))
        one_line(vplan("plan", bad, "--points", 3, "--out", out), 1, fragment)
    for points in ("99999999999999999999", "10000000"):
        one_line(vplan("plan", chain / "p.json", "--points", points, "--out", out), 2, "--points")
    assert not out.exists()


def test_one_outlier_is_named(chain: Path, vplan: Vplan) -> None:
    data = json.loads((chain / "features.json").read_text())
    data["images"]["translated"]["points"][3]["u"] = 5e6
    bad = chain / "outlier.json"
    bad.write_text(json.dumps(data))
    one_line(vplan("reconstruct", bad, "--out", chain / "x.json"), 1, "feature 4", "outlier")


def _cell(line: str, column: int, text: str) -> str:
    fields = line.split(",")
    fields[column] = text
    return ",".join(fields)


def _csv(chain: Path, edit: Callable[[list[str]], list[str]]) -> Path:
    lines = (chain / "t.csv").read_text().splitlines()
    path = chain / "edited.csv"
    path.write_text("\n".join(edit(lines)) + "\n")
    return path


def test_trajectories_that_are_not_plans(chain: Path, vplan: Vplan) -> None:
    n = 8
    servo = ("--scene", PAPER_SCENE, "--out", chain / "r.mcap")
    cases: list[tuple[Callable[[list[str]], list[str]], str]] = [
        (lambda lines: lines[: 1 + 4 * n], "cut off"),  # the last step is missing
        (lambda lines: lines[: 1 + n], "one step only"),
        (lambda lines: [lines[0], _cell(lines[1], 3, "1e300"), *lines[2:]], "beyond"),
        (lambda lines: [lines[0], lines[1].replace("0,", "0.0,", 1), *lines[2:]], "integer"),
    ]
    before = snapshot(chain)
    for edit, fragment in cases:
        one_line(vplan("servo", _csv(chain, edit), *servo), 1, fragment)
    bom = _csv(chain, lambda lines: ["\ufeff" + lines[0], *lines[1:]])
    res = vplan("figures", "-t", bom, "--out", chain / "figs", "--dpi", 10)
    assert res.code == 0, res.err  # a UTF-8 BOM is not part of the first column's name
    assert snapshot(chain).keys() - before.keys() >= {"figs", "edited.csv"}


def test_servo_options_out_of_their_bounds(chain: Path, vplan: Vplan) -> None:
    base = ("servo", chain / "t.csv", "--scene", PAPER_SCENE, "--out", chain / "r.mcap")
    cases = [
        (("--final-threshold", "1e9"), "--final-threshold"),
        (("--inverse", "pinv", "--damping", "5"), "--damping"),
        (("--jacobian", "estimated", "--camera-translation-error", "1e300"), "translation"),
        (("--max-iterations", "100000000000"), "--max-iterations"),
    ]
    for extra, fragment in cases:
        one_line(vplan(*base, *extra), 2, fragment)
    one_line(vplan("figures", "-t", chain / "t.csv", "--out", chain / "f", "--dpi", 100000), 2)
    assert not (chain / "r.mcap").exists()


def test_usage_texts(vplan: Vplan) -> None:
    res = vplan()
    assert res.code == 0
    assert "error" not in res.err
    assert "Usage: vplan" in res.out
    for command, arg in [
        ("simulate", "SCENE"),
        ("reconstruct", "FEATURES"),
        ("plan", "PARAMS"),
        ("servo", "TRAJ.csv"),
        ("capture", "BAG"),
        ("extract", "CAPTURE"),
        ("figures", "[RUNBAG ...]"),
        ("sweep", "SPEC"),
    ]:
        res = vplan(command, "--help")
        assert f"vplan {command} [OPTIONS] {arg}" in res.out, res.out
        assert "<list[str]>" not in res.out
