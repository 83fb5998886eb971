"""Scene validation: each bad field is named."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from vplan_cli.errors import InputError
from vplan_cli.io.files import read_model
from vplan_cli.io.scene import Scene

PAPER = Path(__file__).resolve().parents[2] / "data" / "scenes" / "paper.json"


def _edited(tmp_path: Path, edit: Callable[[dict[str, Any]], object]) -> Path:
    data = json.loads(PAPER.read_text())
    edit(data)
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(data))
    return path


def test_paper_scene_matches_the_paper() -> None:
    scene = read_model(PAPER, Scene)
    assert scene.camera.K == [[800, 100, 200], [0, 800, 200], [0, 0, 1]]
    assert [f.position for f in scene.features][2] == [0.08, 0.08, 0.08]
    assert scene.initial_pose.translation == pytest.approx([0.0203, -0.15, 0.8636], abs=1e-3)
    assert scene.desired_pose.translation == pytest.approx([0.3936, -0.7112, 0.0568])


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (
            lambda d: d["desired_pose"].update(
                rotation=[
                    [-0.1194, -0.4845, -0.8666],
                    [0.3010, 0.8141, -0.4966],
                    [0.9461, -0.3201, 0.0486],
                ]
            ),
            "desired_pose.rotation|desired_pose: .*orthonormalise",
        ),
        (lambda d: d["camera"].update(K=[[800, 0, 200], [1, 800, 200], [0, 0, 1]]), "camera.K"),
        (lambda d: d["camera"].update(K=[[-800, 0, 200], [0, 800, 200], [0, 0, 1]]), "camera.K"),
        (lambda d: d["features"][1].update(id=1), "duplicate feature ids"),
        (lambda d: d["learning"]["rotation"].update(axis=[0, 0, 0]), "learning.rotation.axis"),
        (lambda d: d["features"][0].update(position=[0, 0]), "features.0.position"),
        (lambda d: d.pop("camera"), "camera"),
    ],
)
def test_bad_scene_fields_are_named(
    tmp_path: Path, edit: Callable[[dict[str, Any]], object], match: str
) -> None:
    path = _edited(tmp_path, edit)
    with pytest.raises(InputError, match=match) as info:
        read_model(path, Scene)
    assert info.value.source == str(path)
