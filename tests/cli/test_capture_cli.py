"""vplan simulate (image path), capture and extract as a user runs them; every bad input fails cleanly.

A half-resolution copy of the workcell scene (640x512, same view) keeps these quick; the
full 1280x1024 scene runs in test_workcell_chain.py.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from tests.cli.conftest import REPO, Result, Vplan
from tests.images import imread
from vplan_cli.cli.main import main
from vplan_cli.io.imagebag import CAMERA_INFO_TOPIC, IMAGE_TOPIC, Frame, write_image_bag

WORKCELL = REPO / "data" / "scenes" / "workcell.json"
PAPER = REPO / "data" / "scenes" / "paper.json"
FRAMES = ["--frame", "initial=0", "--frame", "translated=1", "--frame", "desired=3"]


def _small_scene() -> dict[str, Any]:
    scene: dict[str, Any] = json.loads(WORKCELL.read_text())
    K = scene["camera"]["K"]
    scene["camera"]["K"] = [[K[0][0] / 2, 0, K[0][2] / 2], [0, K[1][1] / 2, K[1][2] / 2], [0, 0, 1]]
    scene["camera"]["width"], scene["camera"]["height"] = 640, 512
    return scene


def _quiet(*args: object) -> None:
    with pytest.raises(SystemExit) as exc:  # main() always ends in sys.exit
        main([str(a) for a in args])
    assert exc.value.code == 0, f"vplan {args} failed"


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A simulated run of the small scene: DIR with features.json, images, capture.json, bag."""
    root = tmp_path_factory.mktemp("small")
    scene = root / "small.json"
    scene.write_text(json.dumps(_small_scene()))
    _quiet("simulate", scene, "--out", root / "sim", "--bag", root / "cam.bag")
    return root


def _features(path: Path) -> dict[str, dict[int, np.ndarray]]:
    raw = json.loads(path.read_text())["images"]
    return {
        r: {p["id"]: np.array([p["u"], p["v"]]) for p in img["points"]} for r, img in raw.items()
    }


def _one_line_error(result: Result, code: int, *fragments: str) -> None:
    assert result.code == code, result
    assert result.err.startswith("error: "), result.err
    assert result.err.count("\n") == 1, result.err
    for fragment in fragments:
        assert fragment in result.err, result.err


def test_simulate_renders_scenes_with_markers_and_records_the_bag(small: Path) -> None:
    sim = small / "sim"
    capture = json.loads((sim / "capture.json").read_text())
    assert set(capture["images"]) == {"initial", "translated", "rotated", "desired", "rotated2"}
    assert capture["source"]["kind"] == "simulation"
    assert capture["source"]["storage"] == "ros1"
    assert len(capture["images"]["rotated"]["joints"]) == 6
    for role, entry in capture["images"].items():
        image = imread(sim / entry["file"])
        assert image.shape == (512, 640), role
        assert image.dtype == np.uint8, role
    assert (small / "cam.bag").is_file()


def test_simulate_keeps_the_analytic_paper_scene_analytic(vplan: Vplan, tmp_path: Path) -> None:
    result = vplan("simulate", PAPER, "--out", tmp_path / "p")
    assert result.code == 0
    assert sorted(p.name for p in (tmp_path / "p").iterdir()) == ["features.json"]
    result = vplan("simulate", PAPER, "--out", tmp_path / "q", "--bag", tmp_path / "q.bag")
    _one_line_error(result, 1, "--bag: scene 'paper' has no markers")
    assert not (tmp_path / "q").exists()
    assert not (tmp_path / "q.bag").exists()


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda s: s["learning"].update(translation=[0, 1.5, 0]), "'translated' is out of reach"),
        (
            lambda s: s["robot"].update(q_initial=[0, 0, 0, 0, 0.5, 0]),
            "q_initial puts the end-effector",
        ),
        (lambda s: s["camera"].pop("width"), "camera.width and camera.height are needed"),
        (
            lambda s: s["markers"]["tags"][0].update(up=s["markers"]["tags"][0]["normal"]),
            "parallel to normal",
        ),
    ],
)
def test_simulate_refuses_scenes_it_cannot_render(
    vplan: Vplan, tmp_path: Path, edit: Any, message: str
) -> None:
    scene = _small_scene()
    edit(scene)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(scene))
    result = vplan("simulate", path, "--out", tmp_path / "out", "--bag", tmp_path / "b.bag")
    _one_line_error(result, 1, str(path), message)
    assert not (tmp_path / "out").exists()
    assert not (tmp_path / "b.bag").exists()


def test_capture_then_extract_gives_the_simulated_features(
    vplan: Vplan, small: Path, tmp_path: Path
) -> None:
    result = vplan(
        "capture",
        small / "cam.bag",
        "--topic",
        IMAGE_TOPIC,
        *FRAMES,
        "--frame",
        "rotated=@4.2",
        "--out",
        tmp_path,
    )
    assert result.code == 0, result.err
    assert "rotated=#2 @4.000s" in result.out
    result = vplan("extract", tmp_path / "capture.json", "--out", tmp_path / "f.json")
    assert result.code == 0, result.err
    got, truth = _features(tmp_path / "f.json"), _features(small / "sim" / "features.json")
    assert set(got) == {"initial", "translated", "rotated", "desired"}
    errors = [got[r][i] - truth[r][i] for r in got for i in truth[r]]
    assert np.sqrt(np.mean(np.sum(np.square(errors), axis=1))) < 0.1  # measured 0.01-0.02 px


def test_roi_offsets_from_camera_info_are_added_back(
    vplan: Vplan, small: Path, tmp_path: Path
) -> None:
    sim = small / "sim"
    roles = ("initial", "translated", "desired")
    x0, y0, w, h = 64, 48, 560, 420
    frames = [
        Frame(
            image=imread(sim / f"{role}.png")[y0 : y0 + h, x0 : x0 + w],
            stamp_ns=10**18 + k * 10**9,
            sensor_size=(640, 512),
            roi_offset=(x0, y0),
        )
        for k, role in enumerate(roles)
    ]
    write_image_bag(tmp_path / "roi", frames, "sqlite3")
    spec = ["--frame", "initial=0", "--frame", "translated=1", "--frame", "desired=2"]
    assert (
        vplan(
            "capture",
            tmp_path / "roi",
            "--topic",
            IMAGE_TOPIC,
            "--camera-info",
            CAMERA_INFO_TOPIC,
            *spec,
            "--out",
            tmp_path / "c",
        ).code
        == 0
    )
    assert (
        vplan("extract", tmp_path / "c" / "capture.json", "--out", tmp_path / "roi.json").code == 0
    )
    assert vplan("extract", sim / "capture.json", "--out", tmp_path / "full.json").code == 0
    roi, full = _features(tmp_path / "roi.json"), _features(tmp_path / "full.json")
    for role in roles:
        for i, uv in full[role].items():
            assert np.allclose(roi[role][i], uv, atol=1e-3), (role, i)
    # without the CameraInfo the points stay in ROI pixels
    assert (
        vplan(
            "capture", tmp_path / "roi", "--topic", IMAGE_TOPIC, *spec, "--out", tmp_path / "n"
        ).code
        == 0
    )
    assert vplan("extract", tmp_path / "n" / "capture.json", "--out", tmp_path / "n.json").code == 0
    assert np.allclose(
        _features(tmp_path / "n.json")["initial"][0] + [x0, y0], full["initial"][0], atol=1e-3
    )


def test_capture_reads_compressed_images_by_time(vplan: Vplan, small: Path, tmp_path: Path) -> None:
    frames = ["--frame", "initial=@0", "--frame", "translated=@1.9", "--frame", "desired=@6.3"]
    result = vplan(
        "capture",
        small / "cam.bag",
        "--topic",
        "/camera/image_raw/compressed",
        *frames,
        "--out",
        tmp_path,
    )
    assert result.code == 0, result.err
    capture = json.loads((tmp_path / "capture.json").read_text())
    assert [capture["images"][r]["index"] for r in ("initial", "translated", "desired")] == [
        0,
        1,
        3,
    ]
    assert capture["images"]["initial"]["encoding"] == "png"
    assert capture["source"]["message_type"] == "sensor_msgs/msg/CompressedImage"


@pytest.mark.parametrize(
    ("args", "code", "fragments"),
    [
        (
            ["--topic", "/nope", *FRAMES],
            1,
            [
                "cam.bag: --topic: no topic '/nope' in bag; topics in bag: /camera/camera_info (sensor_msgs/msg/CameraInfo)"
            ],
        ),
        (
            ["--topic", IMAGE_TOPIC, "--camera-info", "/i", *FRAMES],
            1,
            ["--camera-info: no topic '/i'"],
        ),
        (
            ["--topic", IMAGE_TOPIC, *FRAMES[:4], "--frame", "desired=5"],
            1,
            ["cam.bag: --frame desired=5: index out of range", "has 5 messages (0..4)"],
        ),
        (
            ["--topic", IMAGE_TOPIC, *FRAMES[:4], "--frame", "desired=@60"],
            1,
            ["cam.bag: --frame desired=@60: after the end of the bag (8.000 s)"],
        ),
        (["--topic", IMAGE_TOPIC, *FRAMES[:4]], 2, ["--frame: need frames for desired"]),
        (
            ["--topic", IMAGE_TOPIC, *FRAMES, "--frame", "initial=2"],
            2,
            ["--frame: role 'initial' given twice"],
        ),
        (
            ["--topic", IMAGE_TOPIC, *FRAMES, "--frame", "middle=2"],
            2,
            ["--frame: unknown role 'middle'"],
        ),
        (
            ["--topic", IMAGE_TOPIC, *FRAMES, "--frame", "rotated"],
            2,
            ["--frame: expected ROLE=SPEC"],
        ),
        (
            ["--topic", IMAGE_TOPIC, *FRAMES, "--frame", "rotated=two"],
            2,
            ["--frame: rotated: expected a 0-based message index"],
        ),
        (
            ["--topic", CAMERA_INFO_TOPIC, *FRAMES],
            1,
            ["has type sensor_msgs/msg/CameraInfo, expected sensor_msgs/msg/Image"],
        ),
    ],
)
def test_capture_fails_cleanly(
    vplan: Vplan, small: Path, tmp_path: Path, args: list[str], code: int, fragments: list[str]
) -> None:
    result = vplan("capture", small / "cam.bag", *args, "--out", tmp_path / "out")
    _one_line_error(result, code, *fragments)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("content", [b"", b"#ROSBAG V2.0\n" + b"\x01" * 64, b"\x89PNG garbage"])
def test_corrupt_or_missing_bags_are_one_line_errors(
    vplan: Vplan, tmp_path: Path, content: bytes
) -> None:
    bag = tmp_path / "bad.bag"
    bag.write_bytes(content)
    _one_line_error(
        vplan("capture", bag, "--topic", IMAGE_TOPIC, *FRAMES, "--out", tmp_path / "o"),
        1,
        f"{bag}: cannot read bag",
    )
    _one_line_error(
        vplan(
            "capture", tmp_path / "none", "--topic", IMAGE_TOPIC, *FRAMES, "--out", tmp_path / "o"
        ),
        1,
        "no such file",
    )
    assert not (tmp_path / "o").exists()


def _capture_with_a_tag_hidden(small: Path, tmp_path: Path) -> Path:
    """A copy of the simulated capture where tag 5 is painted over in the desired image."""
    sim = small / "sim"
    for item in sim.iterdir():
        if item.suffix in (".png", ".json"):
            (tmp_path / item.name).write_bytes(item.read_bytes())
    truth = _features(sim / "features.json")["desired"][5]
    image = imread(tmp_path / "desired.png")
    u, v = np.round(truth).astype(int)
    image[v - 12 : v + 12, u - 12 : u + 12] = 110
    cv2.imwrite(str(tmp_path / "desired.png"), image)
    return tmp_path / "capture.json"


def test_extract_names_the_image_and_the_ids_missing(
    vplan: Vplan, small: Path, tmp_path: Path
) -> None:
    capture = _capture_with_a_tag_hidden(small, tmp_path)
    result = vplan("extract", capture, "--out", tmp_path / "f.json")
    _one_line_error(
        result, 1, str(capture), "desired.png (desired) lacks ids [5]", "--allow-missing"
    )
    assert not (tmp_path / "f.json").exists()
    result = vplan("extract", capture, "--out", tmp_path / "f.json", "--allow-missing")
    assert result.code == 0
    assert "warning:" in result.err
    assert "dropped tags [5]" in result.err
    got = _features(tmp_path / "f.json")
    assert all(sorted(points) == [0, 1, 2, 3, 4, 6, 7] for points in got.values())


def test_extract_fails_cleanly_on_bad_captures(vplan: Vplan, small: Path, tmp_path: Path) -> None:
    capture = _capture_with_a_tag_hidden(small, tmp_path)
    (tmp_path / "rotated.png").unlink()
    _one_line_error(
        vplan("extract", capture, "--out", tmp_path / "f.json"),
        1,
        "images.rotated: image file rotated.png not found",
    )
    cv2.imwrite(str(tmp_path / "rotated.png"), np.full((512, 640), 110, np.uint8))
    _one_line_error(
        vplan("extract", capture, "--out", tmp_path / "f.json"),
        1,
        "images.rotated (rotated.png): no AprilTag 36h11 tag found",
    )
    _one_line_error(
        vplan("extract", tmp_path / "nothing.json", "--out", tmp_path / "f.json"), 1, "no such file"
    )
    assert not (tmp_path / "f.json").exists()


def test_bag_storage_options_are_checked(vplan: Vplan, tmp_path: Path) -> None:
    result = vplan("simulate", WORKCELL, "--out", tmp_path / "a", "--bag-storage", "mcap")
    _one_line_error(result, 2, "--bag-storage: needs --bag")
    result = vplan(
        "simulate",
        WORKCELL,
        "--out",
        tmp_path / "a",
        "--bag",
        tmp_path / "a.bag",
        "--bag-storage",
        "sqlite3",
    )
    _one_line_error(
        result, 1, "--bag-storage: sqlite3 is a ROS2 storage; a *.bag path is a ROS1 bag"
    )
    assert not (tmp_path / "a").exists()


def test_tags_out_of_the_image_are_warned_about_then_named_by_extract(
    vplan: Vplan, tmp_path: Path
) -> None:
    scene = _small_scene()
    scene["camera"]["width"] = 400  # the right-hand tags leave the sensor
    path = tmp_path / "narrow.json"
    path.write_text(json.dumps(scene))
    result = vplan("simulate", path, "--out", tmp_path / "sim")
    assert result.code == 0
    assert "warning: " in result.err
    assert "is not wholly inside the 400x512 image" in result.err
    result = vplan("extract", tmp_path / "sim" / "capture.json", "--out", tmp_path / "f.json")
    _one_line_error(result, 1, "lacks ids")
