"""The trajectory CSV: round trip and every malformed file named by line and column."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vplan_cli.errors import InputError
from vplan_cli.io.trajectory import Trajectory, read_trajectory, write_trajectory


def _traj(steps: int = 4, n: int = 6) -> Trajectory:
    rng = np.random.default_rng(0)
    sigmas = np.arange(steps) / (steps - 1)
    return Trajectory(
        sigmas=sigmas,
        ids=np.arange(3, 3 + n),
        uv=rng.normal(size=(steps, n, 2)) * 300,
        depths=1 + rng.random((steps, n)),
    )


def test_round_trip_is_exact(tmp_path: Path) -> None:
    traj = _traj()
    write_trajectory(tmp_path / "t.csv", traj)
    back = read_trajectory(tmp_path / "t.csv")
    np.testing.assert_array_equal(back.uv, traj.uv)
    np.testing.assert_array_equal(back.sigmas, traj.sigmas)
    np.testing.assert_array_equal(back.ids, traj.ids)
    assert back.depths is not None
    np.testing.assert_array_equal(back.depths, traj.depths)


def test_rows_in_any_order_and_extra_columns(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    path.write_text(
        "v,u,id,sigma,step,note\n2,1,7,1.0,1,x\n4,3,7,0.0,0,y\n"
        + "".join(f"0,0,{i},{s}.0,{s},z\n" for i in range(8, 13) for s in (0, 1))
    )
    traj = read_trajectory(path)
    assert traj.depths is None
    np.testing.assert_array_equal(traj.uv[:, 0], [[3, 4], [1, 2]])


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "empty file"),
        ("step,sigma,id,u\n0,0,1,2\n", "missing column"),
        ("step,sigma,id,u,v\n", "no rows"),
        ("step,sigma,id,u,v\n0,0,1,2,nan\n", "line 2: v: not a finite number"),
        ("step,sigma,id,u,v\n0,0,1,2,x\n", "line 2: v: not a number"),
        ("step,sigma,id,u,v\n0,0,1,2\n", "line 2: 4 fields"),
        ("step,sigma,id,u,v\n0,0,1,2,3\n2,1,1,2,3\n", "step: must run"),
        ("step,sigma,id,u,v\n0,0,1,2,3\n1,1,2,2,3\n", "same"),
        ("step,sigma,id,u,v\n0,0,1,2,3\n0,0.5,2,2,3\n1,1,1,2,3\n1,1,2,2,3\n", "sigma: differs"),
        ("step,sigma,id,u,v\n0,1,1,2,3\n1,0,1,2,3\n", "sigma: must rise"),
    ],
)
def test_malformed_files_are_named(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "t.csv"
    path.write_text(text)
    with pytest.raises(InputError, match=match) as info:
        read_trajectory(path)
    assert info.value.source == str(path)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file"):
        read_trajectory(tmp_path / "none.csv")
