"""The servo bag log: ROS1, bare mcap and ROS2 directory, read back by rosbags and mcap."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vplan_cli.errors import InputError
from vplan_cli.io.runlog import TOPICS, RunRecord, bag_kind, write_run_log
from vplan_cli.io.runlog_reader import read_run_log

NAMES = ("run.bag", "run.mcap", "run_dir")


def record(M: int = 60, N: int = 4, S: int = 5, seed: int = 0) -> RunRecord:
    rng = np.random.default_rng(seed)
    poses = np.tile(np.eye(4), (M, 1, 1))
    poses[:, :3, :3] = Rotation.random(M, random_state=seed).as_matrix()
    poses[:, :3, 3] = rng.normal(size=(M, 3))
    return RunRecord(
        stamps_ns=np.arange(M, dtype=np.int64) * 10_000_000,
        joint_names=[f"q{j + 1}" for j in range(6)],
        q=rng.normal(size=(M, 6)),
        dq=rng.normal(size=(M, 6)),
        poses=poses,
        features=rng.normal(-500, 100, size=(M, 2 * N)),
        reference_index=np.minimum(np.arange(M) // (M // S), S - 1),
        references=rng.normal(-500, 100, size=(S, 2 * N)),
        error_norm=rng.random(M),
    )


@pytest.mark.parametrize("name", NAMES)
def test_round_trip(tmp_path: Path, name: str) -> None:
    rec = record()
    path = tmp_path / name
    write_run_log(path, rec)
    log = read_run_log(path)
    assert list(log.joint_names) == rec.joint_names
    for topic in (log.joints, log.ee_pose, log.features, log.error_norm):
        np.testing.assert_array_equal(topic.stamps, rec.stamps_ns)
    np.testing.assert_array_equal(log.joints.values, rec.q)
    np.testing.assert_array_equal(log.joint_velocities.values, rec.dq)
    np.testing.assert_array_equal(log.features.values, rec.features)
    np.testing.assert_array_equal(log.error_norm.values[:, 0], rec.error_norm)
    np.testing.assert_array_equal(log.ee_pose.values[:, :3], rec.poses[:, :3, 3])
    R = Rotation.from_quat(log.ee_pose.values[:, 3:]).as_matrix()
    np.testing.assert_allclose(R, rec.poses[:, :3, :3], atol=1e-12)
    # the reference is published at the start and at every switch, stamped then
    switches = np.flatnonzero(np.diff(rec.reference_index, prepend=-1))
    np.testing.assert_array_equal(log.reference.stamps, rec.stamps_ns[switches])
    np.testing.assert_array_equal(
        log.reference.values, rec.references[rec.reference_index[switches]]
    )
    assert not list(tmp_path.glob(".*")), "temporary left behind"


def test_kinds_by_name(tmp_path: Path) -> None:
    assert [bag_kind(Path(n)) for n in NAMES] == ["ros1", "mcap-file", "ros2-dir"]
    write_run_log(tmp_path / "run_dir", record())
    assert (tmp_path / "run_dir" / "metadata.yaml").is_file()
    write_run_log(tmp_path / "run.mcap", record())
    assert (tmp_path / "run.mcap").is_file()
    assert (tmp_path / "run.mcap").read_bytes()[:5] == b"\x89MCAP"


def test_mcap_library_reads_the_file(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    rec = record()
    write_run_log(tmp_path / "run.mcap", rec)
    with (tmp_path / "run.mcap").open("rb") as handle:
        reader = make_reader(handle)
        summary = reader.get_summary()
        assert summary is not None
        channels = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert channels == {t: m for t, m in TOPICS.items()}
        assert all(c.message_encoding == "cdr" for c in summary.channels.values())
        counts: dict[str, int] = {}
        for _, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            assert message.log_time % 10_000_000 == 0
    assert counts["/vplan/features"] == len(rec.stamps_ns)
    assert counts["/vplan/reference"] == len(np.unique(rec.reference_index))


def test_refuses_to_replace_a_directory_that_is_not_a_bag(tmp_path: Path) -> None:
    victim = tmp_path / "data"
    victim.mkdir()
    (victim / "keep.txt").write_text("precious")
    with pytest.raises(InputError, match="not a ROS2 bag directory"):
        write_run_log(victim, record())
    assert (victim / "keep.txt").read_text() == "precious"
    (tmp_path / "x.bag").mkdir()
    with pytest.raises(InputError, match="is a directory"):
        write_run_log(tmp_path / "x.bag", record())


def test_replaces_an_earlier_log(tmp_path: Path) -> None:
    for name in NAMES:
        write_run_log(tmp_path / name, record(seed=1))
        write_run_log(tmp_path / name, record(seed=2))
        np.testing.assert_array_equal(read_run_log(tmp_path / name).joints.values, record(seed=2).q)


def test_failed_write_leaves_nothing(tmp_path: Path) -> None:
    bad = record()
    bad = RunRecord(**{**bad.__dict__, "reference_index": bad.reference_index + 100})
    for name in NAMES:
        with pytest.raises(IndexError):
            write_run_log(tmp_path / name, bad)
        assert not (tmp_path / name).exists()
    assert list(tmp_path.iterdir()) == []


def test_reader_errors(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file"):
        read_run_log(tmp_path / "missing.bag")
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"not a bag at all")
    with pytest.raises(InputError, match="cannot read bag"):
        read_run_log(junk)
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    other = tmp_path / "other.bag"
    with Writer(other) as writer:
        conn = writer.add_connection("/chatter", "std_msgs/msg/Float64", typestore=store)
        writer.write(
            conn,
            1,
            store.serialize_ros1(
                store.types["std_msgs/msg/Float64"](data=1.0), "std_msgs/msg/Float64"
            ),
        )
    with pytest.raises(
        InputError,
        match=r"no topic '/vplan/joint_states'.* in bag; topics in bag: /chatter \(std_msgs/msg/Float64\)",
    ):
        read_run_log(other)
