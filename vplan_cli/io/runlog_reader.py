"""Read the bag log of a ``vplan servo`` run into arrays, one :class:`Series` per topic.

The log (docs/contract.md, "Bag log of a servo run") is a ROS1 bag (``*.bag``), a ROS2 bag
directory (mcap or sqlite3 storage) or a bare ROS2 storage file (``*.mcap``, ``*.db3``),
with these topics on one simulated clock:

============================  ====================================================
``/vplan/joint_states``       ``sensor_msgs/msg/JointState`` (positions, rad)
``/vplan/ee_pose``            ``geometry_msgs/msg/PoseStamped`` (robot base frame)
``/vplan/features``           ``std_msgs/msg/Float64MultiArray`` (u0, v0, u1, v1, ...)
``/vplan/reference``          ``std_msgs/msg/Float64MultiArray`` (same layout)
``/vplan/error_norm``         ``std_msgs/msg/Float64``
============================  ====================================================

Stamps are the bag's record times (ns), common to every topic. rosbags is imported
lazily, inside :func:`read_run_log`.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vplan_cli.errors import InputError
from vplan_cli.io.bags import missing_topic, open_reader, wrong_type

JOINT_STATES = "/vplan/joint_states"
EE_POSE = "/vplan/ee_pose"
FEATURES = "/vplan/features"
REFERENCE = "/vplan/reference"
ERROR_NORM = "/vplan/error_norm"

RUN_TOPICS: dict[str, str] = {
    JOINT_STATES: "sensor_msgs/msg/JointState",
    EE_POSE: "geometry_msgs/msg/PoseStamped",
    FEATURES: "std_msgs/msg/Float64MultiArray",
    REFERENCE: "std_msgs/msg/Float64MultiArray",
    ERROR_NORM: "std_msgs/msg/Float64",
}


@dataclass(frozen=True)
class Series:
    """The messages of one topic: ``values[k]`` recorded at ``stamps[k]`` (ns)."""

    stamps: np.ndarray
    values: np.ndarray

    def __len__(self) -> int:
        return len(self.stamps)


@dataclass(frozen=True)
class RunLog:
    """The arrays of a servo run log.

    Attributes:
        source: the bag read.
        start_ns: the earliest record time of the bag.
        joint_names: names of the joints, from the first JointState message.
        joints: (M, J) joint positions, rad.
        joint_velocities: (M, J) joint velocities, rad/s ((M, 0) when not logged).
        ee_pose: (M, 7) end-effector pose ``x, y, z, qx, qy, qz, qw`` in the base frame.
        features: (M, 2N) current image features ``u0, v0, u1, v1, ...`` (id order).
        reference: (R, 2N) the reference being regulated, as published.
        error_norm: (M, 1) the logged error norm.
    """

    source: Path
    start_ns: int
    joint_names: tuple[str, ...]
    joints: Series
    joint_velocities: Series
    ee_pose: Series
    features: Series
    reference: Series
    error_norm: Series

    @property
    def feature_count(self) -> int:
        """The number N of image features."""
        return int(self.features.values.shape[1] // 2)

    def feature_points(self) -> np.ndarray:
        """(M, N, 2) current image features, pixels."""
        return self.features.values.reshape(len(self.features), -1, 2)

    def positions(self) -> np.ndarray:
        """(M, 3) end-effector positions in the base frame, metres."""
        return np.asarray(self.ee_pose.values[:, :3])

    def quaternions(self) -> np.ndarray:
        """(M, 4) end-effector orientations, ``qx, qy, qz, qw``."""
        return np.asarray(self.ee_pose.values[:, 3:])


def read_run_log(path: Path, topics: Collection[str] = tuple(RUN_TOPICS)) -> RunLog:
    """Read a servo run log.

    Args:
        path: a ``*.bag`` (ROS1), a ROS2 bag directory, or a ``*.mcap`` file or directory.
        topics: the topics that must be present with at least one message; a topic not
            asked for is read when present and is otherwise an empty series.

    Returns:
        The run log as arrays.

    Raises:
        InputError: with ``path`` as source, for every problem: not a bag, unreadable, a
            missing topic (the message lists the topics that exist, with their types), a
            topic of the wrong type, no messages, or messages of inconsistent sizes.
    """
    unknown = sorted(set(topics) - set(RUN_TOPICS))
    if unknown:
        msg = f"not a topic of a servo run log: {', '.join(unknown)}"
        raise ValueError(msg)
    rows: dict[str, list[tuple[int, Any]]] = {topic: [] for topic in RUN_TOPICS}
    with _open_bag(path) as (available, messages):
        _check_topics(path, available, topics)
        wanted = [t for t in RUN_TOPICS if available.get(t) == RUN_TOPICS[t]]
        for topic, stamp, msg in messages(wanted):
            rows[topic].append((stamp, msg))
    for topic in topics:
        if not rows[topic]:
            msg_0 = f"no messages for topic '{topic}' in bag"
            raise InputError(msg_0, path)
    stamps = [s for topic_rows in rows.values() for s, _ in topic_rows]
    joint_names, joints, joint_velocities = _joint_states(path, rows[JOINT_STATES])
    features = _arrays(path, FEATURES, rows[FEATURES])
    reference = _arrays(path, REFERENCE, rows[REFERENCE])
    if len(features) and len(reference) and features.values.shape[1] != reference.values.shape[1]:
        msg = (
            f"topic '{REFERENCE}' has {reference.values.shape[1]} values per message, "
            f"'{FEATURES}' has {features.values.shape[1]}"
        )
        raise InputError(msg, path)
    if len(features) and features.values.shape[1] % 2:
        msg = f"topic '{FEATURES}': {features.values.shape[1]} values, expected u, v pairs"
        raise InputError(msg, path)
    return RunLog(
        source=path,
        start_ns=min(stamps) if stamps else 0,
        joint_names=joint_names,
        joints=joints,
        joint_velocities=joint_velocities,
        ee_pose=_poses(rows[EE_POSE]),
        features=features,
        reference=reference,
        error_norm=_series([(s, [float(m.data)]) for s, m in rows[ERROR_NORM]], 1),
    )


MessageSource = Callable[[list[str]], Iterator[tuple[str, int, Any]]]


@contextmanager
def _open_bag(path: Path) -> Iterator[tuple[dict[str, str | None], MessageSource]]:
    """Open any supported bag: its ``{topic: msgtype}`` and a message iterator."""
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        msg = "not a ROS2 bag directory: it has no metadata.yaml"
        raise InputError(msg, path)
    if path.is_file() and path.suffix not in (".bag", ".mcap", ".db3"):
        msg = "not a bag: expected a ROS1 *.bag, a ROS2 bag directory or a *.mcap file"
        raise InputError(msg, path)
    with open_reader(path) as reader:

        def messages(wanted: list[str]) -> Iterator[tuple[str, int, Any]]:
            conns = [c for c in reader.connections if c.topic in wanted]
            if not conns:
                return
            for conn, stamp, raw in reader.messages(connections=conns):
                yield conn.topic, stamp, reader.deserialize(raw, conn.msgtype)

        yield {name: info.msgtype for name, info in reader.topics.items()}, messages


def _check_topics(path: Path, available: dict[str, str | None], required: Collection[str]) -> None:
    listing = ", ".join(f"{name} ({typ})" for name, typ in sorted(available.items())) or "none"
    missing = [t for t in RUN_TOPICS if t in required and t not in available]
    if missing:
        raise missing_topic(path, missing, listing)
    for topic in RUN_TOPICS:
        have = available.get(topic)
        if topic in available and have != RUN_TOPICS[topic] and topic in required:
            raise wrong_type(path, topic, str(have), (RUN_TOPICS[topic],))


def _series(rows: list[tuple[int, list[float]]], width: int) -> Series:
    stamps = np.array([s for s, _ in rows], dtype=np.int64)
    values = np.array([v for _, v in rows], dtype=float).reshape(len(rows), width)
    return Series(stamps=stamps, values=values)


def _arrays(path: Path, topic: str, rows: list[tuple[int, Any]]) -> Series:
    data = [np.asarray(m.data, dtype=float) for _, m in rows]
    sizes = sorted({len(d) for d in data})
    if len(sizes) > 1:
        msg = f"topic '{topic}': messages of different sizes {sizes}"
        raise InputError(msg, path)
    if sizes and sizes[0] == 0:
        msg = f"topic '{topic}': empty messages"
        raise InputError(msg, path)
    width = sizes[0] if sizes else 0
    return _series([(s, list(d)) for (s, _), d in zip(rows, data, strict=True)], width)


def _joint_states(
    path: Path, rows: list[tuple[int, Any]]
) -> tuple[tuple[str, ...], Series, Series]:
    positions = [np.asarray(m.position, dtype=float) for _, m in rows]
    sizes = sorted({len(p) for p in positions})
    if len(sizes) > 1:
        msg = f"topic '{JOINT_STATES}': messages of different sizes {sizes}"
        raise InputError(msg, path)
    if sizes and sizes[0] == 0:
        msg = f"topic '{JOINT_STATES}': messages without positions"
        raise InputError(msg, path)
    width = sizes[0] if sizes else 0
    names = tuple(str(n) for n in rows[0][1].name) if rows else ()
    if len(names) != width:
        names = tuple(f"q{j + 1}" for j in range(width))
    series = _series([(s, list(p)) for (s, _), p in zip(rows, positions, strict=True)], width)
    velocities = [np.asarray(m.velocity, dtype=float) for _, m in rows]
    logged = all(len(v) == width for v in velocities)
    speeds = _series(
        [(s, list(v) if logged else []) for (s, _), v in zip(rows, velocities, strict=True)],
        width if logged else 0,
    )
    return names, series, speeds


def _poses(rows: list[tuple[int, Any]]) -> Series:
    values = []
    for stamp, msg in rows:
        p, q = msg.pose.position, msg.pose.orientation
        values.append((stamp, [p.x, p.y, p.z, q.x, q.y, q.z, q.w]))
    return _series(values, 7)
