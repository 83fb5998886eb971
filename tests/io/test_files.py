"""Atomic writes: all or nothing, with the usual file permissions."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from vplan_cli.errors import InputError
from vplan_cli.io.files import atomic_output, read_model, write_model
from vplan_cli.io.trajectory import TrajectoryRow


def test_written_files_get_the_umask_permissions(tmp_path: Path) -> None:
    path = tmp_path / "row.json"
    write_model(path, TrajectoryRow(step=0, sigma=0.0, id=1, u=1.0, v=2.0))
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~mask
    assert read_model(path, TrajectoryRow).u == 1.0


def test_a_failed_write_leaves_nothing(tmp_path: Path) -> None:
    path = tmp_path / "out.txt"
    path.write_text("old")

    def fail_while_writing() -> None:
        with atomic_output(path) as handle:
            handle.write("partial")
            msg = "boom"
            raise RuntimeError(msg)

    with pytest.raises(RuntimeError, match="boom"):
        fail_while_writing()
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]


@pytest.mark.parametrize(
    ("text", "match"), [("[1, 2", "not valid JSON"), ('{"step": NaN}', "non-finite")]
)
def test_bad_json_is_named(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "x.json"
    path.write_text(text)
    with pytest.raises(InputError, match=match):
        read_model(path, TrajectoryRow)
