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


def _goal_scene() -> dict[str, Any]:
    """The goal's camera (4 cm tags imaged as at 1.3 m, 3 grey levels), its sensor cropped.

    The workcell's focal length scaled by 0.95/1.3 (benchmarks/bench_recording.py), and a
    640x400 window of its 1280x1024 sensor that holds every tag (the principal point moved
    by the window's offset): the same pixels as the goal's, a quarter of the area to render.
    """
    scene: dict[str, Any] = json.loads(WORKCELL.read_text())
    K = scene["camera"]["K"]
    f = 0.95 / 1.3
    scene["camera"]["K"] = [
        [K[0][0] * f, 0, K[0][2] - 300],
        [0, K[1][1] * f, K[1][2] - 280],
        [0, 0, 1],
    ]
    scene["camera"]["width"], scene["camera"]["height"] = 640, 400
    scene["markers"]["size_m"] = 0.04
    scene["imaging"]["noise_grey"] = 3.0
    scene["learning"].pop("rotation2", None)
    return scene


def test_every_role_of_a_recording_is_within_the_goal_of_the_exact_projections(
    tmp_path: Path,
) -> None:
    """Simulate --bag (4 Hz, holds of 1 s: 5 frames each), capture --still, extract.

    Goal (issue 8): every role within 0.02 px RMS of the exact projections. Measured for
    this recording: 0.0063..0.0138 px per role (seeds 0 and 1), one frame alone 0.01..0.02;
    the detector's own bias is 0.002..0.006 px and the renderer's fixed sampling pattern
    (supersample 8, the same in every frame of a hold) about as much again
    (``benchmarks/bench_recording.py --decompose``). Before the edge refinement read its
    levels at the cells' middles the worst role of the goal's recording was 0.022 px.
    """
    scene = tmp_path / "goal.json"
    scene.write_text(json.dumps(_goal_scene()))
    roles = "initial,translated,rotated,desired"
    for args in (
        ["simulate", scene, "--out", tmp_path / "sim", "--bag", tmp_path / "rec.bag",
         "--fps", "4", "--hold", "1.0", "--move", "0.5"],
        ["capture", tmp_path / "rec.bag", "--topic", IMAGE_TOPIC, "--camera-info",
         CAMERA_INFO_TOPIC, "--still", roles, "--min-still", "0.8", "--out", tmp_path / "cap"],
        ["extract", tmp_path / "cap" / "capture.json", "--out", tmp_path / "f.json"],
    ):  # fmt: skip
        with pytest.raises(SystemExit) as exc:
            main([str(a) for a in args])
        assert exc.value.code == 0, args
    got = json.loads((tmp_path / "f.json").read_text())["images"]
    truth = json.loads((tmp_path / "sim" / "features.json").read_text())["images"]
    for role in roles.split(","):
        assert got[role]["frames"] == 5
        exact = {p["id"]: (p["u"], p["v"]) for p in truth[role]["points"]}
        assert len(got[role]["points"]) == len(exact) == 8
        e = np.array([np.subtract((p["u"], p["v"]), exact[p["id"]]) for p in got[role]["points"]])
        assert np.sqrt(np.mean(np.sum(e**2, axis=1))) < 0.02, role


def _hold_frames(
    sim: Path, roles: list[str], per_role: int, period_ns: int
) -> list[tuple[str, np.ndarray, int]]:
    """Each role's rendered image repeated ``per_role`` times: (role, image, stamp)."""
    out = []
    for k, role in enumerate(r for r in roles for _ in range(per_role)):
        out.append((role, imread(sim / f"{role}.png"), 10**18 + period_ns * k))
    return out


def test_a_camera_roi_that_moves_within_a_hold_is_averaged_in_full_sensor_pixels(
    vplan: Vplan, recording: Path, tmp_path: Path
) -> None:
    """In every hold the camera's ROI becomes a crop at (16, 8); the first frame still settles.

    The first frame is 0.2 px off (under the tracker's 0.25 px). One segment per hold, every frame's ROI recorded; the settling frame trimmed with a
    warning; the centres those of the full frames (the crop's centres plus its offsets).
    """
    import cv2

    from vplan_cli.io.imagebag import Frame, write_image_bag

    sim = recording / "sim"
    roles = ["initial", "translated", "desired"]
    frames = []
    for k, (_, image, stamp) in enumerate(_hold_frames(sim, roles, 5, int(0.25e9))):
        if k % 5 == 0:
            shift = np.array([[1.0, 0.0, 0.2], [0.0, 1.0, 0.0]])
            image = cv2.warpAffine(image, shift, image.shape[::-1], borderMode=cv2.BORDER_REPLICATE)
        crop = k % 5 >= 3
        frames.append(
            Frame(
                image=image[8:, 16:] if crop else image,
                stamp_ns=stamp,
                sensor_size=(512, 410),
                roi_offset=(16, 8) if crop else (0, 0),
            )
        )
    bag = tmp_path / "roi.bag"
    write_image_bag(bag, frames, "ros1")
    cap = tmp_path / "cap"
    result = vplan(
        "capture", bag, "--topic", IMAGE_TOPIC, "--camera-info", CAMERA_INFO_TOPIC,
        "--still", ",".join(roles), "--min-still", "0.9", "--out", cap,
    )  # fmt: skip
    assert result.code == 0, result.err
    entries = json.loads((cap / "capture.json").read_text())["images"]
    for role in roles:
        rois = entries[role]["segment"]["frame_rois"]
        assert [(r["x_offset"], r["y_offset"], r["width"]) for r in rois] == [(0, 0, 512)] * 3 + [
            (16, 8, 496)
        ] * 2
    result = vplan("extract", cap / "capture.json", "--out", tmp_path / "f.json")
    assert result.code == 0, result.err
    for role in roles:
        first = entries[role]["segment"]["frames"][0]
        assert f"images.{role}: 1 of 5 frames of the segment left out" in result.err
        assert f"(still moving?): {first}" in result.err
    assert vplan("extract", sim / "capture.json", "--out", tmp_path / "one.json").code == 0
    got = json.loads((tmp_path / "f.json").read_text())["images"]
    one = json.loads((tmp_path / "one.json").read_text())["images"]
    for role in roles:
        assert got[role]["frames"] == 5
        a = np.array([(p["u"], p["v"]) for p in got[role]["points"]])
        b = np.array([(p["u"], p["v"]) for p in one[role]["points"]])
        assert np.abs(a - b).max() < 1e-6  # the crop's detections are the full frame's


def test_a_camera_that_changes_within_a_hold_splits_it_and_the_error_says_where(
    vplan: Vplan, recording: Path, tmp_path: Path
) -> None:
    """The intrinsics change in the middle of the second hold.

    Its frames are not averaged together; the two halves are two segments, so 4 for 3
    roles: exit 1, one line naming the bag, the topic and the time of the change.
    """
    from vplan_cli.io.imagebag import Frame, write_image_bag

    sim = recording / "sim"
    roles = ["initial", "translated", "desired"]
    K = np.array([[580.0, 0, 256], [0, 580.0, 205], [0, 0, 1]])
    zoomed = K * np.array([[1.01], [1.01], [1.0]])
    frames = [
        Frame(image=image, stamp_ns=stamp, sensor_size=(512, 410), K=zoomed if k >= 6 else K)
        for k, (_, image, stamp) in enumerate(_hold_frames(sim, roles, 4, int(0.25e9)))
    ]
    bag = tmp_path / "zoom.bag"
    write_image_bag(bag, frames, "ros1")
    result = vplan(
        "capture", bag, "--topic", IMAGE_TOPIC, "--camera-info", CAMERA_INFO_TOPIC,
        "--still", ",".join(roles), "--min-still", "0.2", "--out", tmp_path / "cap",
    )  # fmt: skip
    assert result.code == 1, result
    assert result.err.count("\n") == 1
    assert result.err.startswith(f"error: {bag}: 4 still segments on {IMAGE_TOPIC}")
    assert "found: 0.00-0.75 s, 1.00-1.25 s, 1.50-1.75 s, 2.00-2.75 s" in result.err
    assert "at 1.50 s (message 6): the camera changed" in result.err
    assert not (tmp_path / "cap").exists()
