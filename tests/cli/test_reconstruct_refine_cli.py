"""``vplan reconstruct --refine`` through the command line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.cli.conftest import PAPER_SCENE, Vplan
from vplan_cli.core import refinement


@pytest.fixture
def noisy_features(tmp_path: Path, vplan: Vplan) -> Path:
    res = vplan(
        "simulate", PAPER_SCENE, "--out", tmp_path / "sim", "--noise", "0.01", "--seed", "1"
    )
    assert res.code == 0, res.err
    return tmp_path / "sim" / "features.json"


def test_refine_records_the_report_and_plans(
    tmp_path: Path, noisy_features: Path, vplan: Vplan
) -> None:
    params, linear = tmp_path / "params.json", tmp_path / "linear.json"
    res = vplan("reconstruct", noisy_features, "--out", params, "--center", "centroid", "--refine")
    assert res.code == 0, res.err
    assert "refined: RMS" in res.out
    data = json.loads(params.read_text())
    assert data["refined"] is True
    report = data["refinement"]
    assert report["final_rms_px"] < report["initial_rms_px"]
    assert report["final_rms_px"] < 0.03  # sigma 0.01 px: the 2-D RMS of the ML fit is ~sigma
    assert set(report["roles"]) == {"initial", "translated", "rotated", "desired", "rotated2"}
    K = json.loads(PAPER_SCENE.read_text())["camera"]["K"]
    np.testing.assert_allclose(report["intrinsics"], K, atol=10.0)
    assert vplan("plan", params, "--points", 10, "--out", tmp_path / "t.csv").code == 0
    assert vplan("reconstruct", noisy_features, "--out", linear).code == 0
    plain = json.loads(linear.read_text())
    assert plain["refined"] is False
    assert plain.get("refinement") is None


def test_refinement_that_does_not_converge_fails_cleanly(
    tmp_path: Path,
    noisy_features: Path,
    vplan: Vplan,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(refinement, "MAX_EVALUATIONS", 1)
    out = tmp_path / "params.json"
    res = vplan("reconstruct", noisy_features, "--out", out, "--refine")
    assert res.code == 1
    assert res.err.count("\n") == 1
    assert res.err.startswith(f"error: {noisy_features}: refinement did not converge")
    assert "without --refine" in res.err
    assert not out.exists()
