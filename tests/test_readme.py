"""The README's Python API example runs as printed (in a scratch directory beside the data)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _section() -> str:
    return (REPO / "README.md").read_text().split("## Python API", 1)[1].split("\n## ", 1)[0]


def test_the_python_api_example_runs_and_prints_what_the_readme_says(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    blocks = re.findall(r"```python\n(.*?)```", _section(), flags=re.S)
    assert len(blocks) == 1, "the Python API section has one python block"
    printed = re.search(r"This prints `([^`]*)`", _section())
    assert printed is not None
    (tmp_path / "data").symlink_to(REPO / "data")
    monkeypatch.chdir(tmp_path)
    exec(compile(blocks[0], "README.md (Python API)", "exec"), {"__name__": "__main__"})
    assert capsys.readouterr().out.strip() == printed.group(1)
    assert (tmp_path / "out" / "api" / "params.json").is_file()
    assert (tmp_path / "out" / "api" / "trajectory.csv").is_file()
