"""The README's python examples run as printed (in a scratch directory beside the data).

``make typecheck`` also type-checks them (tests/readme_blocks.py).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from tests.readme_blocks import python_blocks

REPO = Path(__file__).resolve().parents[1]


def _section(heading: str = "## Python API") -> str:
    return (REPO / "README.md").read_text().split(heading + "\n", 1)[1].split("\n## ", 1)[0]


def test_the_python_api_example_runs_and_prints_what_the_readme_says(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    blocks = python_blocks(_section())
    assert len(blocks) == 1, "the Python API section has one python block"
    printed = re.search(r"This prints `([^`]*)`", _section())
    assert printed is not None
    (tmp_path / "data").symlink_to(REPO / "data")
    monkeypatch.chdir(tmp_path)
    exec(compile(blocks[0], "README.md (Python API)", "exec"), {"__name__": "__main__"})
    assert capsys.readouterr().out.strip() == printed.group(1)
    assert (tmp_path / "out" / "api" / "params.json").is_file()
    assert (tmp_path / "out" / "api" / "trajectory.csv").is_file()


def test_the_figures_example_runs_and_prints_what_its_comments_say(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The ``## Figures`` block on the 80-point run that ``make figures`` writes (made here).

    Each ``print`` line's comment is what it prints, ``...`` standing for what is left out.
    """
    from vplan_cli import pipeline
    from vplan_cli.io.files import read_model
    from vplan_cli.io.runlog import write_run_log
    from vplan_cli.io.scene import Scene
    from vplan_cli.io.trajectory import write_trajectory

    blocks = python_blocks(_section("## Figures"))
    assert len(blocks) == 1, "the Figures section has one python block"
    comments = [
        line.split("#", 1)[1].strip()
        for line in blocks[0].splitlines()
        if line.startswith("print(")
    ]
    scene = read_model(REPO / "data" / "scenes" / "paper.json", Scene)
    params = pipeline.reconstruct(pipeline.simulate(scene, noise=0.0, seed=0).features)
    trajectory = pipeline.plan(params, points=80)
    runs = tmp_path / "out" / "paper-runs"
    write_trajectory(runs / "trajectory_80.csv", trajectory)
    write_run_log(runs / "run_80.mcap", pipeline.servo(trajectory, scene).record())
    (tmp_path / "data").symlink_to(REPO / "data")
    monkeypatch.chdir(tmp_path)
    capsys.readouterr()
    exec(compile(blocks[0], "README.md (Figures)", "exec"), {"__name__": "__main__"})
    printed = capsys.readouterr().out.strip().splitlines()
    assert len(printed) == len(comments) == 2
    for line, comment in zip(printed, comments, strict=True):
        at = 0
        for piece in (p.strip(" ,") for p in comment.split("...")):
            found = line.find(piece, at)
            assert found >= 0, f"{piece!r} not in {line!r} (after column {at})"
            at = found + len(piece)
    assert (tmp_path / "out" / "py-figures" / "fig2.png").is_file()
