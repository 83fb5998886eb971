"""Run ``vplan`` in-process as a user would, capturing its exit code and output."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

from vplan_cli.cli.main import main

REPO = Path(__file__).resolve().parents[2]
PAPER_SCENE = REPO / "data" / "scenes" / "paper.json"


@dataclass
class Result:
    code: int
    out: str
    err: str


Vplan = Callable[..., Result]
"""The ``vplan`` fixture: ``vplan(*args)`` runs the command line with ``str(arg)`` of each."""


@pytest.fixture
def vplan(capsys: pytest.CaptureFixture[str]) -> Vplan:
    def run(*args: object) -> Result:
        capsys.readouterr()
        try:
            main([str(a) for a in args])
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        else:  # pragma: no cover - main always exits
            code = 0
        captured = capsys.readouterr()
        return Result(code, captured.out, captured.err)

    return run


@pytest.fixture
def chain(tmp_path: Path, vplan: Vplan) -> Path:
    """features.json, p.json (params) and t.csv (3 points) of the paper scene in tmp_path."""
    assert vplan("simulate", PAPER_SCENE, "--out", tmp_path).code == 0
    assert vplan("reconstruct", tmp_path / "features.json", "--out", tmp_path / "p.json").code == 0
    assert vplan("plan", tmp_path / "p.json", "--points", 3, "--out", tmp_path / "t.csv").code == 0
    return tmp_path
