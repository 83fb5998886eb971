"""Run ``vplan`` in-process as a user would, capturing its exit code and output."""

from __future__ import annotations

from collections.abc import Callable, Sequence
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


def assert_clean_failure(
    res: Result, code: int, source: str, outputs: Path | Sequence[Path] = (), match: str = ""
) -> None:
    """Exit ``code`` with one line ``error: SOURCE...`` (holding ``match``) and no traceback.

    None of ``outputs`` exists afterwards, nor a temporary of theirs (``.NAME*``).
    """
    assert res.code == code, (res.code, res.err)
    lines = res.err.strip().splitlines()
    assert len(lines) == 1, res.err
    assert lines[0].startswith(f"error: {source}"), lines[0]
    assert match in lines[0], lines[0]
    assert "Traceback" not in res.err
    for path in [outputs] if isinstance(outputs, Path) else outputs:
        assert not path.exists(), path
        assert not list(path.parent.glob(f".{path.name}*")), "temporary left behind"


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
