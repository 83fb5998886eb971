"""read_run_log against bags of known content written with rosbags' own writers."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.io.runlog_samples import (
    SampleRun,
    array_msg,
    run_messages,
    sample_run,
    typestore_for,
    write_bag,
    write_sample_bag,
)
from vplan_cli.errors import InputError
from vplan_cli.io.runlog_reader import RUN_TOPICS, RunLog, read_run_log


def _assert_equal(log: RunLog, run: SampleRun, path: Path) -> None:
    assert log.source == path
    assert log.start_ns == int(run.stamps[0])
    assert log.joint_names == ("q1", "q2", "q3", "q4", "q5", "q6")
    np.testing.assert_array_equal(log.joints.stamps, run.stamps)
    np.testing.assert_array_equal(log.joints.values, run.joints)
    np.testing.assert_array_equal(log.ee_pose.values, run.poses)
    np.testing.assert_array_equal(log.positions(), run.poses[:, :3])
    np.testing.assert_array_equal(log.quaternions(), run.poses[:, 3:])
    np.testing.assert_array_equal(log.features.stamps, run.stamps)
    np.testing.assert_array_equal(log.features.values, run.features)
    np.testing.assert_array_equal(
        log.feature_points(), run.features.reshape(len(run.stamps), -1, 2)
    )
    np.testing.assert_array_equal(log.reference.stamps, run.reference_stamps)
    np.testing.assert_array_equal(log.reference.values, run.references)
    np.testing.assert_array_equal(log.error_norm.values[:, 0], run.error_norms)
    assert log.feature_count == run.features.shape[1] // 2


@pytest.mark.parametrize(
    ("name", "storage"),
    [("run.bag", "mcap"), ("run.mcap", "mcap"), ("run_dir", "mcap"), ("run_db", "sqlite3")],
)
def test_round_trip_every_bag_kind(tmp_path: Path, name: str, storage: str) -> None:
    run = sample_run(iterations=30, features=8, periods=3)
    path = write_sample_bag(tmp_path / name, run, storage=storage)
    _assert_equal(read_run_log(path), run, path)


def test_bare_mcap_file(tmp_path: Path) -> None:
    run = sample_run(iterations=12, features=3, periods=2, seed=4)
    bag = write_sample_bag(tmp_path / "bag", run)
    bare = tmp_path / "bare.mcap"
    shutil.copy(bag / "bag.mcap", bare)
    _assert_equal(read_run_log(bare), run, bare)


@settings(
    max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    iterations=st.integers(1, 25),
    features=st.integers(1, 6),
    periods=st.integers(1, 5),
    seed=st.integers(0, 2**16),
    ros1=st.booleans(),
)
def test_round_trip_any_size(
    tmp_path_factory: pytest.TempPathFactory,
    iterations: int,
    features: int,
    periods: int,
    seed: int,
    ros1: bool,
) -> None:
    periods = min(periods, iterations)
    run = sample_run(iterations=iterations, features=features, periods=periods, seed=seed)
    path = tmp_path_factory.mktemp("bags") / ("run.bag" if ros1 else "run.mcap")
    _assert_equal(read_run_log(write_sample_bag(path, run)), run, path)


@pytest.mark.parametrize("name", ["run.bag", "run.mcap"])
def test_missing_topic_lists_the_topics_there(tmp_path: Path, name: str) -> None:
    path = write_sample_bag(tmp_path / name, sample_run(), skip=("/vplan/reference",))
    with pytest.raises(
        InputError, match="no topic '/vplan/reference' in bag; topics in bag: "
    ) as info:
        read_run_log(path)
    assert info.value.source == str(path)
    for topic, typ in RUN_TOPICS.items():
        if topic != "/vplan/reference":
            assert f"{topic} ({typ})" in info.value.message


def test_topic_not_asked_for_may_be_missing(tmp_path: Path) -> None:
    path = write_sample_bag(tmp_path / "run.bag", sample_run(), skip=("/vplan/error_norm",))
    topics = [t for t in RUN_TOPICS if t != "/vplan/error_norm"]
    log = read_run_log(path, topics=topics)
    assert len(log.error_norm) == 0
    assert log.error_norm.values.shape == (0, 1)


def test_topic_of_the_wrong_type(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    store = typestore_for(path)
    messages = [m for m in run_messages(store, sample_run()) if m[0] != "/vplan/error_norm"]
    messages.append(
        ("/vplan/error_norm", "std_msgs/msg/Float64MultiArray", 5, array_msg(store, np.ones(2)))
    )
    write_bag(path, sorted(messages, key=lambda m: m[2]), store)
    with pytest.raises(
        InputError,
        match="'/vplan/error_norm' has type std_msgs/msg/Float64MultiArray, "
        "expected std_msgs/msg/Float64",
    ):
        read_run_log(path)


def test_features_of_different_sizes(tmp_path: Path) -> None:
    path = tmp_path / "run.bag"
    store = typestore_for(path)
    messages = run_messages(store, sample_run(features=4))
    i = next(k for k, m in enumerate(messages) if m[0] == "/vplan/features")
    topic, typ, ns, _ = messages[i]
    messages[i] = (topic, typ, ns, array_msg(store, np.ones(6)))
    write_bag(path, messages, store)
    with pytest.raises(
        InputError, match=r"'/vplan/features': messages of different sizes \[6, 8\]"
    ):
        read_run_log(path)


def test_reference_size_differs_from_features(tmp_path: Path) -> None:
    path = tmp_path / "run.bag"
    store = typestore_for(path)
    messages = [
        m for m in run_messages(store, sample_run(features=4)) if m[0] != "/vplan/reference"
    ]
    messages.append(
        ("/vplan/reference", "std_msgs/msg/Float64MultiArray", 0, array_msg(store, np.ones(6)))
    )
    write_bag(path, sorted(messages, key=lambda m: m[2]), store)
    with pytest.raises(
        InputError, match="'/vplan/reference' has 6 values per message, '/vplan/features' has 8"
    ):
        read_run_log(path)


def test_odd_feature_count(tmp_path: Path) -> None:
    path = tmp_path / "run.bag"
    store = typestore_for(path)
    messages = [
        m
        for m in run_messages(store, sample_run(features=2))
        if m[0] not in ("/vplan/features", "/vplan/reference")
    ]
    messages.append(
        ("/vplan/features", "std_msgs/msg/Float64MultiArray", 0, array_msg(store, np.ones(3)))
    )
    messages.append(
        ("/vplan/reference", "std_msgs/msg/Float64MultiArray", 0, array_msg(store, np.ones(3)))
    )
    write_bag(path, sorted(messages, key=lambda m: m[2]), store)
    with pytest.raises(InputError, match="3 values, expected u, v pairs"):
        read_run_log(path)


def test_topic_without_messages(tmp_path: Path) -> None:
    from rosbags.rosbag1 import Writer

    path = write_sample_bag(tmp_path / "src.bag", sample_run(), skip=("/vplan/error_norm",))
    store = typestore_for(path)
    # a connection for /vplan/error_norm with no message on it
    out = tmp_path / "run.bag"
    with Writer(out) as writer:
        conns = {}
        for topic, typ, ns, msg in run_messages(store, sample_run()):
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, typ, typestore=store)
            if topic != "/vplan/error_norm":
                writer.write(conns[topic], ns, store.serialize_ros1(msg, typ))
    with pytest.raises(
        InputError, match="no messages for topic '/vplan/error_norm' in bag"
    ) as info:
        read_run_log(out)
    assert info.value.source == str(out)


def _garbage(path: Path) -> None:
    path.write_bytes(b"this is not a bag at all")


def _empty(path: Path) -> None:
    path.write_bytes(b"")


def _truncated(path: Path) -> None:
    src = write_sample_bag(path.parent / f"full{path.suffix}", sample_run(iterations=60))
    data = (src / f"{src.name}.mcap").read_bytes() if src.is_dir() else src.read_bytes()
    path.write_bytes(data[: len(data) // 2])


@pytest.mark.parametrize("suffix", [".bag", ".mcap"])
@pytest.mark.parametrize("make", [_garbage, _empty, _truncated])
def test_unreadable_bag_is_one_input_error(
    tmp_path: Path, suffix: str, make: Callable[[Path], None]
) -> None:
    path = tmp_path / f"run{suffix}"
    make(path)
    with pytest.raises(InputError, match="cannot read bag: ") as info:
        read_run_log(path)
    assert info.value.source == str(path)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda p: None, "no such file or directory"),
        (lambda p: p.mkdir(), "not a ROS2 bag directory: it has no metadata.yaml"),
        (lambda p: p.write_text("a,b\n"), "not a bag: expected a ROS1 \\*.bag"),
    ],
)
def test_not_a_bag(tmp_path: Path, make: Callable[[Path], object], message: str) -> None:
    path = tmp_path / "run.csv"
    make(path)
    with pytest.raises(InputError, match=message) as info:
        read_run_log(path)
    assert info.value.source == str(path)


def test_unknown_topic_asked_for_is_a_programming_error(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="/vplan/nope"):
        read_run_log(tmp_path / "x.bag", topics=["/vplan/nope"])


@pytest.mark.parametrize("name", ["run.bag", "run.mcap", "run_dir"])
def test_reads_what_vplan_servo_writes(tmp_path: Path, name: str) -> None:
    """The contract between the servo's writer (vplan_cli.io.runlog) and this reader."""
    from scipy.spatial.transform import Rotation

    from vplan_cli.io.runlog import RunRecord, write_run_log
    from vplan_cli.plots import run_metrics as rm

    rng = np.random.default_rng(11)
    M, N, S = 30, 4, 5
    poses = np.tile(np.eye(4), (M, 1, 1))
    poses[:, :3, :3] = Rotation.from_rotvec(rng.uniform(-1.5, 1.5, (M, 3))).as_matrix()
    poses[:, :3, 3] = rng.uniform(-1, 1, (M, 3))
    index = np.repeat([1, 2, 4, 4, 4, 4], 5)  # starts at reference 1 and skips 3, as a servo may
    record = RunRecord(
        stamps_ns=np.arange(M, dtype=np.int64) * 10_000_000,
        joint_names=[f"q{j + 1}" for j in range(6)],
        q=rng.uniform(-3, 3, (M, 6)),
        dq=rng.uniform(-1, 1, (M, 6)),
        poses=poses,
        features=rng.uniform(-900, -300, (M, 2 * N)),
        reference_index=index,
        references=rng.uniform(-900, -300, (S, 2 * N)),
        error_norm=rng.uniform(0, 10, M),
    )
    path = tmp_path / name
    write_run_log(path, record)
    log = read_run_log(path)
    np.testing.assert_array_equal(log.joints.values, record.q)
    np.testing.assert_array_equal(log.joints.stamps, record.stamps_ns)
    assert log.joint_names == tuple(record.joint_names)
    np.testing.assert_array_equal(log.positions(), poses[:, :3, 3])
    np.testing.assert_allclose(
        rm.quaternion_matrices(log.quaternions()), poses[:, :3, :3], atol=1e-12
    )
    np.testing.assert_array_equal(log.features.values, record.features)
    np.testing.assert_array_equal(log.error_norm.values[:, 0], record.error_norm)
    np.testing.assert_array_equal(log.reference.values, record.references[[1, 2, 4]])
    # the periods found from the log are the servo's own reference switches
    active = rm.active_references(log.features.stamps, log.reference.stamps)
    periods = rm.regulation_periods(log.features.values, log.reference.values, active)
    assert [(p.first, p.last) for p in periods] == [(0, 4), (5, 9), (10, 29)]
