"""Issue 7 through the commands.

A plan behind the camera is refused and writes nothing; a refined params file gives the
trajectory a std_px column; the one-line report names the diagnostics; the servo from noisy
learned images converges.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from tests.cli.conftest import PAPER_SCENE, Vplan
from tests.core.test_noise import behind_scene_images
from vplan_cli.io.features import Features, ImageFeatures, Images
from vplan_cli.io.files import write_model

WORKCELL = PAPER_SCENE.parent / "workcell.json"


def test_plan_behind_the_camera_exits_1_and_writes_nothing(tmp_path: Path, vplan: Vplan) -> None:
    images = behind_scene_images()
    write_model(
        tmp_path / "f.json",
        Features(
            images=Images(
                **{
                    role: ImageFeatures.from_arrays(
                        np.array(list(pts)),
                        np.array(list(pts.values())),
                    )
                    for role, pts in images.items()
                }
            )
        ),
    )
    assert (
        vplan(
            "reconstruct", tmp_path / "f.json", "--center", "paper", "--out", tmp_path / "p.json"
        ).code
        == 0
    )
    result = vplan("plan", tmp_path / "p.json", "--points", 30, "--out", tmp_path / "t.csv")
    assert result.code == 1
    assert "behind the camera" in result.err
    assert "paper centre" in result.err
    assert "step " in result.err
    assert "feature 1" in result.err
    assert len(result.err.strip().splitlines()) == 1
    assert not (tmp_path / "t.csv").exists()


def test_noisy_workcell_refined_plan_has_std_and_the_servo_converges(
    tmp_path: Path, vplan: Vplan
) -> None:
    """The issue's case: workcell, 0.5 px, seed 3 used to stall on reference 0."""
    from vplan_cli.io.files import read_model
    from vplan_cli.io.scene import Scene
    from vplan_cli.pipeline import simulate

    features = simulate(read_model(WORKCELL, Scene), 0.5, 3, render=False).features
    write_model(tmp_path / "features.json", features)  # as `vplan simulate`, without renders
    rec = vplan("reconstruct", tmp_path / "features.json", "--refine", "--out", tmp_path / "p.json")
    assert rec.code == 0, rec.err
    assert "noise estimate" in rec.out
    assert "|G01 eigenvalues|" in rec.out
    params = json.loads((tmp_path / "p.json").read_text())
    refinement = params["refinement"]
    assert 0.2 < refinement["noise_estimate_px"] < 0.8
    assert len(refinement["desired_std_px"]) == len(params["ids"])
    assert vplan("plan", tmp_path / "p.json", "--points", 30, "--out", tmp_path / "t.csv").code == 0
    with (tmp_path / "t.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert "std_px" in rows[0]
    assert all(float(r["std_px"]) > 0 for r in rows)
    run = vplan(
        "servo",
        tmp_path / "t.csv",
        "--scene",
        WORKCELL,
        "--out",
        tmp_path / "run.mcap",
        "--summary",
        tmp_path / "s.json",
    )
    assert run.code == 0, run.out + run.err
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["converged"]
    assert summary["first_reference"] >= 1
    assert summary["final_position_error_m"] < 3e-3
    assert "reference_rule" in summary["controller"]
