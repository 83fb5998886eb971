"""The sweep spec, its grid of cases, one case in process, and the results table (no cluster)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.cli.conftest import PAPER_SCENE, REPO, Vplan
from vplan_cli.errors import InputError
from vplan_cli.io.files import read_model
from vplan_cli.io.scene import Scene, learning_motions
from vplan_cli.sweep.case import Outcome, case_features, case_scene, run_case
from vplan_cli.sweep.runner import chunks, load
from vplan_cli.sweep.spec import SweepSpec
from vplan_cli.sweep.store import COLUMNS, ResultsStore, format_line, parse_line

WORKCELL = REPO / "data" / "scenes" / "workcell.json"


def _number(out: Outcome, key: str) -> float:
    value = out[key]
    assert isinstance(value, int | float), (key, value)
    return float(value)


def _parse(spec: dict[str, object]) -> SweepSpec:
    """A spec as ``vplan sweep`` reads it (from JSON text)."""
    return SweepSpec.model_validate_json(json.dumps(spec))


def _spec(**axes: object) -> SweepSpec:
    return _parse({"scenes": [str(PAPER_SCENE)], "noise_px": [0.0], "seeds": 2, **axes})


def test_the_grid_is_the_product_of_the_axes_seeds_fastest() -> None:
    spec = _spec(
        noise_px=[0.0, 0.5], seeds=[7, 3, 11], centers=["centroid", "paper"], refine=[False, True]
    )
    cases = spec.cases()
    assert spec.case_count() == len(cases) == 2 * 3 * 2 * 2
    assert [c.index for c in cases] == list(range(len(cases)))
    assert [c.seed for c in cases[:6]] == [7, 3, 11, 7, 3, 11]
    assert {(c.noise_px, c.center, c.refine, c.seed) for c in cases} == {
        (n, c, r, s)
        for n in (0.0, 0.5)
        for c in ("centroid", "paper")
        for r in (False, True)
        for s in (7, 3, 11)
    }
    assert _spec(seeds=60).seed_list() == list(range(60))


@pytest.mark.parametrize(
    ("axes", "match"),
    [
        ({"centres": ["paper"]}, "centres"),  # a misspelt axis is an error, not its default
        ({"noise_px": []}, "noise_px"),
        ({"noise_px": [0.1, 0.1]}, "twice"),
        ({"seeds": 0}, "seeds"),
        ({"seeds": []}, "seeds"),
        ({"seeds": [1, 1]}, "twice"),
        ({"centers": ["middle"]}, "centers"),
        ({"jacobian": ["true"]}, "servo: true"),
        ({"servo": True, "jacobian": [{"intrinsics_error": 1.5}]}, "intrinsics_error"),
        ({"learning_rotation_deg": [0.0]}, "learning_rotation_deg"),
        ({"noise_px": [-1.0]}, "noise_px"),
    ],
)
def test_bad_specs_are_bad_input(tmp_path: Path, axes: dict[str, object], match: str) -> None:
    path = tmp_path / "spec.json"
    path.write_text(
        json.dumps({"scenes": [str(PAPER_SCENE)], "noise_px": [0.0], "seeds": 2, **axes})
    )
    with pytest.raises(InputError, match=match) as err:
        load(path)
    assert str(path) in str(err.value)


def test_servo_needs_a_robot_and_scenes_must_exist(tmp_path: Path) -> None:
    scene = json.loads(PAPER_SCENE.read_text())
    del scene["robot"]
    (tmp_path / "norobot.json").write_text(json.dumps(scene))
    path = tmp_path / "spec.json"
    path.write_text(
        json.dumps(
            {"scenes": [str(tmp_path / "norobot.json")], "noise_px": [0], "seeds": 1, "servo": True}
        )
    )
    with pytest.raises(InputError, match="robot"):
        load(path)
    path.write_text(
        json.dumps({"scenes": [str(tmp_path / "missing.json")], "noise_px": [0], "seeds": 1})
    )
    with pytest.raises(InputError, match="no such file"):
        load(path)


def test_a_case_draws_the_noise_that_vplan_simulate_draws(tmp_path: Path, vplan: Vplan) -> None:
    assert (
        vplan("simulate", PAPER_SCENE, "--out", tmp_path, "--noise", "0.3", "--seed", "17").code
        == 0
    )
    written = json.loads((tmp_path / "features.json").read_text())["images"]
    [case] = _spec(noise_px=[0.3], seeds=[17]).cases()
    drawn = case_features(read_model(PAPER_SCENE, Scene), case).model_dump(exclude_none=True)[
        "images"
    ]
    assert drawn == written


@pytest.mark.parametrize("scene_path", [PAPER_SCENE, WORKCELL])
def test_noise_free_plans_are_rigid_and_noisy_ones_are_not(scene_path: Path) -> None:
    """The plan error against the truth: ~0 on exact images (every waypoint a rigid motion)."""
    scene = read_model(scene_path, Scene)
    cases = _parse(
        {
            "scenes": [str(scene_path)],
            "noise_px": [0.0, 0.2],
            "seeds": [1],
            "centers": ["centroid", "paper"],
        }
    ).cases()
    outcomes = [run_case(scene, c) for c in cases]
    for c, out in zip(cases, outcomes, strict=True):
        if c.noise_px == 0.0:
            assert out["status"] == "ok", out
            assert _number(out, "plan_error_max_px") < 1e-6
        elif out["status"] == "ok":
            assert _number(out, "plan_error_max_px") > 1e-3
            assert _number(out, "plan_error_max_px") >= _number(out, "plan_error_rms_px")


def test_learning_axes_rescale_the_scene_motions() -> None:
    scene = read_model(WORKCELL, Scene)
    [case] = _parse(
        {
            "scenes": [str(WORKCELL)],
            "noise_px": [0.0],
            "seeds": 1,
            "learning_translation_m": [0.05],
            "learning_rotation_deg": [10.0],
        }
    ).cases()
    m = learning_motions(case_scene(scene, case))
    assert np.linalg.norm(m.translation) == pytest.approx(0.05)
    assert np.degrees(np.linalg.norm(m.rotation)) == pytest.approx(10.0)
    assert m.rotation2 is not None
    assert np.degrees(np.linalg.norm(m.rotation2)) == pytest.approx(10.0)
    tiny = _parse(
        {"scenes": [str(WORKCELL)], "noise_px": [0.5], "seeds": 1, "learning_translation_m": [1e-6]}
    ).cases()[0]
    out = run_case(scene, tiny)
    assert out["status"] == "refused"
    assert str(out["reason"]).startswith("reconstruct: ")


def test_a_case_that_crashes_is_a_failed_row(monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(*args: object, **kwargs: object) -> None:
        msg = "boom"
        raise RuntimeError(msg)

    monkeypatch.setattr("vplan_cli.core.planning.plan_image_trajectory", broken)
    out = run_case(read_model(PAPER_SCENE, Scene), _spec().cases()[0])
    assert out["status"] == "failed"
    assert out["reason"] == "plan: internal error (RuntimeError: boom)"


def test_chunks_cover_every_case_once_costly_kinds_first() -> None:
    cases = _spec(seeds=100, refine=[False, True]).cases()
    parts = chunks(cases, workers=2)
    assert sorted(c.index for part in parts for c in part) == list(range(len(cases)))
    assert all(len({c.kind for c in part}) == 1 for part in parts)
    assert parts[0][0].refine
    assert max(len(p) for p in parts if p[0].refine) <= 4
    assert len(parts) >= 16  # enough tasks for the progress bar and the load balance


def test_a_torn_last_line_is_dropped_and_a_foreign_table_refused(tmp_path: Path) -> None:
    spec_path = tmp_path / "spec.json"
    spec_path.write_text(json.dumps({"scenes": [str(PAPER_SCENE)], "noise_px": [0.0], "seeds": 3}))
    loaded = load(spec_path)
    out = tmp_path / "out"
    store = ResultsStore.open(out, loaded.manifest, loaded.cases)
    assert not out.exists()  # nothing written before the cluster is there
    store.start()
    row = {
        **{"case": 0, "scene": str(PAPER_SCENE), "noise_px": 0.0, "seed": 0, "center": "centroid"},
        **{
            "refine": False,
            "points": 30,
            "learning_translation_m": 0.17,
            "learning_rotation_deg": 30.0,
        },
        **{"status": "ok", "reason": "", "case_time_s": 0.01},
    }
    store.append([row])
    store.close()
    with (out / "results.csv").open("a") as handle:
        handle.write(format_line({**row, "case": 1, "seed": 1})[:25])  # killed mid-write
    again = ResultsStore.open(out, loaded.manifest, loaded.cases)
    assert [c.index for c in again.pending(loaded.cases)] == [1, 2]
    again.start()
    assert (out / "results.csv").read_text().count("\n") == 2  # header + case 0
    assert parse_line(again.lines[0]).status == "ok"
    (out / "results.csv").write_text(",".join(COLUMNS) + "\n" + format_line({**row, "seed": 5}))
    with pytest.raises(InputError, match="not the spec's case"):
        ResultsStore.open(out, loaded.manifest, loaded.cases)


def test_a_servo_case_with_an_estimated_jacobian_converges_noise_free() -> None:
    """Eq. (46) errors reach the servo; noise-free, the run ends at the desired pose."""
    spec = _parse(
        {
            "scenes": [str(WORKCELL)],
            "noise_px": [0.0],
            "seeds": 1,
            "points": [10],
            "servo": True,
            "jacobian": [{"intrinsics_error": 0.05, "camera_rotation_error_deg": 3.0}],
        }
    )
    [case] = spec.cases()
    out = run_case(read_model(WORKCELL, Scene), case)
    assert out["status"] == "ok", out
    assert out["converged"] is True
    assert out["joints_within_limits"] is True
    assert _number(out, "final_position_error_m") < 1e-4
    assert _number(out, "plan_error_max_px") < 1e-6
