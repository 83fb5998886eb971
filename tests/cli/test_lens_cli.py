"""Real lenses through the command line: simulate -> reconstruct -> plan -> servo."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from tests.cli.conftest import REPO, Vplan
from vplan_cli.core.lens import Lens
from vplan_cli.errors import InputError
from vplan_cli.io.lens import CameraLens, lens_of_capture

D = [-0.25, 0.03, 0.0, 0.0, 0.0]


@pytest.fixture
def lens_scene_file(tmp_path: Path) -> Path:
    """The workcell scene without its markers, seen through a plumb_bob lens."""
    scene = json.loads((REPO / "data" / "scenes" / "workcell.json").read_text())
    scene.pop("markers")
    scene.pop("imaging", None)
    scene["camera"]["distortion_model"] = "plumb_bob"
    scene["camera"]["D"] = D
    path = tmp_path / "lens_scene.json"
    path.write_text(json.dumps(scene))
    return path


def _uv(path: Path) -> np.ndarray:
    rows = list(csv.DictReader(path.open()))
    return np.array([[float(r["u"]), float(r["v"])] for r in rows])


def test_known_and_estimated_lens_plan_the_same_real_pixels(
    tmp_path: Path, lens_scene_file: Path, vplan: Vplan
) -> None:
    assert vplan("simulate", lens_scene_file, "--out", tmp_path / "a").code == 0
    feats = json.loads((tmp_path / "a" / "features.json").read_text())
    assert feats["camera"]["distortion_model"] == "plumb_bob"
    assert feats["camera"]["D"] == D
    res = vplan("simulate", lens_scene_file, "--out", tmp_path / "b", "--omit-lens")
    assert res.code == 0, res.err
    assert "camera" not in json.loads((tmp_path / "b" / "features.json").read_text())
    for name, extra in (("a", ()), ("b", ("--refine", "--distortion", "k1k2"))):
        params = tmp_path / f"{name}.params.json"
        res = vplan("reconstruct", tmp_path / name / "features.json", "--out", params, *extra)
        assert res.code == 0, res.err
        res = vplan("plan", params, "--points", 8, "--out", tmp_path / f"{name}.csv")
        assert res.code == 0, res.err
    known, estimated = (
        json.loads((tmp_path / "a.params.json").read_text()),
        json.loads((tmp_path / "b.params.json").read_text()),
    )
    assert known["lens_source"] == "features"
    assert estimated["lens_source"] == "estimated"
    np.testing.assert_allclose(estimated["refinement"]["distortion"], D[:2], atol=1e-7)
    assert len(estimated["refinement"]["distortion_std"]) == 2
    a, b = _uv(tmp_path / "a.csv"), _uv(tmp_path / "b.csv")
    assert np.abs(a - b).max() < 1e-6
    # the plan starts on the recorded (distorted) initial image
    first = feats["images"]["initial"]["points"]
    np.testing.assert_allclose(a[: len(first)], [[p["u"], p["v"]] for p in first], atol=1e-8)
    # kept in view: the search runs in ideal pixels, the waypoints come back distorted
    res = vplan(
        "plan",
        tmp_path / "a.params.json",
        "--points",
        8,
        "--out",
        tmp_path / "v.csv",
        "--keep-in-view",
        "1280x1024",
    )
    assert res.code == 0, res.err
    assert np.abs(_uv(tmp_path / "v.csv") - a).max() < 1e-6  # the default plan was in view
    # the servo sees through the lens and follows the plan to the desired image
    res = vplan(
        "servo", tmp_path / "a.csv", "--scene", lens_scene_file, "--out", tmp_path / "run.mcap"
    )
    assert res.code == 0, res.err


def test_distortion_needs_refine_and_no_camera(
    tmp_path: Path, lens_scene_file: Path, vplan: Vplan
) -> None:
    assert vplan("simulate", lens_scene_file, "--out", tmp_path / "a").code == 0
    feats, out = tmp_path / "a" / "features.json", tmp_path / "p.json"
    res = vplan("reconstruct", feats, "--out", out, "--distortion", "k1")
    assert res.code == 2, res.err
    assert res.err.startswith("error: --distortion: the lens terms are estimated by the refinement")
    assert res.err.rstrip().endswith("--refine")
    res = vplan("reconstruct", feats, "--out", out, "--refine", "--distortion", "k1")
    assert res.code == 2
    assert "gives the lens" in res.err
    assert not out.exists()


def test_a_bad_camera_key_is_one_error_line(tmp_path: Path, vplan: Vplan) -> None:
    feats = tmp_path / "f.json"
    pts = {"points": [{"id": i, "u": 1.0 * i, "v": 2.0 * i} for i in range(6)]}
    camera: dict[str, object] = {"K": [[800, 0, 320], [0, 800, 240], [0, 0, 1]]}
    camera["distortion_model"] = "equidistant"
    camera["D"] = [0.1, 0.0, 0.0, 0.0, 0.3]  # equidistant has 4
    images = {"initial": pts, "translated": pts, "desired": pts}
    feats.write_text(json.dumps({"images": images, "camera": camera}))
    res = vplan("reconstruct", feats, "--out", tmp_path / "p.json")
    assert res.code == 1
    assert res.err.count("\n") == 1
    assert "equidistant has 4" in res.err


class _Record:
    def __init__(self, K: list[list[float]], model: str | None, D: list[float] | None) -> None:
        self.K: list[list[float]] | None = K
        self.distortion_model = model
        self.D = D


def test_lens_of_capture_from_camera_info() -> None:
    K = [[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]]
    rec = _Record(K, "plumb_bob", [-0.2, 0.01, 0.0, 0.0, 0.0])
    lens = lens_of_capture({"initial": rec, "desired": rec})
    assert lens == CameraLens(K=K, distortion_model="plumb_bob", D=rec.D or [])
    assert isinstance(lens.lens(), Lens)
    # an uncalibrated camera (K = 0, no D): no lens
    assert lens_of_capture({"initial": _Record([[0.0] * 3] * 3, "", [])}) is None
    assert lens_of_capture({"initial": None}) is None
    with pytest.raises(InputError, match="different lenses"):
        lens_of_capture({"initial": rec, "desired": _Record(K, "plumb_bob", [-0.3])})
    with pytest.raises(InputError, match="not supported"):
        lens_of_capture({"initial": _Record(K, "kannala_brandt", [0.1])})
