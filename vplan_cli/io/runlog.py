"""The bag log of a servo run (docs/contract.md): the writer (``runlog_reader`` reads it back).

The kind of bag follows the output name: ``*.bag`` a ROS1 bag; ``*.mcap`` a bare ROS2
mcap file (the storage file of a rosbag2 bag, readable by rosbags and by the ``mcap``
library); any other name a ROS2 bag directory with mcap storage. Topics:

============================  ====================================================
``/vplan/joint_states``       ``sensor_msgs/msg/JointState`` (position, velocity)
``/vplan/ee_pose``            ``geometry_msgs/msg/PoseStamped`` (frame ``base``)
``/vplan/features``           ``std_msgs/msg/Float64MultiArray`` (u0, v0, u1, v1, ...)
``/vplan/reference``          ``std_msgs/msg/Float64MultiArray``, published at the start
                              and whenever the regulated reference changes
``/vplan/error_norm``         ``std_msgs/msg/Float64`` (px, against that reference)
============================  ====================================================

Every message of iteration ``k`` is stamped ``k Δt`` (header stamp and record time), one
simulated clock for all topics. rosbags is imported inside the functions only.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from vplan_cli.errors import InputError, StageError
from vplan_cli.io.bags import BagStorage, header, open_writer, write_failures, writing_typestore
from vplan_cli.io.files import Outputs, atomic_path, is_ros2_bag_dir

if TYPE_CHECKING:
    from rosbags.typesys.store import Msg
from vplan_cli.io.runlog_reader import (
    EE_POSE,
    ERROR_NORM,
    FEATURES,
    JOINT_STATES,
    REFERENCE,
    RUN_TOPICS,
)

TOPICS = RUN_TOPICS
BASE_FRAME = "base"

BagKind = Literal["ros1", "mcap-file", "ros2-dir"]


def bag_kind(path: Path) -> BagKind:
    """The bag format a log path names (docs/contract.md: by the name)."""
    if path.suffix == ".bag":
        return "ros1"
    if path.suffix == ".mcap":
        return "mcap-file"
    return "ros2-dir"


@dataclass(frozen=True)
class RunRecord:
    """What a servo log holds, one row per iteration.

    Attributes:
        stamps_ns: (M,) simulated clock, ns.
        joint_names: n joint names.
        q: (M, n) joint positions, rad.
        dq: (M, n) joint velocities, rad/s.
        poses: (M, 4, 4) end-effector poses in the base frame.
        features: (M, 2N) pixels ``u0, v0, ...`` in id order.
        reference_index: (M,) reference regulated at each iteration.
        references: (S, 2N) the reference images, indexed by ``reference_index``.
        error_norm: (M,) px.
    """

    stamps_ns: np.ndarray
    joint_names: list[str]
    q: np.ndarray
    dq: np.ndarray
    poses: np.ndarray
    features: np.ndarray
    reference_index: np.ndarray
    references: np.ndarray
    error_norm: np.ndarray


def _storage(kind: BagKind) -> BagStorage:
    """The storage of a log kind: ROS1, or mcap for both ROS2 forms."""
    return "ros1" if kind == "ros1" else "mcap"


def _quaternions(poses: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return np.asarray(Rotation.from_matrix(poses[:, :3, :3]).as_quat())  # x, y, z, w


def check_log_target(path: Path) -> None:
    """Refuse a log path that would replace something that is not a bag.

    Raises:
        InputError: ``path`` is an existing directory where a file bag is asked for, an
            existing directory that is not a ROS2 bag, or a name with another suffix
            (``run.json`` would become a bag directory).
    """
    if path.is_dir():
        if bag_kind(path) != "ros2-dir":
            msg = "is a directory, expected a bag file name"
            raise InputError(msg, path)
        if any(path.iterdir()) and not is_ros2_bag_dir(path):
            msg = "exists and is not a ROS2 bag directory: not overwriting"
            raise InputError(msg, path)
    elif path.suffix not in ("", ".bag", ".mcap"):
        msg = (
            f"a bag log is named *.bag (ROS1), *.mcap (ROS2 file) or without a suffix "
            f"(ROS2 directory), not *{path.suffix}"
        )
        raise InputError(msg, path)


def write_run_log(
    path: Path,
    record: RunRecord,
    progress: Callable[[int, int], None] | None = None,
    outputs: Outputs | None = None,
) -> None:
    """Write ``record`` as a bag at ``path`` atomically (a temp path renamed at the end).

    Args:
        path: output; its name selects the format (:func:`bag_kind`).
        record: the run.
        progress: called as ``progress(done, total)`` every few hundred iterations.
        outputs: the command's transaction to stage the bag in (committed by the caller).

    Raises:
        InputError: ``path`` is an existing directory that is not a ROS2 bag, or an
            existing directory where a file bag is asked for.
        StageError: the bag cannot be written.
    """
    check_log_target(path)
    kind = bag_kind(path)
    try:
        directory_kind = "ROS2 bag" if kind == "ros2-dir" else None
        with atomic_path(
            path, directory_kind=directory_kind, own_kind=is_ros2_bag_dir, outputs=outputs
        ) as tmp:
            if kind == "ros1" or kind == "ros2-dir":
                _write(tmp, kind, record, progress)
            else:
                bagdir = tmp.parent / "rosbag2"
                _write(bagdir, kind, record, progress)
                (bagdir / "rosbag2.mcap").replace(tmp)
                shutil.rmtree(bagdir)
    except OSError as err:
        msg = f"cannot write bag: {err.strerror or type(err).__name__}"
        raise StageError(msg, path) from None
    except write_failures() as err:
        msg = f"cannot write bag: {type(err).__name__}"
        raise StageError(msg, path) from None


def _write(
    path: Path, kind: BagKind, rec: RunRecord, progress: Callable[[int, int], None] | None
) -> None:
    storage = _storage(kind)
    store = writing_typestore(storage)
    T = store.types
    JointState, PoseStamped = T["sensor_msgs/msg/JointState"], T["geometry_msgs/msg/PoseStamped"]
    Pose, Point, Quat = (
        T["geometry_msgs/msg/Pose"],
        T["geometry_msgs/msg/Point"],
        T["geometry_msgs/msg/Quaternion"],
    )
    Arr, Layout, Dim = (
        T["std_msgs/msg/Float64MultiArray"],
        T["std_msgs/msg/MultiArrayLayout"],
        T["std_msgs/msg/MultiArrayDimension"],
    )
    F64 = T["std_msgs/msg/Float64"]
    ros1 = kind == "ros1"
    serialize = store.serialize_ros1 if ros1 else store.serialize_cdr
    M, width = rec.features.shape
    layout = Layout(
        dim=[Dim(label="points", size=width // 2, stride=width), Dim(label="uv", size=2, stride=2)],
        data_offset=0,
    )
    quats = _quaternions(rec.poses)
    effort = np.zeros(0)

    def stamped(ns: int, frame: str) -> Msg:
        return header(store, storage, ns, frame)

    writer = open_writer(path, storage)
    with writer:
        conns = {
            topic: writer.add_connection(topic, msgtype, typestore=store)
            for topic, msgtype in TOPICS.items()
        }
        last_ref = -1
        for k in range(M):
            ns = int(rec.stamps_ns[k])
            p = rec.poses[k]
            msgs: list[tuple[str, Any]] = [
                (
                    JOINT_STATES,
                    JointState(
                        header=stamped(ns, ""),
                        name=rec.joint_names,
                        position=rec.q[k],
                        velocity=rec.dq[k],
                        effort=effort,
                    ),
                ),
                (
                    EE_POSE,
                    PoseStamped(
                        header=stamped(ns, BASE_FRAME),
                        pose=Pose(
                            position=Point(x=float(p[0, 3]), y=float(p[1, 3]), z=float(p[2, 3])),
                            orientation=Quat(
                                x=float(quats[k, 0]),
                                y=float(quats[k, 1]),
                                z=float(quats[k, 2]),
                                w=float(quats[k, 3]),
                            ),
                        ),
                    ),
                ),
                (FEATURES, Arr(layout=layout, data=rec.features[k])),
            ]
            ref = int(rec.reference_index[k])
            if ref != last_ref:
                msgs.append((REFERENCE, Arr(layout=layout, data=rec.references[ref])))
                last_ref = ref
            msgs.append((ERROR_NORM, F64(data=float(rec.error_norm[k]))))
            for topic, msg in msgs:
                writer.write(conns[topic], ns, serialize(msg, TOPICS[topic]))
            if progress is not None and (k % 500 == 0 or k == M - 1):
                progress(k + 1, M)
