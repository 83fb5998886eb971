"""The output transaction (io/files.Outputs): all or nothing, checked first, nothing left behind.

Fault injection: every ``os.rename`` and ``os.mkdir`` of a commit is made to fail in turn, and
every stage of a write; after each, every old file must be intact and no temporary left.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from vplan_cli import interrupts
from vplan_cli.errors import InputError, StageError, UsageError
from vplan_cli.io.files import TMP_MARK, Outputs, is_ros2_bag_dir, remove_stale_temporaries


def snapshot(root: Path) -> dict[str, bytes | None]:
    """Every path under ``root`` with its content (None for a directory)."""
    return {
        str(p.relative_to(root)): (None if p.is_dir() else p.read_bytes())
        for p in sorted(root.rglob("*"))
    }


def temporaries(root: Path) -> list[Path]:
    return [p for p in root.rglob("*") if TMP_MARK in p.name]


def _old_state(root: Path) -> None:
    (root / "a.json").write_text("old a")
    (root / "bag").mkdir()
    (root / "bag" / "metadata.yaml").write_text("old metadata")
    (root / "bag" / "bag_0.mcap").write_bytes(b"old mcap")
    (root / "keep.txt").write_text("not ours")


def _transaction(root: Path) -> Outputs:
    outs = Outputs(inputs=[root / "in.json"])
    outs.file(root / "a.json", "--out")
    outs.file(root / "new" / "deeper" / "b.csv", "--out")
    outs.tree(root / "bag", "ROS2 bag", is_ros2_bag_dir, "--bag")
    return outs


def _write_all(outs: Outputs, root: Path) -> None:
    outs.write_text(root / "a.json", "new a")
    outs.write_text(root / "new" / "deeper" / "b.csv", "new b")
    bag = outs.stage(root / "bag")
    bag.mkdir()
    (bag / "metadata.yaml").write_text("new metadata")
    (bag / "bag_0.mcap").write_bytes(b"new mcap")


def test_commit_replaces_every_output_and_leaves_the_rest(tmp_path: Path) -> None:
    _old_state(tmp_path)
    with _transaction(tmp_path) as outs:
        _write_all(outs, tmp_path)
        assert (tmp_path / "a.json").read_text() == "old a"  # nothing before the commit
        assert not (tmp_path / "new" / "deeper" / "b.csv").exists()
        outs.commit()
    assert (tmp_path / "a.json").read_text() == "new a"
    assert (tmp_path / "new" / "deeper" / "b.csv").read_text() == "new b"
    assert (tmp_path / "bag" / "bag_0.mcap").read_bytes() == b"new mcap"
    assert (tmp_path / "keep.txt").read_text() == "not ours"
    assert temporaries(tmp_path) == []


def _failing(real: Callable[..., Any], fail_at: int, counter: list[int]) -> Callable[..., Any]:
    def wrapped(*args: Any, **kwargs: Any) -> Any:
        counter[0] += 1
        if counter[0] == fail_at:
            raise PermissionError(13, "Permission denied")
        return real(*args, **kwargs)

    return wrapped


@pytest.mark.parametrize("call", ["rename", "mkdir"])
def test_a_failure_at_every_step_leaves_the_old_files(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, call: str
) -> None:
    real = getattr(os, call)
    counts: list[int] = []
    for fail_at in range(1, 12):
        root = tmp_path / f"{call}{fail_at}"
        root.mkdir()
        _old_state(root)
        before = snapshot(root)
        counter = [0]
        monkeypatch.setattr(os, call, _failing(real, fail_at, counter))
        failure: StageError | PermissionError | None = None
        try:
            with _transaction(root) as outs:
                _write_all(outs, root)
                outs.commit()
        except (StageError, PermissionError) as err:  # the commit's, or the writer's own
            failure = err
        if failure is not None:
            assert "Permission denied" in str(failure)
            if isinstance(failure, StageError):
                assert TMP_MARK not in str(failure)  # never a temporary's name in a message
            monkeypatch.setattr(os, call, real)
            assert snapshot(root) == before, f"{call} #{fail_at}"
        else:
            monkeypatch.setattr(os, call, real)
            assert (root / "a.json").read_text() == "new a"
        assert temporaries(root) == [], f"{call} #{fail_at}"
        counts.append(counter[0])
    assert max(counts) < 11, "every step of the commit was made to fail once"


def test_an_exception_while_writing_leaves_nothing(tmp_path: Path) -> None:
    _old_state(tmp_path)
    before = snapshot(tmp_path)

    def fail_while_writing() -> None:
        with _transaction(tmp_path) as outs:
            outs.write_text(tmp_path / "a.json", "new a")
            msg = "the writer failed"
            raise RuntimeError(msg)

    with pytest.raises(RuntimeError, match="the writer failed"):
        fail_while_writing()
    assert snapshot(tmp_path) == before
    assert not (tmp_path / "new").exists()  # the directories it made are gone too


def test_a_signal_before_the_commit_commits_nothing(tmp_path: Path) -> None:
    _old_state(tmp_path)
    before = snapshot(tmp_path)

    def signal_while_writing() -> None:
        with _transaction(tmp_path) as outs:
            _write_all(outs, tmp_path)
            os.kill(os.getpid(), signal.SIGTERM)  # raises here, in the handler

    def commit_after_a_swallowed_signal() -> None:
        with _transaction(tmp_path) as outs:
            _write_all(outs, tmp_path)
            # a signal swallowed by a finaliser: recorded, never raised (no public setter)
            interrupts._received = signal.SIGINT  # noqa: SLF001
            outs.commit()

    interrupts.install()
    try:
        with pytest.raises(KeyboardInterrupt):
            signal_while_writing()
        assert interrupts.exit_code() == 143
        interrupts.reset()
        with pytest.raises(KeyboardInterrupt):
            commit_after_a_swallowed_signal()
    finally:
        interrupts.reset()
    assert snapshot(tmp_path) == before
    assert temporaries(tmp_path) == []


def test_destinations_are_checked_before_anything_is_written(tmp_path: Path) -> None:
    src = tmp_path / "in.json"
    src.write_text("input")
    os.link(src, tmp_path / "hard.json")
    (tmp_path / "link.json").symlink_to(src)
    (tmp_path / "afile").write_text("x")
    (tmp_path / "adir").mkdir()
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("mine")
    cases: list[tuple[Callable[[Outputs], object], type[Exception], str]] = [
        (lambda o: o.file(src, "--out"), UsageError, "would overwrite the input"),
        (lambda o: o.file(tmp_path / "hard.json"), UsageError, "the same file"),
        (lambda o: o.file(tmp_path / "link.json"), UsageError, "the same file"),
        (lambda o: o.file(tmp_path / "afile" / "x.json"), InputError, "is a file"),
        (lambda o: o.file(tmp_path / "adir"), InputError, "is a directory"),
        (lambda o: o.tree(tmp_path / "busy", "ROS2 bag", is_ros2_bag_dir), InputError, "not a"),
        (lambda o: o.tree(tmp_path / "afile", "ROS2 bag", is_ros2_bag_dir), InputError, "exists"),
    ]
    before = snapshot(tmp_path)
    for declare, error, match in cases:
        outs = Outputs(inputs=[src])
        outs.file(tmp_path / "fine.json")
        declare(outs)
        with pytest.raises(error, match=match), outs:
            outs.check()
        assert snapshot(tmp_path) == before
    outs = Outputs()
    outs.file(tmp_path / "x.json", "--out")
    outs.file(tmp_path / "." / "x.json", "--summary")
    with pytest.raises(UsageError, match="is also the output --out"):
        outs.check()
    bagdir = tmp_path / "bagin"
    bagdir.mkdir()
    outs = Outputs(inputs=[bagdir])
    outs.file(bagdir / "capture.json")
    with pytest.raises(UsageError, match="inside the input"):
        outs.check()


def test_unwritable_place_is_refused_first(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, m: False if Path(p) == tmp_path else real(p, m))
    outs = Outputs()
    outs.file(tmp_path / "sub" / "x.json", "--out")
    with pytest.raises(StageError, match="permission denied"):
        outs.check()
    assert list(tmp_path.iterdir()) == []


def test_stale_temporaries_of_dead_processes_are_removed(tmp_path: Path) -> None:
    dest = tmp_path / "t.csv"
    dest.write_text("current")
    dead = 2**22 + 12345  # above the default pid_max: no such process
    stale = tmp_path / f".t.csv{TMP_MARK}{dead}-abcd0123.tmp"
    stale.mkdir()
    (stale / "t.csv").write_text("half")
    live = tmp_path / f".t.csv{TMP_MARK}{os.getpid()}-abcd0123.tmp"
    live.mkdir()
    other = tmp_path / ".t.csv.unrelated"
    other.write_text("not ours")
    remove_stale_temporaries(dest)
    assert not stale.exists()
    assert live.exists()
    assert other.exists()
    lost = tmp_path / "u.csv"
    backup = tmp_path / f".u.csv{TMP_MARK}{dead}-abcd0123.old"
    backup.write_text("old u")
    remove_stale_temporaries(lost)  # a commit killed between its renames: put it back
    assert lost.read_text() == "old u"


def test_devices_fifos_and_process_files_are_refused(tmp_path: Path) -> None:
    """A rename onto ``/dev/null`` or a FIFO would replace it with a file: refused first."""
    os.mkfifo(tmp_path / "fifo")
    cases: list[tuple[Path, str]] = [(tmp_path / "fifo", "FIFO"), (Path("/dev/null"), "device")]
    (tmp_path / "stdout").symlink_to("/proc/self/fd/1")  # as /dev/stdout is
    cases += [(tmp_path / "stdout", "process"), (Path("/proc/vplan.csv"), "process")]
    for path, what in cases:
        with Outputs() as outs:
            outs.file(path, "--out")
            with pytest.raises(InputError, match=what):
                outs.check()
        assert sorted(p.name for p in tmp_path.iterdir()) == ["fifo", "stdout"]
        assert (tmp_path / "fifo").is_fifo()
        assert (tmp_path / "stdout").is_symlink()
    assert Path("/dev/null").is_char_device()


def test_a_symlinked_output_is_written_through_to_its_target(tmp_path: Path) -> None:
    """As a shell's ``>`` does: the link stays a link, its target gets the new content."""
    (tmp_path / "real.csv").write_text("old")
    (tmp_path / "link.csv").symlink_to("real.csv")
    (tmp_path / "dangling.csv").symlink_to("sub/new.csv")
    with Outputs() as outs:
        outs.file(tmp_path / "link.csv", "--out")
        outs.file(tmp_path / "dangling.csv", "--summary")
        outs.write_text(tmp_path / "link.csv", "new")
        outs.write_text(tmp_path / "dangling.csv", "made")
        outs.commit()
    assert (tmp_path / "link.csv").is_symlink()
    assert (tmp_path / "real.csv").read_text() == "new"
    assert (tmp_path / "sub" / "new.csv").read_text() == "made"
    assert not temporaries(tmp_path)


@pytest.mark.parametrize("at", [1, 2, 3])
def test_a_signal_during_the_renames_puts_everything_back(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, at: int
) -> None:
    """SIGTERM between two renames of the commit: the renames finish, then are rolled back."""
    _old_state(tmp_path)
    before = snapshot(tmp_path)
    real_rename = os.rename
    count = [0]

    def rename(a: Any, b: Any) -> None:
        count[0] += 1
        if count[0] == at:
            os.kill(os.getpid(), signal.SIGTERM)  # deferred: recorded, raised after the block
        real_rename(a, b)

    old = interrupts.install()
    try:
        with _transaction(tmp_path) as outs:
            _write_all(outs, tmp_path)
            monkeypatch.setattr(os, "rename", rename)
            with pytest.raises(KeyboardInterrupt):
                outs.commit()
    finally:
        monkeypatch.setattr(os, "rename", real_rename)
        interrupts.reset()
        interrupts.restore(old)
    assert count[0] >= at
    assert snapshot(tmp_path) == before
    assert temporaries(tmp_path) == []


def test_a_signal_after_the_last_commit_is_ignored(tmp_path: Path) -> None:
    """Only the report is left: the committed outputs stand and the command ends normally."""
    old = interrupts.install()
    try:
        with Outputs() as outs:
            outs.file(tmp_path / "a.json", "--out")
            outs.write_text(tmp_path / "a.json", "new")
            outs.commit()
        interrupts.finished()
        os.kill(os.getpid(), signal.SIGINT)  # no KeyboardInterrupt
        assert interrupts.received() is None
    finally:
        interrupts.reset()
        interrupts.restore(old)
    assert (tmp_path / "a.json").read_text() == "new"
