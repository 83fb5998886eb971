"""The README's ```python blocks: test_readme runs them, ``make typecheck`` type-checks them.

Run: ``python -m tests.readme_blocks DIR`` writes them to ``DIR/readme_block_K.py`` (K from 1,
in the README's order), for ``mypy DIR`` (a user's mypy --strict must accept the examples).
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def python_blocks(text: str) -> list[str]:
    """The bodies of the ```python fenced blocks of a Markdown text, in order."""
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def write_blocks(out: Path) -> list[Path]:
    """Write the README's python blocks to ``out`` (made if missing; earlier blocks replaced)."""
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("readme_block_*.py"):
        old.unlink()
    paths = []
    for k, block in enumerate(python_blocks(README.read_text()), start=1):
        path = out / f"readme_block_{k}.py"
        path.write_text(block)
        paths.append(path)
    return paths


if __name__ == "__main__":
    for path in write_blocks(Path(sys.argv[1])):
        print(path)
