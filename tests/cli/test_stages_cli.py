"""simulate -> reconstruct -> plan through the command line, and every kind of bad input."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.cli.conftest import PAPER_SCENE, Vplan, assert_clean_failure

ROLES = ("initial", "translated", "rotated", "desired", "rotated2")


@pytest.fixture
def features(tmp_path: Path, vplan: Vplan) -> Path:
    res = vplan("simulate", PAPER_SCENE, "--out", tmp_path / "sim")
    assert res.code == 0, res.err
    return tmp_path / "sim" / "features.json"


def test_chain_on_the_paper_scene(tmp_path: Path, features: Path, vplan: Vplan) -> None:
    data = json.loads(features.read_text())
    assert set(data["images"]) == set(ROLES)
    assert [p["id"] for p in data["images"]["initial"]["points"]] == list(range(1, 9))
    params = tmp_path / "params.json"
    res = vplan("reconstruct", features, "--out", params)
    assert res.code == 0, res.err
    assert json.loads(params.read_text())["center"] == "centroid"
    traj = tmp_path / "traj.csv"
    res = vplan("plan", params, "--points", 60, "--out", traj)
    assert res.code == 0, res.err
    rows = list(csv.DictReader(traj.open()))
    assert list(rows[0])[:5] == ["step", "sigma", "id", "u", "v"]
    assert len(rows) == 62 * 8
    steps = sorted({int(r["step"]) for r in rows})
    assert steps == list(range(62))
    for r in rows:
        assert float(r["sigma"]) == pytest.approx(int(r["step"]) / 61)
    first = {int(r["id"]): (float(r["u"]), float(r["v"])) for r in rows if r["step"] == "0"}
    last = {int(r["id"]): (float(r["u"]), float(r["v"])) for r in rows if r["step"] == "61"}
    for role, end in (("initial", first), ("desired", last)):
        for p in data["images"][role]["points"]:
            assert end[p["id"]] == pytest.approx((p["u"], p["v"]), abs=1e-9)


@pytest.mark.parametrize("center", ["centroid", "paper", "origin"])
def test_every_centre_and_the_direct_plan(
    tmp_path: Path, features: Path, vplan: Vplan, center: str
) -> None:
    params = tmp_path / "params.json"
    assert vplan("reconstruct", features, "--out", params, "--center", center).code == 0
    traj = tmp_path / "direct.csv"
    assert vplan("plan", params, "--points", 0, "--out", traj).code == 0
    assert len(list(csv.DictReader(traj.open()))) == 2 * 8


def test_noise_is_seeded(tmp_path: Path, vplan: Vplan) -> None:
    a, b, c = (tmp_path / n for n in "abc")
    vplan("simulate", PAPER_SCENE, "--out", a, "--noise", 0.5, "--seed", 3)
    vplan("simulate", PAPER_SCENE, "--out", b, "--noise", 0.5, "--seed", 3)
    vplan("simulate", PAPER_SCENE, "--out", c)
    fa, fb, fc = (json.loads((d / "features.json").read_text()) for d in (a, b, c))
    assert fa == fb
    ua = np.array([p["u"] for p in fa["images"]["initial"]["points"]])
    uc = np.array([p["u"] for p in fc["images"]["initial"]["points"]])
    assert 0.1 < np.std(ua - uc) < 1.5


Edit = Callable[[dict[str, Any]], object]
"""Edits a features file's JSON in place, or returns the whole new text (a str)."""


def _features_with(features: Path, tmp_path: Path, edit: Edit) -> Path:
    data = json.loads(features.read_text())
    edited = edit(data)
    path = tmp_path / "bad.json"
    path.write_text(edited if isinstance(edited, str) else json.dumps(data))
    return path


def _drop_ids(keep: int) -> Edit:
    def edit(d: dict[str, Any]) -> None:
        for img in d["images"].values():
            img["points"] = img["points"][:keep]

    return edit


def _same_as_initial(role: str) -> Edit:
    def edit(d: dict[str, Any]) -> None:
        d["images"][role] = d["images"]["initial"]

    return edit


BAD_FEATURES: dict[str, tuple[Edit, str]] = {
    "not json": (lambda d: "{not json", "not valid JSON"),
    "NaN": (
        lambda d: json.dumps(d).replace(str(d["images"]["desired"]["points"][2]["u"]), "NaN", 1),
        "non-finite",
    ),
    "Infinity": (
        lambda d: json.dumps(d).replace(
            str(d["images"]["desired"]["points"][2]["v"]), "-Infinity", 1
        ),
        "non-finite",
    ),
    "string u": (
        lambda d: d["images"]["initial"]["points"][0].update(u="12px"),
        "images.initial.points.0.u",
    ),
    "missing v": (
        lambda d: d["images"]["translated"]["points"][1].pop("v"),
        "images.translated.points.1.v",
    ),
    "missing image": (lambda d: d["images"].pop("desired"), "images.desired"),
    "negative id": (
        lambda d: d["images"]["initial"]["points"][0].update(id=-1),
        "images.initial.points.0.id",
    ),
    "duplicate id": (lambda d: d["images"]["initial"]["points"][1].update(id=1), "duplicate id 1"),
    "mismatched ids": (
        lambda d: d["images"]["desired"]["points"][3].update(id=42),
        "images.desired: ids [4] missing",
    ),
    "five points": (_drop_ids(5), "need at least 6"),
    "no translation": (_same_as_initial("translated"), "translated:"),
    "no rotation": (_same_as_initial("rotated"), "rotated:"),
}


@pytest.mark.parametrize("case", sorted(BAD_FEATURES))
def test_bad_features_fail_cleanly(tmp_path: Path, features: Path, vplan: Vplan, case: str) -> None:
    edit, match = BAD_FEATURES[case]
    bad = _features_with(features, tmp_path, edit)
    out = tmp_path / "params.json"
    res = vplan("reconstruct", bad, "--out", out, "--center", "paper")
    assert_clean_failure(res, 1, str(bad), out, match)


def test_coplanar_features_fail_cleanly(tmp_path: Path, vplan: Vplan) -> None:
    scene = json.loads(PAPER_SCENE.read_text())
    for f in scene["features"]:
        f["position"][2] = 0.0
        f["position"][0] += 0.01 * f["id"]  # keep eight distinct points on the plane z = 0
    path = tmp_path / "flat.json"
    path.write_text(json.dumps(scene))
    assert vplan("simulate", path, "--out", tmp_path / "sim").code == 0
    out = tmp_path / "params.json"
    res = vplan("reconstruct", tmp_path / "sim" / "features.json", "--out", out)
    assert_clean_failure(res, 1, str(tmp_path / "sim" / "features.json"), out, "coplanar")


def test_missing_and_unreadable_inputs(tmp_path: Path, vplan: Vplan) -> None:
    out = tmp_path / "p.json"
    assert_clean_failure(
        vplan("reconstruct", tmp_path / "nope.json", "--out", out),
        1,
        str(tmp_path / "nope.json"),
        out,
        "no such file",
    )
    assert_clean_failure(
        vplan("reconstruct", tmp_path, "--out", out), 1, str(tmp_path), out, "directory"
    )
    traj = tmp_path / "t.csv"
    assert_clean_failure(
        vplan("plan", tmp_path / "nope.json", "--points", 3, "--out", traj),
        1,
        str(tmp_path / "nope.json"),
        traj,
    )


def test_bad_params_fail_cleanly(tmp_path: Path, features: Path, vplan: Vplan) -> None:
    params = tmp_path / "params.json"
    assert vplan("reconstruct", features, "--out", params).code == 0
    data = json.loads(params.read_text())
    data["G01"][1] = [1.0, 2.0]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    traj = tmp_path / "t.csv"
    assert_clean_failure(
        vplan("plan", bad, "--points", 3, "--out", traj), 1, str(bad), traj, "G01.1"
    )
    data = json.loads(params.read_text())
    data["initial_depths"] = data["initial_depths"][:-1]
    bad.write_text(json.dumps(data))
    assert_clean_failure(
        vplan("plan", bad, "--points", 3, "--out", traj), 1, str(bad), traj, "initial_depths"
    )


@pytest.mark.parametrize(
    ("args", "option"),
    [
        (["plan", "{params}", "--points", "-1", "--out", "{out}"], "--points"),
        (["plan", "{params}", "--points", "x", "--out", "{out}"], "--points"),
        (["reconstruct", "{features}", "--out", "{out}", "--center", "middle"], "--center"),
        (["simulate", str(PAPER_SCENE), "--out", "{out}", "--noise", "-2"], "--noise"),
        (["plan", "{params}", "--points", "3"], "--out"),
    ],
)
def test_bad_usage_exits_2(
    tmp_path: Path, features: Path, vplan: Vplan, args: list[str], option: str
) -> None:
    params = tmp_path / "params.json"
    vplan("reconstruct", features, "--out", params)
    out = tmp_path / "out.csv"
    argv = [a.format(params=params, features=features, out=out) for a in args]
    res = vplan(*argv)
    assert res.code == 2, res.err
    assert len(res.err.strip().splitlines()) == 1, res.err
    assert res.err.startswith("error: "), res.err
    assert option in res.err
    assert not out.exists()


def test_reconstruct_and_plan_import_no_heavy_module(tmp_path: Path, features: Path) -> None:
    code = (
        "import sys; from vplan_cli.cli.main import main\n"
        f"for argv in (['reconstruct', {str(features)!r}, '--out', {str(tmp_path / 'p.json')!r}],"
        f" ['plan', {str(tmp_path / 'p.json')!r}, '--points', '5', '--out', {str(tmp_path / 't.csv')!r}]):\n"
        "    try: main(argv)\n"
        "    except SystemExit as e: assert e.code == 0, e.code\n"
        "heavy = sorted(m for m in ('roboticstoolbox', 'cv2', 'matplotlib', 'rosbags', 'spatialmath') if m in sys.modules)\n"
        "print('HEAVY=' + ','.join(heavy))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert res.stdout.strip().splitlines()[-1] == "HEAVY=", f"heavy modules imported: {res.stdout}"


def test_version_help_and_unknown_command(vplan: Vplan) -> None:
    from vplan_cli import __version__

    res = vplan("--version")
    assert (res.code, res.out.strip()) == (0, __version__)
    res = vplan("--help")
    assert res.code == 0
    for command in ("simulate", "capture", "extract", "reconstruct", "plan", "servo", "figures"):
        assert command in res.out
    res = vplan("bogus")
    assert res.code == 2
    assert res.err.startswith("error: ")
    assert len(res.err.strip().splitlines()) == 1


def test_absurd_pixel_values_are_bad_input(tmp_path: Path, features: Path, vplan: Vplan) -> None:
    data = json.loads(features.read_text())
    data["images"]["desired"]["points"][0]["u"] = 1e300
    bad = tmp_path / "huge.json"
    bad.write_text(json.dumps(data))
    out = tmp_path / "p.json"
    assert_clean_failure(
        vplan("reconstruct", bad, "--out", out), 1, str(bad), out, "images.desired.points.0.u"
    )


def test_an_unexpected_failure_is_still_one_line(
    tmp_path: Path, features: Path, vplan: Vplan, monkeypatch: pytest.MonkeyPatch
) -> None:
    import vplan_cli.core.reconstruction as rec

    def broken(*args: object, **kwargs: object) -> None:
        msg = "simulated bug"
        raise ZeroDivisionError(msg)

    monkeypatch.setattr(rec, "reconstruct", broken)
    monkeypatch.delenv("VPLAN_DEBUG", raising=False)
    out = tmp_path / "p.json"
    res = vplan("reconstruct", features, "--out", out)
    assert res.code == 1
    assert res.err.strip() == (
        "error: internal error (ZeroDivisionError: simulated bug); set VPLAN_DEBUG=1 for the "
        "traceback and please report it"
    )
    assert not out.exists()
