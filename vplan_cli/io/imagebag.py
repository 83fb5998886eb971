"""Recorded camera bags: write learning frames to a bag, read selected frames back.

Formats: ``*.bag`` is a ROS1 bag; anything else a ROS2 bag (a directory) with mcap or
sqlite3 storage. Reading goes through rosbags' ``AnyReader``, which also opens bare
``*.mcap`` and ``*.db3`` storage files. Messages: ``sensor_msgs/msg/Image`` (mono8, bgr8,
rgb8) or ``sensor_msgs/msg/CompressedImage`` (png, jpeg) on the image topic, and
``sensor_msgs/msg/CameraInfo`` (its ROI offsets and intrinsics) on the camera-info topic.
"""

from __future__ import annotations

from array import array
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from vplan_cli.errors import InputError, StageError, about
from vplan_cli.io.bags import BagStorage as BagStorage
from vplan_cli.io.bags import (
    bag_error,
    connections_of,
    header,
    missing_topic,
    one_line,
    open_reader,
    open_writer,
    read_failures,
    ros2_type_name,
    stored_as,
    topic_listing,
    topic_types,
    write_failures,
    writing_typestore,
    wrong_type,
)
from vplan_cli.io.files import Outputs, atomic_path, c_library_stderr, is_ros2_bag_dir

if TYPE_CHECKING:
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import Connection


ImageMsgType = Literal["sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"]

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"

IMAGE_TOPIC = "/camera/image_raw"
COMPRESSED_TOPIC = "/camera/image_raw/compressed"
CAMERA_INFO_TOPIC = "/camera/camera_info"

ENCODINGS = ("mono8", "bgr8", "rgb8")
CHANNELS = {"mono8": 1, "bgr8": 3, "rgb8": 3}
COMPRESSED_FORMATS = ("png", "jpeg")

Progress = Callable[[int, int], None]
"""Called as ``progress(messages_done, messages_total)`` while a bag is read."""


@dataclass(frozen=True)
class Frame:
    """One camera frame to record.

    Attributes:
        image: (h, w) or (h, w, 3) uint8, the ROI's pixels (BGR when colour).
        stamp_ns: header stamp and log time, ns.
        sensor_size: (width, height) of the full sensor.
        roi_offset: (x_offset, y_offset) of the image in the sensor.
        K: 3x3 intrinsics of the full sensor (CameraInfo ``k``).
        frame_id: the camera's frame id.
        colour_encoding: how a colour image is recorded (its pixels are BGR either way).
        distortion_model: CameraInfo ``distortion_model``.
        D: CameraInfo ``d`` (default: five zeros, no distortion).
    """

    image: np.ndarray
    stamp_ns: int
    sensor_size: tuple[int, int]
    roi_offset: tuple[int, int] = (0, 0)
    K: np.ndarray | None = None
    frame_id: str = "camera"
    colour_encoding: Literal["bgr8", "rgb8"] = "bgr8"
    distortion_model: str = "plumb_bob"
    D: np.ndarray | None = None


@dataclass(frozen=True)
class FrameSpec:
    """Which message of the image topic: a 0-based index, or seconds from the bag's start."""

    index: int | None = None
    seconds: float | None = None
    text: str = ""

    @classmethod
    def parse(cls, text: str) -> FrameSpec:
        """``3`` (an index) or ``@12.5`` (seconds, the nearest message).

        Raises:
            ValueError: neither form, negative, or not finite.
        """
        spec = text.strip()
        if spec.startswith("@"):
            seconds = float(spec[1:])
            if not np.isfinite(seconds) or seconds < 0:
                msg = f"time must be a finite number of seconds >= 0, got {spec!r}"
                raise ValueError(msg)
            return cls(seconds=seconds, text=spec)
        if not spec.lstrip("+").isdigit():
            msg = f"expected a 0-based message index (3) or @SECONDS (@12.5), got {spec!r}"
            raise ValueError(msg)
        return cls(index=int(spec), text=spec)


@dataclass(frozen=True)
class CameraInfoRecord:
    """The fields of a CameraInfo message vplan keeps."""

    width: int
    height: int
    roi_offset: tuple[int, int]
    K: np.ndarray | None
    distortion_model: str
    D: tuple[float, ...]
    frame_id: str
    roi_size: tuple[int, int] = (0, 0)
    binning: tuple[int, int] = (0, 0)


@dataclass(frozen=True)
class BagImage:
    """One frame read from a bag.

    Attributes:
        image: uint8 (h, w) or (h, w, 3) BGR.
        encoded: the original bytes for a CompressedImage (written out unchanged), else None.
        encoding: mono8, bgr8, rgb8, png or jpeg.
        index: 0-based message index on the topic.
        time_ns: log time of the message, ns.
        bag_time_s: log time from the bag's start, s.
        stamp_ns: header stamp, ns.
        camera: the CameraInfo nearest in time, when a camera-info topic was given.
    """

    image: np.ndarray
    encoded: bytes | None
    encoding: str
    index: int
    time_ns: int
    bag_time_s: float
    stamp_ns: int
    camera: CameraInfoRecord | None = None

    @property
    def roi_offset(self) -> tuple[int, int]:
        """(x_offset, y_offset) of the image in the full sensor (0, 0 without CameraInfo)."""
        return (0, 0) if self.camera is None else self.camera.roi_offset


@dataclass(frozen=True)
class BagRead:
    """The frames picked from a bag, by role, and what the bag held."""

    frames: dict[str, BagImage]
    storage: BagStorage
    message_type: str
    message_count: int
    topics: dict[str, str] = field(default_factory=dict)


def storage_for(path: Path, storage: str | None = None) -> BagStorage:
    """The bag format of an output path: ``*.bag`` ROS1; else ROS2, mcap unless told sqlite3.

    Raises:
        InputError: a ROS2 storage asked for a ``*.bag`` path, or an unknown storage.
    """
    if path.suffix == ".bag":
        if storage not in (None, "ros1"):
            msg = f"{storage} is a ROS2 storage; a *.bag path is a ROS1 bag"
            raise InputError(msg, "--bag-storage")
        return "ros1"
    if storage in (None, "mcap"):
        return "mcap"
    if storage == "sqlite3":
        return "sqlite3"
    msg = f"expected mcap or sqlite3, got {storage!r}"
    raise InputError(msg, "--bag-storage")


def _image_msg(ts: Any, header: Any, image: np.ndarray, colour_encoding: str) -> Any:
    colour = image.ndim == 3
    h, w = image.shape[:2]
    if colour and colour_encoding == "rgb8":
        image = image[:, :, ::-1]
    return ts.types[IMAGE](
        header=header,
        height=h,
        width=w,
        encoding=colour_encoding if colour else "mono8",
        is_bigendian=0,
        step=w * (3 if colour else 1),
        data=np.ascontiguousarray(image, dtype=np.uint8).reshape(-1),
    )


def _compressed_msg(ts: Any, header: Any, image: np.ndarray, fmt: str) -> Any:
    import cv2

    ok, buf = cv2.imencode(".png" if fmt == "png" else ".jpg", image)
    if not ok:
        msg = f"cannot encode {fmt}"
        raise StageError(msg)
    kind = "bgr8" if image.ndim == 3 else "mono8"
    return ts.types[COMPRESSED](
        header=header, format=f"{kind}; {fmt} compressed {kind}", data=buf.reshape(-1)
    )


def _info_msg(ts: Any, storage: BagStorage, header: Any, frame: Frame) -> Any:
    K = np.eye(3) if frame.K is None else np.asarray(frame.K, dtype=float)
    P = np.column_stack([K, np.zeros(3)])
    h, w = frame.image.shape[:2]
    roi = ts.types["sensor_msgs/msg/RegionOfInterest"](
        x_offset=frame.roi_offset[0],
        y_offset=frame.roi_offset[1],
        height=h,
        width=w,
        do_rectify=False,
    )
    names = ("D", "K", "R", "P") if storage == "ros1" else ("d", "k", "r", "p")
    arrays = dict(
        zip(
            names,
            (
                np.zeros(5) if frame.D is None else np.asarray(frame.D, dtype=float),
                K.reshape(-1),
                np.eye(3).reshape(-1),
                P.reshape(-1),
            ),
            strict=True,
        )
    )
    return ts.types[CAMERA_INFO](
        header=header,
        height=frame.sensor_size[1],
        width=frame.sensor_size[0],
        distortion_model=frame.distortion_model,
        binning_x=0,
        binning_y=0,
        roi=roi,
        **arrays,
    )


def write_image_bag(
    path: Path,
    frames: Iterable[Frame],
    storage: BagStorage,
    *,
    image_topic: str = IMAGE_TOPIC,
    compressed_topic: str | None = COMPRESSED_TOPIC,
    compressed_format: str = "png",
    camera_info_topic: str | None = CAMERA_INFO_TOPIC,
    outputs: Outputs | None = None,
) -> None:
    """Record frames as Image (+ CompressedImage, + CameraInfo) messages, atomically.

    With ``outputs`` the bag is staged in that transaction (committed by the caller). An
    existing directory is replaced only if it holds nothing but a ROS2 bag.

    Raises:
        StageError: the bag cannot be written.
    """
    ts = writing_typestore(storage)
    try:
        kind = None if storage == "ros1" else "ROS2 bag"
        with atomic_path(
            path, directory_kind=kind, own_kind=is_ros2_bag_dir, outputs=outputs
        ) as tmp:
            writer = open_writer(tmp, storage)
            serialize = ts.serialize_ros1 if storage == "ros1" else ts.serialize_cdr
            with writer:
                image_conn = writer.add_connection(image_topic, IMAGE, typestore=ts)
                comp_conn = (
                    writer.add_connection(compressed_topic, COMPRESSED, typestore=ts)
                    if compressed_topic
                    else None
                )
                info_conn = (
                    writer.add_connection(camera_info_topic, CAMERA_INFO, typestore=ts)
                    if camera_info_topic
                    else None
                )
                for seq, frame in enumerate(frames):
                    head = header(ts, storage, frame.stamp_ns, frame.frame_id, seq)
                    if info_conn is not None:
                        info = _info_msg(ts, storage, head, frame)
                        writer.write(info_conn, frame.stamp_ns, serialize(info, CAMERA_INFO))
                    writer.write(
                        image_conn,
                        frame.stamp_ns,
                        serialize(_image_msg(ts, head, frame.image, frame.colour_encoding), IMAGE),
                    )
                    if comp_conn is not None:
                        msg = _compressed_msg(ts, head, frame.image, compressed_format)
                        writer.write(comp_conn, frame.stamp_ns, serialize(msg, COMPRESSED))
    except OSError as err:
        msg_0 = f"cannot write bag: {err.strerror or type(err).__name__}"
        raise StageError(msg_0, path) from None
    except write_failures() as err:
        msg_0 = f"cannot write bag: {one_line(err)}"
        raise StageError(msg_0, path) from None


# ----------------------------------------------------------------------------------------
# Reading


def _stamp_ns(msg: Any) -> int:
    stamp = msg.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def decode_image(msg: Any, msgtype: str, where: str) -> tuple[np.ndarray, bytes | None, str]:
    """The BGR/grey uint8 image of an Image or CompressedImage message.

    Returns:
        (image, original compressed bytes or None, encoding).

    Raises:
        InputError: an unsupported encoding or format, or data that does not decode.
    """
    import cv2

    if msgtype == IMAGE:
        encoding = str(msg.encoding)
        if encoding not in ENCODINGS:
            msg_0 = f"{where}: image encoding {encoding!r} not supported ({', '.join(ENCODINGS)})"
            raise InputError(msg_0)
        h, w, step = int(msg.height), int(msg.width), int(msg.step)
        ch = CHANNELS[encoding]
        data = np.asarray(msg.data, dtype=np.uint8)
        if h == 0 or w == 0 or step < w * ch or data.size < h * step:
            msg_0 = (
                f"{where}: image data ({data.size} bytes) does not match {w}x{h} {encoding}, "
                f"step {step}"
            )
            raise InputError(msg_0)
        rows = data[: h * step].reshape(h, step)[:, : w * ch]
        image: np.ndarray = rows.reshape(h, w, ch) if ch == 3 else rows.reshape(h, w)
        if encoding == "rgb8":
            image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
        return np.ascontiguousarray(image), None, encoding
    fmt = str(msg.format).lower()
    kind = "png" if "png" in fmt else "jpeg" if ("jpeg" in fmt or "jpg" in fmt) else None
    if kind is None:
        msg_0 = f"{where}: compressed format {msg.format!r} not supported (png, jpeg)"
        raise InputError(msg_0)
    raw = bytes(np.asarray(msg.data, dtype=np.uint8).tobytes())
    with c_library_stderr() as said:
        decoded = cv2.imdecode(np.frombuffer(raw, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if decoded is None or decoded.dtype != np.uint8:
        why = f" ({said[-1]})" if said else ""
        msg_0 = f"{where}: {kind} data does not decode to an 8-bit image{why}"
        raise InputError(msg_0)
    return np.asarray(decoded), raw, kind


def camera_info_record(msg: Any) -> CameraInfoRecord:
    """The fields vplan keeps of a CameraInfo message (ROS1 ``K`` or ROS2 ``k``)."""
    k = getattr(msg, "k", None)
    k = getattr(msg, "K", None) if k is None else k
    d = getattr(msg, "d", None)
    d = getattr(msg, "D", None) if d is None else d
    K = None
    if k is not None:
        arr = np.asarray(k, dtype=float).reshape(3, 3)
        K = arr if np.all(np.isfinite(arr)) and arr[2, 2] != 0 else None
    return CameraInfoRecord(
        width=int(msg.width),
        height=int(msg.height),
        roi_offset=(int(msg.roi.x_offset), int(msg.roi.y_offset)),
        K=K,
        distortion_model=str(msg.distortion_model),
        D=tuple(float(x) for x in (d if d is not None else ())),
        frame_id=str(msg.header.frame_id),
        roi_size=(int(msg.roi.width), int(msg.roi.height)),
        binning=(int(getattr(msg, "binning_x", 0)), int(getattr(msg, "binning_y", 0))),
    )


@dataclass(frozen=True)
class TopicInfo:
    """What a bag holds on an image topic (known once the bag is open)."""

    storage: BagStorage
    message_type: str
    message_count: int
    start_ns: int
    end_ns: int


@dataclass(frozen=True)
class _Topics:
    image: list[Connection]
    info: list[Connection]
    message_type: str


def _image_topics(
    reader: AnyReader, path: Path, topic: str, camera_info_topic: str | None
) -> _Topics:
    """The image topic's and the camera-info topic's connections, their types checked."""
    conns = connections_of(reader, topic)
    if not conns:
        raise missing_topic(path, [topic], topic_listing(reader.connections), "--topic")
    msgtype = ros2_type_name(conns[0].msgtype)
    if msgtype not in (IMAGE, COMPRESSED):
        raise wrong_type(path, topic, conns[0].msgtype, (IMAGE, COMPRESSED), "--topic")
    info: list[Connection] = []
    if camera_info_topic is not None:
        info = connections_of(reader, camera_info_topic)
        if not info:
            have = topic_listing(reader.connections)
            raise missing_topic(path, [camera_info_topic], have, "--camera-info")
        if ros2_type_name(info[0].msgtype) != CAMERA_INFO:
            raise wrong_type(
                path, camera_info_topic, info[0].msgtype, (CAMERA_INFO,), "--camera-info"
            )
    return _Topics(conns, info, msgtype)


def _decode(
    reader: AnyReader, path: Path, raw: bytes, msgtype: str, where: str
) -> tuple[Any, np.ndarray, bytes | None, str]:
    """Deserialize and decode one image message (errors start with the bag's path)."""
    try:
        msg = reader.deserialize(raw, msgtype)
    except read_failures() as err:
        raise bag_error(path, f"{where}: cannot deserialize", err) from None
    with about(path):
        image, encoded, encoding = decode_image(msg, msgtype, where)
    return msg, image, encoded, encoding


def _camera(reader: AnyReader, path: Path, topic: str | None, raw: bytes) -> CameraInfoRecord:
    try:
        return camera_info_record(reader.deserialize(raw, CAMERA_INFO))
    except read_failures() as err:
        raise bag_error(path, f"{topic}: cannot deserialize", err) from None


def read_bag_frames(
    path: Path,
    topic: str,
    specs: Mapping[str, FrameSpec],
    camera_info_topic: str | None = None,
    progress: Progress | None = None,
) -> BagRead:
    """Pick frames from a bag by message index or time; one pass over the image topic.

    Args:
        path: a ROS1 ``*.bag``, a ROS2 bag directory, or a bare ``*.mcap``/``*.db3``.
        topic: the image topic (Image or CompressedImage).
        specs: which message for each role.
        camera_info_topic: a CameraInfo topic; the message nearest in time to each frame
            gives its ROI offsets.
        progress: called as messages are read.

    Raises:
        InputError: a missing or unreadable bag, a missing topic (the message lists the
            topics there are), a wrong message type, an index out of range, bad image data;
            every message starts with the bag's path.
    """
    with open_reader(path) as reader:
        return _read(reader, path, stored_as(path), topic, specs, camera_info_topic, progress)


def _read(
    reader: AnyReader,
    path: Path,
    storage: BagStorage,
    topic: str,
    specs: Mapping[str, FrameSpec],
    camera_info_topic: str | None,
    progress: Progress | None,
) -> BagRead:
    found = _image_topics(reader, path, topic, camera_info_topic)
    conns, info_conns, msgtype = found.image, found.info, found.message_type
    topics = dict(topic_types(reader))
    count = sum(int(c.msgcount) for c in conns)
    for role, spec in specs.items():
        if spec.index is not None and spec.index >= count:
            msg = (
                f"--frame {role}={spec.text}: index out of range, {topic!r} has {count} "
                f"messages (0..{count - 1})"
            )
            raise InputError(msg, path)
    start_ns = int(reader.start_time)
    end_ns = int(reader.end_time)
    for role, spec in specs.items():
        if spec.seconds is not None and start_ns + spec.seconds * 1e9 > end_ns + 1e9:
            msg = (
                f"--frame {role}={spec.text}: after the end of the bag "
                f"({(end_ns - start_ns) / 1e9:.3f} s)"
            )
            raise InputError(msg, path)

    picked: dict[str, tuple[int, int, bytes]] = {}
    best_dt: dict[str, float] = {}
    total = count + sum(int(c.msgcount) for c in info_conns)
    done = 0
    for index, (_, time_ns, raw) in enumerate(reader.messages(connections=conns)):
        for role, spec in specs.items():
            if spec.index is not None:
                if spec.index == index:
                    picked[role] = (index, int(time_ns), bytes(raw))
            else:
                assert spec.seconds is not None
                dt = abs(time_ns - start_ns - spec.seconds * 1e9)
                if dt < best_dt.get(role, np.inf):
                    best_dt[role] = dt
                    picked[role] = (index, int(time_ns), bytes(raw))
        done += 1
        if progress is not None:
            progress(done, total)
    infos: list[tuple[int, bytes]] = []
    for _, time_ns, raw in reader.messages(connections=info_conns) if info_conns else ():
        infos.append((int(time_ns), bytes(raw)))
        done += 1
        if progress is not None:
            progress(done, total)
    frames: dict[str, BagImage] = {}
    for role, (index, time_ns, raw) in picked.items():
        msg, image, encoded, encoding = _decode(
            reader, path, raw, msgtype, f"{topic} message {index}"
        )
        camera = None
        if infos:
            _, info_raw = min(infos, key=lambda item: abs(item[0] - time_ns))
            camera = _camera(reader, path, camera_info_topic, info_raw)
        frames[role] = BagImage(
            image=image,
            encoded=encoded,
            encoding=encoding,
            index=index,
            time_ns=time_ns,
            bag_time_s=(time_ns - start_ns) / 1e9,
            stamp_ns=_stamp_ns(msg),
            camera=camera,
        )
    return BagRead(
        frames=frames, storage=storage, message_type=msgtype, message_count=count, topics=topics
    )


# ----------------------------------------------------------------------------------------
# Streaming


def _info_key(record: CameraInfoRecord) -> tuple[object, ...]:
    """What a CameraInfo says, comparable (its K as bytes)."""
    K = None if record.K is None else record.K.tobytes()
    return (
        record.width,
        record.height,
        record.roi_offset,
        record.roi_size,
        record.binning,
        K,
        record.distortion_model,
        record.D,
        record.frame_id,
    )


def stream_bag_images(
    path: Path,
    topic: str,
    camera_info_topic: str | None = None,
    wanted: Callable[[int], bool] | None = None,
    progress: Progress | None = None,
) -> Iterator[TopicInfo | BagImage]:
    """Every frame of an image topic in log order, decoded one at a time (bounded memory).

    The first item is the topic's :class:`TopicInfo`; then one :class:`BagImage` per message
    for which ``wanted(index)`` is true (every message when ``wanted`` is None). The
    camera-info topic, when given, is read first (each message decoded, only its time and
    each distinct content kept) and each frame gets the CameraInfo nearest in time.

    Raises:
        InputError: as :func:`read_bag_frames`, every message starting with the bag's path.
    """
    with open_reader(path) as reader:
        found = _image_topics(reader, path, topic, camera_info_topic)
        # Every CameraInfo is decoded once; only its time and the index of its content are
        # kept (12 bytes a message), each distinct content once: memory does not grow with
        # the recording's length beyond that.
        times = array("q")
        which = array("l")
        records: list[CameraInfoRecord] = []
        last_key: tuple[object, ...] | None = None
        for _, t, raw in reader.messages(connections=found.info) if found.info else ():
            record = _camera(reader, path, camera_info_topic, raw)
            key = _info_key(record)
            if key != last_key:
                records.append(record)
                last_key = key
            times.append(int(t))
            which.append(len(records) - 1)
        info_times = np.frombuffer(times, dtype=np.int64) if times else np.zeros(0, np.int64)
        count = sum(int(c.msgcount) for c in found.image)
        start_ns = int(reader.start_time)
        yield TopicInfo(stored_as(path), found.message_type, count, start_ns, int(reader.end_time))
        for index, (_, time_ns, raw) in enumerate(reader.messages(connections=found.image)):
            if progress is not None:
                progress(index + 1, count)
            if wanted is not None and not wanted(index):
                continue
            msg, image, encoded, encoding = _decode(
                reader, path, raw, found.message_type, f"{topic} message {index}"
            )
            camera = None
            if records:
                camera = records[which[int(np.argmin(np.abs(info_times - int(time_ns))))]]
            yield BagImage(
                image=image,
                encoded=encoded,
                encoding=encoding,
                index=index,
                time_ns=int(time_ns),
                bag_time_s=(int(time_ns) - start_ns) / 1e9,
                stamp_ns=_stamp_ns(msg),
                camera=camera,
            )
