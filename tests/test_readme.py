"""The README's Python API example runs as printed (in a scratch directory beside the data)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _python_api_block() -> str:
    text = (REPO / "README.md").read_text()
    section = text.split("## Python API", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 1, "the Python API section has one python block"
    return blocks[0]


def test_the_python_api_example_runs_and_prints_what_the_readme_says(tmp_path: Path) -> None:
    (tmp_path / "data").symlink_to(REPO / "data")
    script = tmp_path / "example.py"
    script.write_text(_python_api_block())
    res = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, check=False
    )
    assert res.returncode == 0, res.stderr
    section = (REPO / "README.md").read_text().split("## Python API", 1)[1]
    printed = re.search(r"This prints `([^`]*)`", section)
    assert printed is not None
    assert res.stdout.strip() == printed.group(1)
    assert (tmp_path / "out" / "api" / "params.json").is_file()
    assert (tmp_path / "out" / "api" / "trajectory.csv").is_file()
