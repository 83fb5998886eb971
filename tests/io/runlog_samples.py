"""Synthetic servo run logs with known content, written with rosbags' own writers."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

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


def write_sample_bag(
    path: Path, run: SampleRun, *, skip: tuple[str, ...] = (), storage: str = "mcap"
) -> Path:
    """Write ``run`` as a ROS1 bag (``*.bag``) or a ROS2 bag directory (mcap or sqlite3)."""
    from rosbags.typesys import Stores, get_typestore

    ros1 = path.suffix == ".bag"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    T = store.types
    Header = T["std_msgs/msg/Header"]
    Time = T["builtin_interfaces/msg/Time"]
    Layout = T["std_msgs/msg/MultiArrayLayout"]

    def header(ns: int) -> object:
        stamp = Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))
        return (
            Header(seq=0, stamp=stamp, frame_id="base")
            if ros1
            else Header(stamp=stamp, frame_id="base")
        )

    def array(values: np.ndarray) -> object:
        return T["std_msgs/msg/Float64MultiArray"](
            layout=Layout(dim=[], data_offset=0), data=np.asarray(values, dtype=np.float64)
        )

    def joint_state(ns: int, q: np.ndarray) -> object:
        empty = np.zeros(0, dtype=np.float64)
        return T["sensor_msgs/msg/JointState"](
            header=header(ns),
            name=list(JOINT_NAMES),
            position=np.asarray(q, dtype=np.float64),
            velocity=empty,
            effort=empty,
        )

    def pose(ns: int, p: np.ndarray) -> object:
        Point, Quat = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
        body = T["geometry_msgs/msg/Pose"](
            position=Point(x=p[0], y=p[1], z=p[2]), orientation=Quat(x=p[3], y=p[4], z=p[5], w=p[6])
        )
        return T["geometry_msgs/msg/PoseStamped"](header=header(ns), pose=body)

    messages: list[tuple[str, str, int, object]] = []
    for k, ns in enumerate(run.stamps.tolist()):
        messages.append(
            (
                "/vplan/joint_states",
                "sensor_msgs/msg/JointState",
                ns,
                joint_state(ns, run.joints[k]),
            )
        )
        messages.append(
            ("/vplan/ee_pose", "geometry_msgs/msg/PoseStamped", ns, pose(ns, run.poses[k]))
        )
        messages.append(
            ("/vplan/features", "std_msgs/msg/Float64MultiArray", ns, array(run.features[k]))
        )
        messages.append(
            (
                "/vplan/error_norm",
                "std_msgs/msg/Float64",
                ns,
                T["std_msgs/msg/Float64"](data=float(run.error_norms[k])),
            )
        )
    for j, ns in enumerate(run.reference_stamps.tolist()):
        messages.append(
            ("/vplan/reference", "std_msgs/msg/Float64MultiArray", ns, array(run.references[j]))
        )
    messages.sort(key=lambda m: m[2])
    messages = [m for m in messages if m[0] not in skip]

    if ros1:
        from rosbags.rosbag1 import Writer as Writer1

        with Writer1(path) as writer:
            conns = {}
            for topic, typ, _, _ in messages:
                if topic not in conns:
                    conns[topic] = writer.add_connection(topic, typ, typestore=store)
            for topic, typ, ns, msg in messages:
                writer.write(conns[topic], ns, store.serialize_ros1(msg, typ))
    else:
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        with Writer2(path, version=9, storage_plugin=plugin) as writer:
            conns = {}
            for topic, typ, _, _ in messages:
                if topic not in conns:
                    conns[topic] = writer.add_connection(topic, typ, typestore=store)
            for topic, typ, ns, msg in messages:
                writer.write(conns[topic], ns, store.serialize_cdr(msg, typ))
    return path
