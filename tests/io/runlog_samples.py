"""Synthetic servo run logs with known content, written with rosbags' own writers."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

JOINT_NAMES = ("q1", "q2", "q3", "q4", "q5", "q6")


@dataclass(frozen=True)
class SampleRun:
    """The arrays written into a sample bag, one row per iteration."""

    stamps: np.ndarray  # (M,) ns
    joints: np.ndarray  # (M, 6)
    poses: np.ndarray  # (M, 7) x y z qx qy qz qw
    features: np.ndarray  # (M, 2N)
    reference_stamps: np.ndarray  # (R,) ns, one per switch
    references: np.ndarray  # (R, 2N)
    error_norms: np.ndarray  # (M,)


def sample_run(
    iterations: int = 40, features: int = 4, periods: int = 4, seed: int = 0
) -> SampleRun:
    """A run that regulates ``periods`` references in turn, each for the same iterations."""
    rng = np.random.default_rng(seed)
    M, N = iterations, features
    stamps = 1_000_000_000 + np.arange(M, dtype=np.int64) * 10_000_000
    t = np.linspace(0.0, 1.0, M)
    joints = np.sin(np.outer(t, np.arange(1, 7))) * 2.0 + rng.normal(0, 0.01, (M, 6))
    angles = np.linspace(0.0, 0.5, M)
    quat = np.stack([np.zeros(M), np.zeros(M), np.sin(angles / 2), np.cos(angles / 2)], axis=1)
    position = np.stack([0.1 + 0.2 * t, -0.15 + 0.1 * t**2, 0.8 - 0.3 * t], axis=1)
    start = rng.uniform(-500, -300, 2 * N)
    end = start + rng.uniform(-50, 50, 2 * N)
    refs = np.array([start + (end - start) * (j + 1) / periods for j in range(periods)])
    per = M // periods
    switch = np.arange(periods) * per
    active = np.minimum(np.arange(M) // per, periods - 1)
    # features approach the active reference geometrically within each period
    feats = np.empty((M, 2 * N))
    current = start.copy()
    for k in range(M):
        feats[k] = current
        current = current + 0.5 * (refs[active[k]] - current)
    errs = np.linalg.norm(feats - refs[active], axis=1)
    return SampleRun(
        stamps=stamps,
        joints=joints,
        poses=np.concatenate([position, quat], axis=1),
        features=feats,
        reference_stamps=stamps[switch],
        references=refs,
        error_norms=errs,
    )


Message = tuple[str, str, int, object]


def typestore_for(path: Path) -> Any:
    """The typestore of the bag kind ``path`` names (ROS1 for ``*.bag``, else ROS2)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if path.suffix == ".bag" else Stores.ROS2_HUMBLE)


def header(store: Any, ns: int) -> object:
    """A ``std_msgs/msg/Header`` stamped ``ns``."""
    T = store.types
    stamp = T["builtin_interfaces/msg/Time"](sec=int(ns // 10**9), nanosec=int(ns % 10**9))
    if "seq" in T["std_msgs/msg/Header"].__dataclass_fields__:
        return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id="base")
    return T["std_msgs/msg/Header"](stamp=stamp, frame_id="base")


def array_msg(store: Any, values: np.ndarray) -> object:
    """A ``std_msgs/msg/Float64MultiArray`` holding ``values``."""
    T = store.types
    layout = T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
    data = np.asarray(values, dtype=np.float64)
    return T["std_msgs/msg/Float64MultiArray"](layout=layout, data=data)


def joint_state_msg(store: Any, ns: int, q: np.ndarray) -> object:
    """A ``sensor_msgs/msg/JointState`` with positions ``q``."""
    empty = np.zeros(0, dtype=np.float64)
    names = list(JOINT_NAMES[: len(q)])
    position = np.asarray(q, dtype=np.float64)
    return store.types["sensor_msgs/msg/JointState"](
        header=header(store, ns), name=names, position=position, velocity=empty, effort=empty
    )


def pose_msg(store: Any, ns: int, p: np.ndarray) -> object:
    """A ``geometry_msgs/msg/PoseStamped`` of ``x, y, z, qx, qy, qz, qw``."""
    T = store.types
    point = T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2])
    quat = T["geometry_msgs/msg/Quaternion"](x=p[3], y=p[4], z=p[5], w=p[6])
    body = T["geometry_msgs/msg/Pose"](position=point, orientation=quat)
    return T["geometry_msgs/msg/PoseStamped"](header=header(store, ns), pose=body)


def run_messages(store: Any, run: SampleRun) -> list[Message]:
    """Every message of ``run`` on the five topics, in stamp order."""
    F64, ARR = "std_msgs/msg/Float64", "std_msgs/msg/Float64MultiArray"
    out: list[Message] = []
    for k, ns in enumerate(run.stamps.tolist()):
        js = joint_state_msg(store, ns, run.joints[k])
        out.append(("/vplan/joint_states", "sensor_msgs/msg/JointState", ns, js))
        out.append(
            (
                "/vplan/ee_pose",
                "geometry_msgs/msg/PoseStamped",
                ns,
                pose_msg(store, ns, run.poses[k]),
            )
        )
        out.append(("/vplan/features", ARR, ns, array_msg(store, run.features[k])))
        err = store.types[F64](data=float(run.error_norms[k]))
        out.append(("/vplan/error_norm", F64, ns, err))
    for j, ns in enumerate(run.reference_stamps.tolist()):
        out.append(("/vplan/reference", ARR, ns, array_msg(store, run.references[j])))
    out.sort(key=lambda m: m[2])
    return out


def _write_messages(writer: Any, messages: list[Message], store: Any, serialize: Any) -> None:
    """One connection per topic, then every message, serialised by ``serialize(msg, type)``."""
    conns = {}
    for topic, typ, _, _ in messages:
        if topic not in conns:
            conns[topic] = writer.add_connection(topic, typ, typestore=store)
    for topic, typ, ns, msg in messages:
        writer.write(conns[topic], ns, serialize(msg, typ))


def write_bag(path: Path, messages: list[Message], store: Any, storage: str = "mcap") -> Path:
    """Write ``messages`` as a ROS1 bag (``*.bag``) or a ROS2 bag directory (mcap or sqlite3)."""
    if path.suffix == ".bag":
        from rosbags.rosbag1 import Writer as Writer1

        with Writer1(path) as writer1:
            _write_messages(writer1, messages, store, store.serialize_ros1)
        return path
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer2(path, version=9, storage_plugin=plugin) as writer2:
        _write_messages(writer2, messages, store, store.serialize_cdr)
    return path


def write_sample_bag(
    path: Path, run: SampleRun, *, skip: tuple[str, ...] = (), storage: str = "mcap"
) -> Path:
    """Write ``run`` (without the topics in ``skip``) as a bag of the kind ``path`` names."""
    store = typestore_for(path)
    messages = [m for m in run_messages(store, run) if m[0] not in skip]
    return write_bag(path, messages, store, storage)
