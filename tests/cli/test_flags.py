"""The core and the pipeline name no command-line flag.

Their remedies and settings are structured, and the CLI words them as flags
(``cli/flags.py``).
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from vplan_cli.cli.flags import REMEDY_FLAGS, SETTING_FLAGS, render
from vplan_cli.cli.main import main
from vplan_cli.errors import REMEDY_TEXT, InputError, Remedy, StageError, VplanError

PACKAGE = Path(__file__).resolve().parents[2] / "vplan_cli"
FLAG = re.compile(r"(?<![\w-])--[a-z][a-z-]+")


def _string_literals(path: Path) -> list[str]:
    """The string constants of a module, docstrings left out."""
    tree = ast.parse(path.read_text())
    docstrings = {
        id(node.body[0].value)
        for node in ast.walk(tree)
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef)
        and node.body
        and isinstance(node.body[0], ast.Expr)
        and isinstance(node.body[0].value, ast.Constant)
    }
    return [
        node.value
        for node in ast.walk(tree)
        if isinstance(node, ast.Constant)
        and isinstance(node.value, str)
        and id(node) not in docstrings
    ]


@pytest.mark.parametrize(
    "module",
    sorted(
        p.relative_to(PACKAGE).as_posix()
        for d in ("core", "pipeline")
        for p in (PACKAGE / d).glob("*.py")
    ),
)
def test_no_message_of_the_library_names_a_flag(module: str) -> None:
    flags = [m for text in _string_literals(PACKAGE / module) for m in FLAG.findall(text)]
    assert flags == [], f"{module} names {flags}"


def test_every_remedy_is_worded_by_the_library_and_by_the_cli() -> None:
    assert set(REMEDY_TEXT) == set(Remedy) == set(REMEDY_FLAGS)
    for remedy in Remedy:
        assert not FLAG.search(REMEDY_TEXT[remedy]), remedy
        assert FLAG.search(REMEDY_FLAGS[remedy]), remedy


def test_the_cli_renders_remedies_and_settings_as_flags() -> None:
    err: VplanError = StageError("refinement did not converge", "f.json", remedy=Remedy.linear)
    assert (
        str(err)
        == "f.json: refinement did not converge; reconstruct with refine=False for the linear result"
    )
    assert render(err) == (
        "f.json: refinement did not converge; run without --refine for the linear result",
        1,
    )
    err = InputError(
        "the estimated camera sees the end-effector behind it", setting="camera_rotation_error_deg"
    )
    assert str(err).startswith("camera_rotation_error_deg: ")
    assert render(err) == (
        "--camera-rotation-error: the estimated camera sees the end-effector behind it",
        2,
    )
    assert all(flag.startswith("--") for flag in SETTING_FLAGS.values())


def test_a_missing_rotation_image_names_the_flags(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import json

    from tests.scenes import fixed_scene

    images = fixed_scene().image_dicts()
    del images["rotated"]
    raw = {
        "images": {
            r: {"points": [{"id": i, "u": u, "v": v} for i, (u, v) in pts.items()]}
            for r, pts in images.items()
        }
    }
    features = tmp_path / "f.json"
    features.write_text(json.dumps(raw))
    with pytest.raises(SystemExit) as exc:
        main(["reconstruct", str(features), "--center", "paper", "--out", str(tmp_path / "p.json")])
    err = capsys.readouterr().err
    assert exc.value.code == 1
    assert err == (
        f"error: {features}: images.rotated: missing; the paper centre needs it; or use --center "
        "centroid, which needs no rotation image\n"
    )


@pytest.mark.parametrize("package", ["core", "pipeline", "plots"])
def test_the_library_raises_only_the_vplan_hierarchy(package: str) -> None:
    builtin = {"ValueError", "TypeError", "RuntimeError", "Exception", "KeyError"}
    bare = [
        f"{path.name}:{node.lineno}"
        for path in sorted((PACKAGE / package).glob("*.py"))
        for node in ast.walk(ast.parse(path.read_text()))
        if isinstance(node, ast.Raise)
        and node.exc is not None
        and isinstance(call := node.exc, ast.Call)
        and isinstance(call.func, ast.Name)
        and call.func.id in builtin
    ]
    assert bare == [], f"bare built-in exceptions raised: {bare}"


COMMANDS = ["simulate", "capture", "extract", "reconstruct", "plan", "servo", "figures", "sweep"]
CONTRACT_USAGE = {
    "simulate": "SCENE",
    "capture": "BAG",
    "extract": "CAPTURE",
    "reconstruct": "FEATURES",
    "plan": "PARAMS",
    "servo": "TRAJ.csv",
    "figures": "[RUNBAG ...]",
    "sweep": "SPEC",
}


def _help(*args: str, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> str:
    monkeypatch.setenv("COLUMNS", "200")
    with pytest.raises(SystemExit) as leave:
        main([*args, "--help"])
    assert leave.value.code == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("command", ["", *COMMANDS])
def test_help_names_values_as_the_contract_does(
    command: str, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """No typer type (``<bool>``, ``<path>``, ``<list[Path]>``) and one usage-line style."""
    text = _help(*([command] if command else []), capsys=capsys, monkeypatch=monkeypatch)
    assert not re.search(r"<\w[^>]*>", text.replace("<role>", "")), text
    assert "list[" not in text
    assert not re.search(r"\{\w+\}", text)
    if command:
        usage = next(line for line in text.splitlines() if "Usage:" in line).split()
        assert usage[1:] == ["vplan", command, "[OPTIONS]", *CONTRACT_USAGE[command].split()]
        for flag in ("--out", "--help"):
            assert flag in text


def test_help_gives_the_contract_names_of_values(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The names of docs/contract.md's command table: ``--out DIR``, ``--noise PX``, ..."""
    simulate = _help("simulate", capsys=capsys, monkeypatch=monkeypatch)
    assert re.search(r"--out +DIR ", simulate)
    assert re.search(r"--noise +PX ", simulate)
    assert re.search(r"--omit-lens +Leave", simulate)  # a flag: no type
    plan = _help("plan", capsys=capsys, monkeypatch=monkeypatch)
    assert re.search(r"--out +TRAJ\.csv ", plan)
    assert re.search(r"--keep-in-view +WxH\|auto ", plan)
    recon = _help("reconstruct", capsys=capsys, monkeypatch=monkeypatch)
    assert re.search(r"--center +centroid\|origin\|paper ", recon)


def test_a_missing_argument_is_named_as_help_names_it(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as leave:
        main(["servo"])
    assert leave.value.code == 2
    assert capsys.readouterr().err.startswith("error: TRAJ.csv: Missing argument")
