"""simulate --bag --fps (a continuous recording), capture --still, extract over segments."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.cli.conftest import REPO, Vplan
from tests.images import imread
from vplan_cli.cli.main import main
from vplan_cli.io.imagebag import CAMERA_INFO_TOPIC, IMAGE_TOPIC

WORKCELL = REPO / "data" / "scenes" / "workcell.json"


def _tiny_scene() -> dict[str, Any]:
    """The workcell scene at 0.4 of its resolution (512x410), supersample 4: quick renders."""
    scene: dict[str, Any] = json.loads(WORKCELL.read_text())
    K = scene["camera"]["K"]
    f = 0.4
    scene["camera"]["K"] = [[K[0][0] * f, 0, K[0][2] * f], [0, K[1][1] * f, K[1][2] * f], [0, 0, 1]]
    scene["camera"]["width"], scene["camera"]["height"] = 512, 410
    scene["imaging"]["supersample"] = 4
    scene["learning"].pop("rotation2", None)
    return scene


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("rec")
    scene = root / "tiny.json"
    scene.write_text(json.dumps(_tiny_scene()))
    args = ["simulate", scene, "--out", root / "sim", "--bag", root / "rec.bag"]
    with pytest.raises(SystemExit) as exc:  # main() always ends in sys.exit
        main([str(a) for a in [*args, "--fps", "4", "--hold", "0.75", "--move", "0.5"]])
    assert exc.value.code == 0
    return root


def test_still_segments_become_the_roles_and_extract_averages_them(
    vplan: Vplan, recording: Path, tmp_path: Path
) -> None:
    roles = "initial,translated,rotated,desired"
    result = vplan(
        "capture", recording / "rec.bag", "--topic", IMAGE_TOPIC, "--camera-info",
        CAMERA_INFO_TOPIC, "--still", roles, "--min-still", "0.7", "--out", tmp_path / "cap",
    )  # fmt: skip
    assert result.code == 0, result.err
    cap = json.loads((tmp_path / "cap" / "capture.json").read_text())
    starts = []
    for role in roles.split(","):
        seg = cap["images"][role]["segment"]
        assert seg["frame_count"] == 4 == len(seg["frames"])  # 0.75 s at 4 Hz
        assert all((tmp_path / "cap" / f).is_file() for f in seg["frames"])
        assert cap["images"][role]["camera"]["K"] is not None  # CameraInfo kept for the lens
        starts.append(seg["start_s"])
    assert starts == pytest.approx([0.0, 1.25, 2.5, 3.75])
    result = vplan("extract", tmp_path / "cap" / "capture.json", "--out", tmp_path / "f.json")
    assert result.code == 0, result.err
    got = json.loads((tmp_path / "f.json").read_text())["images"]
    truth = json.loads((recording / "sim" / "features.json").read_text())["images"]
    errors = []
    for role in roles.split(","):
        assert got[role]["frames"] == 4
        exact = {p["id"]: (p["u"], p["v"]) for p in truth[role]["points"]}
        errors += [np.subtract((p["u"], p["v"]), exact[p["id"]]) for p in got[role]["points"]]
    rms = float(np.sqrt(np.mean(np.sum(np.square(errors), axis=1))))
    assert rms < 0.05  # measured 0.03 px (4 frames, 1.5 grey levels, cells of 2.5 px)


def test_a_segment_count_that_differs_from_the_roles_lists_the_segments(
    vplan: Vplan, recording: Path, tmp_path: Path
) -> None:
    """Two holds of 1 s (2 Hz) for three roles: exit 1, the segments listed, nothing written."""
    from vplan_cli.io.imagebag import Frame, write_image_bag

    sim = recording / "sim"
    frames = [
        Frame(
            image=imread(sim / f"{role}.png"),
            stamp_ns=10**18 + int(0.5e9) * k,
            sensor_size=(512, 410),
        )
        for k, role in enumerate(["initial"] * 3 + ["translated"] * 3)
    ]
    bag = tmp_path / "two.bag"
    write_image_bag(bag, frames, "ros1")
    result = vplan(
        "capture", bag, "--topic", IMAGE_TOPIC, "--still", "initial,translated,desired",
        "--out", tmp_path / "cap",
    )  # fmt: skip
    assert result.code == 1, result
    assert result.err.count("\n") == 1
    assert result.err.startswith(f"error: {bag}: 2 still segments")
    assert "found: 0.00-1.00 s, 1.50-2.50 s" in result.err
    assert not (tmp_path / "cap").exists()


def test_still_and_frame_options_are_checked(vplan: Vplan, recording: Path, tmp_path: Path) -> None:
    bag = recording / "rec.bag"
    base = ["capture", bag, "--topic", IMAGE_TOPIC, "--out", tmp_path / "c"]
    for extra, fragment in [
        (["--still", "initial,translated"], "need desired"),
        (["--still", "initial,initial,translated,desired"], "twice"),
        (["--still", "initial,middle"], "unknown role 'middle'"),
        (["--still", "initial,translated,desired", "--frame", "initial=0"], "not both"),
        ([], "--frame"),
        (["--still", "initial,translated,desired", "--min-still", "0"], "--min-still"),
    ]:
        result = vplan(*base, *extra)
        assert result.code == 2, (extra, result)
        assert fragment in result.err, (extra, result.err)
    result = vplan("simulate", WORKCELL, "--out", tmp_path / "s", "--fps", "10")
    assert result.code == 2
    assert "--fps: needs --bag" in result.err
