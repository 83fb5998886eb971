"""Image bags: write and read back in every format and message type; every bad input fails cleanly."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vplan_cli.errors import InputError
from vplan_cli.io.bags import BagStorage
from vplan_cli.io.imagebag import (
    CAMERA_INFO_TOPIC,
    COMPRESSED_TOPIC,
    IMAGE_TOPIC,
    Frame,
    FrameSpec,
    read_bag_frames,
    storage_for,
    write_image_bag,
)

K = np.array([[500.0, 2.0, 320.0], [0.0, 510.0, 240.0], [0.0, 0.0, 1.0]])
START = 1_600_000_000 * 10**9


def _frames(colour: bool = False, rgb: bool = False, count: int = 4) -> list[Frame]:
    rng = np.random.default_rng(7)
    shape = (60, 80, 3) if colour else (60, 80)
    return [
        Frame(
            image=rng.integers(0, 256, shape, dtype=np.uint8),
            stamp_ns=START + k * 500_000_000,
            sensor_size=(640, 480),
            roi_offset=(100 + k, 40 + 2 * k),
            K=K,
            colour_encoding="rgb8" if rgb else "bgr8",
        )
        for k in range(count)
    ]


def _bag(
    tmp_path: Path, storage: BagStorage, frames: list[Frame], compressed_format: str = "png"
) -> Path:
    path = tmp_path / ("cam.bag" if storage == "ros1" else "cam")
    write_image_bag(path, frames, storage, compressed_format=compressed_format)
    return path


SPECS = {"initial": FrameSpec.parse("2"), "desired": FrameSpec.parse("@0.8")}


@pytest.mark.parametrize("storage", ["ros1", "mcap", "sqlite3"])
@pytest.mark.parametrize("topic", [IMAGE_TOPIC, COMPRESSED_TOPIC])
def test_frames_come_back_exactly_with_their_roi(
    tmp_path: Path, storage: BagStorage, topic: str
) -> None:
    frames = _frames()
    path = _bag(tmp_path, storage, frames)
    calls: list[tuple[int, int]] = []
    read = read_bag_frames(path, topic, SPECS, CAMERA_INFO_TOPIC, lambda d, t: calls.append((d, t)))
    assert read.storage == storage
    assert read.message_count == 4
    assert read.message_type.endswith("CompressedImage" if "compressed" in topic else "/Image")
    got = read.frames["initial"]
    assert got.index == 2
    assert np.array_equal(got.image, frames[2].image)
    assert got.encoding == ("png" if "compressed" in topic else "mono8")
    assert got.roi_offset == (102, 44)
    assert got.camera is not None
    assert got.camera.K is not None
    assert np.allclose(got.camera.K, K)
    assert (got.camera.width, got.camera.height) == (640, 480)
    assert got.stamp_ns == START + 10**9
    assert got.bag_time_s == pytest.approx(1.0)
    assert read.frames["desired"].index == 2  # @0.8 s: nearest is the message at 1.0 s
    assert calls[-1] == (8, 8)  # 4 images then 4 camera infos


def test_time_specs_pick_the_nearest_message(tmp_path: Path) -> None:
    path = _bag(tmp_path, "mcap", _frames())
    specs = {r: FrameSpec.parse(s) for r, s in {"a": "@0", "b": "@0.26", "c": "@0.74"}.items()}
    read = read_bag_frames(path, IMAGE_TOPIC, specs)
    assert [read.frames[r].index for r in "abc"] == [0, 1, 1]
    assert read.frames["a"].camera is None
    assert read.frames["a"].roi_offset == (0, 0)
    with pytest.raises(InputError, match="after the end of the bag"):
        read_bag_frames(path, IMAGE_TOPIC, {"initial": FrameSpec.parse("@9")})


@pytest.mark.parametrize("storage", ["ros1", "mcap"])
def test_colour_encodings_and_jpeg_decode_to_bgr(tmp_path: Path, storage: BagStorage) -> None:
    frames = _frames(colour=True, rgb=True)
    path = _bag(tmp_path, storage, frames, compressed_format="jpeg")
    raw = read_bag_frames(path, IMAGE_TOPIC, {"initial": FrameSpec.parse("1")}).frames["initial"]
    assert raw.encoding == "rgb8"
    assert np.array_equal(raw.image, frames[1].image)
    jpeg = read_bag_frames(path, COMPRESSED_TOPIC, {"initial": FrameSpec.parse("1")}).frames[
        "initial"
    ]
    assert jpeg.encoding == "jpeg"
    assert jpeg.encoded is not None
    assert jpeg.encoded[:2] == b"\xff\xd8"
    assert jpeg.image.shape == (60, 80, 3)
    bgr = _bag(tmp_path / "bgr", storage, _frames(colour=True))
    got = read_bag_frames(bgr, IMAGE_TOPIC, {"initial": FrameSpec.parse("0")}).frames["initial"]
    assert got.encoding == "bgr8"
    assert np.array_equal(got.image, _frames(colour=True)[0].image)


def test_a_bare_mcap_storage_file_is_read(tmp_path: Path) -> None:
    path = _bag(tmp_path, "mcap", _frames())
    (inner,) = path.glob("*.mcap")
    assert (
        read_bag_frames(inner, IMAGE_TOPIC, {"initial": FrameSpec.parse("3")})
        .frames["initial"]
        .index
        == 3
    )


def test_missing_topic_lists_the_topics_there_are(tmp_path: Path) -> None:
    path = _bag(tmp_path, "ros1", _frames())
    with pytest.raises(InputError, match="no topic '/cam/left'") as err:
        read_bag_frames(path, "/cam/left", SPECS)
    assert err.value.source == str(path)
    assert err.value.message.startswith("--topic: ")
    assert "/camera/image_raw (sensor_msgs/msg/Image)" in err.value.message
    assert "/camera/camera_info (sensor_msgs/msg/CameraInfo)" in err.value.message
    with pytest.raises(InputError, match="no topic '/info'") as err:
        read_bag_frames(path, IMAGE_TOPIC, SPECS, "/info")
    assert err.value.source == str(path)
    assert err.value.message.startswith("--camera-info: ")


def test_wrong_message_types_are_named(tmp_path: Path) -> None:
    path = _bag(tmp_path, "mcap", _frames())
    with pytest.raises(
        InputError, match="has type sensor_msgs/msg/CameraInfo, expected sensor_msgs/msg/Image"
    ):
        read_bag_frames(path, CAMERA_INFO_TOPIC, SPECS)
    with pytest.raises(
        InputError, match="has type sensor_msgs/msg/Image, expected sensor_msgs/msg/CameraInfo"
    ):
        read_bag_frames(path, IMAGE_TOPIC, SPECS, IMAGE_TOPIC)


def test_index_out_of_range_says_how_many_messages(tmp_path: Path) -> None:
    path = _bag(tmp_path, "sqlite3", _frames())
    with pytest.raises(
        InputError,
        match=r"desired=4: index out of range, '/camera/image_raw' has 4 messages \(0..3\)",
    ):
        read_bag_frames(path, IMAGE_TOPIC, {"desired": FrameSpec.parse("4")})


@pytest.mark.parametrize("name", ["junk.bag", "junk.mcap", "junk.db3"])
def test_corrupt_bags_are_one_line_errors(tmp_path: Path, name: str) -> None:
    path = tmp_path / name
    path.write_bytes(b"\x00garbage" * 100)
    with pytest.raises(InputError, match="cannot read bag") as err:
        read_bag_frames(path, IMAGE_TOPIC, SPECS)
    assert "\n" not in str(err.value)
    assert err.value.source == str(path)


def test_truncated_bags_are_one_line_errors(tmp_path: Path) -> None:
    for storage in ("ros1", "mcap"):
        path = _bag(tmp_path / storage, storage, _frames())
        target = path if storage == "ros1" else next(path.glob("*.mcap"))
        data = target.read_bytes()
        target.write_bytes(data[: len(data) // 2])
        with pytest.raises(InputError, match="cannot read bag") as err:
            read_bag_frames(path, IMAGE_TOPIC, {"initial": FrameSpec.parse("3")})
        assert "\n" not in str(err.value)


def test_missing_bag_and_unknown_encoding(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file or directory"):
        read_bag_frames(tmp_path / "none.bag", IMAGE_TOPIC, SPECS)
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    path = tmp_path / "mono16"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection(IMAGE_TOPIC, "sensor_msgs/msg/Image", typestore=ts)
        header = ts.types["std_msgs/msg/Header"](
            stamp=ts.types["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="c"
        )
        msg = ts.types["sensor_msgs/msg/Image"](
            header=header,
            height=2,
            width=2,
            encoding="mono16",
            is_bigendian=0,
            step=4,
            data=np.zeros(8, np.uint8),
        )
        writer.write(conn, 10**9, ts.serialize_cdr(msg, "sensor_msgs/msg/Image"))
    with pytest.raises(InputError, match="encoding 'mono16' not supported"):
        read_bag_frames(path, IMAGE_TOPIC, {"initial": FrameSpec.parse("0")})


@pytest.mark.parametrize("text", ["-1", "x", "@-2", "@nan", "1.5", ""])
def test_bad_frame_specs_are_refused(text: str) -> None:
    with pytest.raises(ValueError, match=r"expected a 0-based|time must be|could not convert"):
        FrameSpec.parse(text)
    assert FrameSpec.parse("12").index == 12
    assert FrameSpec.parse("@12.5").seconds == 12.5


def test_storage_is_chosen_by_name_and_option(tmp_path: Path) -> None:
    assert storage_for(tmp_path / "a.bag") == "ros1"
    assert storage_for(tmp_path / "a") == "mcap"
    assert storage_for(tmp_path / "a.mcap") == "mcap"
    assert storage_for(tmp_path / "a", "sqlite3") == "sqlite3"
    with pytest.raises(InputError, match=r"a \*.bag path is a ROS1 bag"):
        storage_for(tmp_path / "a.bag", "mcap")


def test_writing_replaces_an_old_bag_atomically(tmp_path: Path) -> None:
    path = _bag(tmp_path, "mcap", _frames(count=2))
    write_image_bag(path, _frames(count=3), "mcap")
    assert read_bag_frames(path, IMAGE_TOPIC, {"initial": FrameSpec.parse("0")}).message_count == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cam"]


def test_ros2_type_names_without_msg_are_read(tmp_path: Path) -> None:
    """ROS 2 bags of 2019 name their types ``sensor_msgs/Image`` and carry no definitions."""
    import sqlite3

    from vplan_cli.io.imagebag import CAMERA_INFO_TOPIC, FrameSpec, read_bag_frames

    out = tmp_path / "dashing"
    frames = [
        Frame(
            image=np.full((8, 10), 40 * k, np.uint8), stamp_ns=(k + 1) * 10**9, sensor_size=(10, 8)
        )
        for k in range(3)
    ]
    write_image_bag(out, frames, "sqlite3")
    con = sqlite3.connect(next(out.glob("*.db3")))
    con.execute("update topics set type = replace(type, '/msg/', '/')")
    con.execute("delete from message_definitions")
    con.commit()
    con.close()
    meta = out / "metadata.yaml"
    meta.write_text(meta.read_text().replace("/msg/", "/"))
    read = read_bag_frames(out, IMAGE_TOPIC, {"initial": FrameSpec(index=2)}, CAMERA_INFO_TOPIC)
    assert read.message_type == "sensor_msgs/msg/Image"
    assert read.frames["initial"].image[0, 0] == 80
    assert read.frames["initial"].camera is not None
    with pytest.raises(InputError) as err:
        read_bag_frames(out, "/nope", {"initial": FrameSpec(index=0)})
    assert str(err.value).startswith(f"{out}: --topic: no topic '/nope' in bag")
