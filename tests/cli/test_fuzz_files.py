"""Property-based fuzzing of every file model through the command that reads it (issue 9).

A valid file is mutated at a random place (a value replaced by a random JSON value: huge,
negative, non-finite-looking, a string of a number, null, a list, an object; or a key
removed), and the command run in-process. Either the mutation is still a valid file (exit 0,
the output written) or the command fails with exit 1 or 2 and exactly one line
``error: ...``: no traceback, no internal error, nothing written, no temporary left.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.cli.conftest import PAPER_SCENE
from tests.cli.test_nothing_lost import tiny_scene
from tests.io.test_outputs import temporaries
from vplan_cli.cli.main import main

FUZZ = settings(
    max_examples=int(os.environ.get("VPLAN_FUZZ_EXAMPLES", "8")),
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

numbers = st.one_of(
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=False, allow_infinity=False),
    st.sampled_from([0, -1, 1e300, -1e300, 1e-300, 2**31, 2**63, 0.5]),
)
values = st.one_of(
    numbers,
    numbers.map(str),
    st.none(),
    st.booleans(),
    st.text(max_size=5),
    st.lists(numbers, max_size=4),
    st.dictionaries(st.text(max_size=3), numbers, max_size=2),
)


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every path to a value in a JSON tree."""
    found = [prefix] if prefix else []
    if isinstance(node, dict):
        for key, child in node.items():
            found += _paths(child, (*prefix, key))
    elif isinstance(node, list):
        for k, child in enumerate(node):
            found += _paths(child, (*prefix, k))
    return found


@st.composite
def mutated(draw: st.DrawFn, doc: Any) -> Any:
    """``doc`` with one value replaced, or one key or item removed."""
    doc = json.loads(json.dumps(doc))
    path = draw(st.sampled_from(_paths(doc)))
    parent = doc
    for part in path[:-1]:
        parent = parent[part]
    if draw(st.booleans()) and isinstance(parent, dict | list):
        del parent[path[-1]]
    else:
        parent[path[-1]] = draw(values)
    return doc


def run(*args: object) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            main([str(a) for a in args])
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
    return code, err.getvalue()


def check(code: int, err: str, output: Path) -> None:
    assert code in (0, 1, 2), (code, err)
    assert "Traceback" not in err, err
    assert "internal error" not in err, err
    if code == 0:
        assert output.exists(), err
    else:
        lines = [line for line in err.splitlines() if not line.startswith("warning: ")]
        assert len(lines) == 1, err
        assert lines[0].startswith("error: "), err
        assert not output.exists(), err
    assert temporaries(output.parent) == [], err


@pytest.fixture(scope="module")
def valid(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One valid file of each kind."""
    root = tmp_path_factory.mktemp("valid")
    assert run("simulate", PAPER_SCENE, "--out", root)[0] == 0
    assert run("reconstruct", root / "features.json", "--out", root / "p.json")[0] == 0
    assert run("plan", root / "p.json", "--points", 2, "--out", root / "t.csv")[0] == 0
    tiny = root / "tiny"
    tiny.mkdir()
    (tiny / "scene.json").write_text(json.dumps(tiny_scene()))
    assert run("simulate", tiny / "scene.json", "--out", tiny)[0] == 0
    return {
        "root": root,
        "scene": json.loads(PAPER_SCENE.read_text()),
        "features": json.loads((root / "features.json").read_text()),
        "params": json.loads((root / "p.json").read_text()),
        "capture": json.loads((tiny / "capture.json").read_text()),
        "csv": (root / "t.csv").read_text().splitlines(),
    }


def _fuzz(
    tmp_path: Path, name: str, doc: Any, command: Callable[[Path, Path], tuple[object, ...]]
) -> None:
    work = tmp_path / "work"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir()
    src = work / name
    src.write_text(json.dumps(doc))
    out = work / "out" / "result"
    code, err = run(*command(src, out))
    check(code, err, out)


@FUZZ
@given(data=st.data())
def test_fuzzed_scene(tmp_path: Path, valid: dict[str, Any], data: st.DataObject) -> None:
    doc = data.draw(mutated(valid["scene"]))
    _fuzz(tmp_path, "scene.json", doc, lambda s, o: ("simulate", s, "--out", o))


@FUZZ
@given(data=st.data())
def test_fuzzed_features(tmp_path: Path, valid: dict[str, Any], data: st.DataObject) -> None:
    doc = data.draw(mutated(valid["features"]))
    _fuzz(tmp_path, "f.json", doc, lambda s, o: ("reconstruct", s, "--out", o))


@FUZZ
@given(data=st.data())
def test_fuzzed_params(tmp_path: Path, valid: dict[str, Any], data: st.DataObject) -> None:
    doc = data.draw(mutated(valid["params"]))
    _fuzz(tmp_path, "p.json", doc, lambda s, o: ("plan", s, "--points", 3, "--out", o))


@FUZZ
@given(data=st.data())
def test_fuzzed_capture(tmp_path: Path, valid: dict[str, Any], data: st.DataObject) -> None:
    doc = data.draw(mutated(valid["capture"]))
    tiny = valid["root"] / "tiny"
    for png in tiny.glob("*.png"):
        (tmp_path / png.name).write_bytes(png.read_bytes())
    src = tmp_path / "capture.json"
    src.write_text(json.dumps(doc))
    out = tmp_path / "out" / "f.json"
    code, err = run("extract", src, "--out", out, "--allow-missing")
    check(code, err, out)


@FUZZ
@given(
    data=st.data(),
    cell=st.one_of(numbers.map(str), st.sampled_from(["", "nan", "0.0", "\ufeff1", "1e309"])),
)
def test_fuzzed_trajectory(
    tmp_path: Path, valid: dict[str, Any], data: st.DataObject, cell: str
) -> None:
    lines = list(valid["csv"])
    row = data.draw(st.integers(0, len(lines) - 1))
    fields = lines[row].split(",")
    fields[data.draw(st.integers(0, len(fields) - 1))] = cell
    lines[row] = ",".join(fields)
    if data.draw(st.booleans()):
        del lines[data.draw(st.integers(0, len(lines) - 1))]
    src = tmp_path / "t.csv"
    src.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    shutil.rmtree(out, ignore_errors=True)
    code, err = run("figures", "-t", src, "--out", out, "--dpi", 10)
    check(code, err, out / "t_planned.png")
