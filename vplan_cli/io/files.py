"""Validated reads of the JSON files, and the one output transaction of every command."""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import stat
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, TypeVar

from pydantic import BaseModel, ValidationError

from vplan_cli import interrupts
from vplan_cli.errors import InputError, StageError, UsageError

M = TypeVar("M", bound=BaseModel)


def describe_validation_error(err: ValidationError) -> str:
    """One line naming the first offending field and what is wrong with it."""
    first = err.errors()[0]
    loc = ".".join(str(part) for part in first["loc"])
    msg = str(first["msg"]).removeprefix("Value error, ")
    more = f" (and {err.error_count() - 1} more)" if err.error_count() > 1 else ""
    return f"{loc}: {msg}{more}" if loc else f"{msg}{more}"


def read_model(path: Path, model: type[M]) -> M:
    """Read and validate a JSON file; every problem is an :class:`InputError` naming the file."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        msg = "no such file"
        raise InputError(msg, path) from None
    except IsADirectoryError:
        msg = "is a directory, expected a JSON file"
        raise InputError(msg, path) from None
    except (OSError, UnicodeDecodeError) as err:
        msg = f"cannot read: {err}"
        raise InputError(msg, path) from None
    try:
        json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as err:
        msg = f"not valid JSON: {err.msg} at line {err.lineno} column {err.colno}"
        raise InputError(msg, path) from None
    except (ValueError, RecursionError) as err:
        raise InputError(str(err) or "nested too deeply", path) from None
    try:
        return model.model_validate_json(text)  # strict JSON: "12.5" is not a number
    except ValidationError as err:
        raise InputError(describe_validation_error(err), path) from None


@contextmanager
def c_library_stderr() -> Iterator[list[str]]:
    """Keep what C libraries print on file descriptor 2 (libpng's ``libpng error: ...``).

    The contract allows one stderr line; a decoder's own complaint becomes part of the
    message instead (the list is filled on exit).
    """
    import tempfile

    said: list[str] = []
    try:
        saved = os.dup(2)
    except OSError:  # no fd 2: nothing to keep
        yield said
        return
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield said
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            text = sink.read(4096).decode("utf-8", "replace")
            said.extend(line.strip() for line in text.splitlines() if line.strip())


def _reject_constant(name: str) -> float:
    msg = f"non-finite number {name} is not allowed"
    raise ValueError(msg)


# ----------------------------------------------------------------------------------------
# Outputs: all of a command's destinations, committed together or not at all

TMP_MARK = ".vplan-"
"""Temporaries are ``.<name>.vplan-<pid>-<random>.tmp`` (staged) or ``.old`` (replaced)."""

_TMP_RE = re.compile(r"^\.(?P<name>.+)\.vplan-(?P<pid>\d+)-[0-9a-f]+\.(?P<kind>tmp|old)$")


def is_ros2_bag_dir(path: Path) -> bool:
    """A directory holding nothing but a ROS2 bag (metadata.yaml and its storage files)."""
    try:
        names = [p.name for p in path.iterdir()]
    except OSError:
        return False
    storage = (".mcap", ".db3", ".db3-shm", ".db3-wal", ".db3-journal")
    return "metadata.yaml" in names and all(
        n == "metadata.yaml" or n.endswith(storage) for n in names
    )


@dataclass
class _Destination:
    path: Path
    option: str | None
    directory_kind: str | None = None
    own_kind: Callable[[Path], bool] | None = None
    stage_dir: Path | None = None
    backup: Path | None = None
    committed: bool = False
    target: Path | None = None  # a symlink's target: written through the link, as a shell does

    @property
    def where(self) -> Path:
        """The path the output is renamed onto (the link's target for a symlink)."""
        return self.path if self.target is None else self.target

    @property
    def staged(self) -> Path | None:
        return None if self.stage_dir is None else self.stage_dir / self.path.name

    def label(self) -> str:
        return f"{self.option} {self.path}" if self.option else str(self.path)


def _same(a: Path, b: Path) -> bool:
    """The same path, or the same file under two names (hard link, symlink)."""
    if a.resolve() == b.resolve():
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def _inside(inner: Path, outer: Path) -> bool:
    return inner.resolve().is_relative_to(outer.resolve())


def _remove(path: Path) -> None:
    """Remove a temporary this run made (file or directory); never fails."""
    try:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
    except OSError:
        pass


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True
    return True


def remove_stale_temporaries(dest: Path) -> None:
    """Remove the temporaries of ``dest`` left by vplan processes that no longer run (SIGKILL).

    A ``.old`` copy whose destination is missing (a commit killed between its renames) is
    put back instead.
    """
    try:
        entries = list(dest.parent.iterdir())
    except OSError:
        return
    for entry in entries:
        m = _TMP_RE.match(entry.name)
        if m is None or m["name"] != dest.name or _alive(int(m["pid"])):
            continue
        if m["kind"] == "old" and not os.path.lexists(dest):
            with suppress(OSError):
                os.rename(entry, dest)
                continue
        _remove(entry)


class Outputs:
    """The destinations of one command: checked first, staged beside them, renamed last.

    Declare every destination (:meth:`file`, :meth:`tree`) and input (:meth:`input`), then
    :meth:`check` (also done by the first :meth:`stage`), write each destination into the
    path :meth:`stage` returns, and :meth:`commit`. Leaving the ``with`` block without a
    commit (an error, SIGINT, SIGTERM) removes every temporary and leaves every destination
    as it was. A commit renames the old destinations aside, renames the new ones in, and
    puts the old ones back if a rename fails; it never removes a file it did not replace.

    Refused before anything is written: a destination that is one of the inputs (same path
    or same file) or lies inside an input directory, two destinations that are the same
    file, a destination whose parent is a file, an unwritable place, a file destination that
    is a directory, and a directory destination that exists and is not empty and not of its
    own kind (``own_kind``).
    """

    def __init__(self, inputs: Iterable[Path | None] = ()) -> None:
        self._inputs: list[tuple[Path, str | None]] = []
        self._dests: list[_Destination] = []
        self._made_dirs: list[Path] = []
        self._checked = False
        self._committed = False
        for path in inputs:
            if path is not None:
                self.input(path)

    # -- declaring ------------------------------------------------------------------------

    def input(self, path: Path, option: str | None = None) -> Path:
        """Declare a file or directory the command reads (no destination may be it)."""
        self._inputs.append((Path(path), option))
        return path

    def file(self, path: Path, option: str | None = None) -> Path:
        """Declare a destination that is a file (replaced if it exists)."""
        return self._declare(_Destination(Path(path), option))

    def tree(
        self,
        path: Path,
        kind: str,
        own_kind: Callable[[Path], bool],
        option: str | None = None,
    ) -> Path:
        """Declare a destination directory of ``kind`` (a ROS2 bag) that replaces only its kind."""
        return self._declare(_Destination(Path(path), option, kind, own_kind))

    def _declare(self, dest: _Destination) -> Path:
        if self._committed:
            msg = "outputs already committed"
            raise RuntimeError(msg)
        if dest.path.is_symlink():
            dest.target = Path(os.path.realpath(dest.path))
        self._dests.append(dest)
        if self._checked:
            self._check_one(dest, self._dests[:-1])
        return dest.path

    @property
    def paths(self) -> list[Path]:
        """The declared destinations, in order."""
        return [d.path for d in self._dests]

    # -- checking -------------------------------------------------------------------------

    def check(self) -> None:
        """Check every destination before anything is written.

        Raises:
            UsageError: a destination is an input, or two destinations are the same file.
            InputError: a parent is a file; a directory where a file goes; a non-empty
                directory that is not of the destination's kind.
            StageError: the place cannot be written.
        """
        for k, dest in enumerate(self._dests):
            self._check_one(dest, self._dests[:k])
        self._checked = True

    def _check_one(self, dest: _Destination, earlier: list[_Destination]) -> None:
        path = dest.path
        for src, option in self._inputs:
            what = f"the input {src}" if option is None else f"the input {option} {src}"
            if _same(path, src):
                msg = f"would overwrite {what} (the same file); write to another path"
                raise UsageError(msg, dest.label())
            if src.is_dir() and _inside(path, src):
                msg_0 = f"is inside {what}; write elsewhere"
                raise UsageError(msg_0, dest.label())
            if dest.directory_kind is not None and path.is_dir() and _inside(src, path):
                msg_0 = f"would replace a directory holding {what}"
                raise UsageError(msg_0, dest.label())
        for other in earlier:
            if _same(path, other.path):
                msg_0 = f"is also the output {other.label()}"
                raise UsageError(msg_0, dest.label())
            for inner, outer in ((dest, other), (other, dest)):
                if outer.directory_kind is not None and _inside(inner.path, outer.path):
                    msg_0 = (
                        f"{inner.label()} would lie inside the {outer.directory_kind} "
                        f"{outer.label()}; give them separate places"
                    )
                    raise UsageError(msg_0, dest.label())
        _check_kind(dest)
        parent = dest.where.parent
        while not os.path.lexists(parent) and parent != parent.parent:
            parent = parent.parent
        if not parent.is_dir():
            msg_0 = f"its parent {parent} is a file, not a directory"
            raise InputError(msg_0, dest.label())
        if not os.access(parent, os.W_OK | os.X_OK):
            why = "permission denied"
            with suppress(OSError):
                if os.statvfs(parent).f_flag & os.ST_RDONLY:
                    why = "a read-only file system"
            msg_0 = f"cannot write into {parent}: {why}"
            raise StageError(msg_0, dest.label())
        where = dest.where
        if dest.directory_kind is None:
            if where.is_dir():
                msg_0 = "is a directory; give a file name"
                raise InputError(msg_0, dest.label())
            return
        if where.is_dir() and not where.is_symlink():
            if any(where.iterdir()) and not (dest.own_kind and dest.own_kind(where)):
                msg = (
                    f"is a non-empty directory that is not a {dest.directory_kind}: not "
                    "replacing it (remove it or choose another name)"
                )
                raise InputError(msg, dest.label())
        elif os.path.lexists(where):
            msg_0 = f"exists and is not a {dest.directory_kind} directory"
            raise InputError(msg_0, dest.label())

    # -- staging --------------------------------------------------------------------------

    def _find(self, path: Path) -> _Destination:
        for dest in self._dests:
            if dest.path == Path(path):
                return dest
        msg = f"{path} is not a declared output"
        raise KeyError(msg)

    def _make_parents(self, directory: Path) -> None:
        missing = []
        while not os.path.lexists(directory):
            missing.append(directory)
            directory = directory.parent
        for new in reversed(missing):
            self._made_dirs.append(new)
            os.mkdir(new)

    def stage(self, path: Path) -> Path:
        """The temporary path to write the declared destination ``path`` to (not yet existing).

        The writer may make it a file or a directory; it is renamed onto ``path`` by
        :meth:`commit`.

        Raises:
            StageError: the temporary cannot be made.
        """
        if not self._checked:
            self.check()
        dest = self._find(path)
        if dest.stage_dir is not None:
            _remove(dest.stage_dir)
        try:
            with interrupts.deferred():
                self._make_parents(dest.where.parent)
                remove_stale_temporaries(dest.where)
                dest.stage_dir = _temporary(dest.where, "tmp")
                os.mkdir(dest.stage_dir)
        except OSError as err:
            msg = f"cannot write: {err.strerror or err}"
            raise StageError(msg, dest.path) from None
        staged = dest.staged
        assert staged is not None
        return staged

    def write_bytes(self, path: Path, data: bytes) -> None:
        """Stage ``data`` as the declared file ``path``."""
        staged = self.stage(path)
        try:
            staged.write_bytes(data)
        except OSError as err:
            msg = f"cannot write: {err.strerror or err}"
            raise StageError(msg, path) from None

    def write_text(self, path: Path, text: str) -> None:
        """Stage ``text`` (UTF-8) as the declared file ``path``."""
        self.write_bytes(path, text.encode("utf-8"))

    def write_model(self, path: Path, obj: BaseModel) -> None:
        """Stage a model as indented JSON."""
        self.write_text(path, obj.model_dump_json(indent=2, exclude_none=True) + "\n")

    # -- committing -----------------------------------------------------------------------

    def commit(self) -> None:
        """Rename every staged output onto its destination, all of them or none.

        Raises:
            StageError: a rename failed (every destination is as it was before).
            KeyboardInterrupt: a signal came before the commit (nothing is renamed).
        """
        interrupts.check()
        for dest in self._dests:
            staged = dest.staged
            if staged is None or not os.path.lexists(staged):
                msg = f"output {dest.path} was declared but not written"
                raise RuntimeError(msg)
        failed: tuple[_Destination, OSError] | None = None
        with interrupts.deferred():
            for dest in self._dests:
                try:
                    if os.path.lexists(dest.where):
                        dest.backup = _temporary(dest.where, "old")
                        os.rename(dest.where, dest.backup)
                    os.rename(_staged(dest), dest.where)
                    dest.committed = True
                except OSError as err:
                    failed = (dest, err)
                    break
            if failed is None and interrupts.received() is not None:
                self._roll_back()  # a signal during the renames: leave what was there
            elif failed is not None:
                self._roll_back()
            else:
                self._committed = True
                for dest in self._dests:
                    if dest.backup is not None:
                        _remove(dest.backup)
                    if dest.stage_dir is not None:
                        _remove(dest.stage_dir)
        if failed is not None:
            where, problem = failed
            msg_0 = (
                f"cannot write: {problem.strerror or type(problem).__name__} (nothing was written)"
            )
            raise StageError(
                msg_0,
                where.path,
            ) from None

    def _roll_back(self) -> None:
        for dest in reversed(self._dests):
            if dest.committed:
                _remove(dest.where)  # the new output this run wrote
                dest.committed = False
            if dest.backup is not None and os.path.lexists(dest.backup):
                with suppress(OSError):
                    os.rename(dest.backup, dest.where)
                dest.backup = None

    def abort(self) -> None:
        """Remove every temporary and every directory this run made; destinations untouched."""
        with interrupts.deferred():
            if not self._committed:
                self._roll_back()
            for dest in self._dests:
                if dest.stage_dir is not None:
                    _remove(dest.stage_dir)
                    dest.stage_dir = None
            if not self._committed:
                for made in reversed(self._made_dirs):
                    with suppress(OSError):
                        made.rmdir()  # only when empty: what this run made, no more
                self._made_dirs.clear()

    def __enter__(self) -> Outputs:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.abort()


_SPECIAL = (
    (stat.S_ISCHR, "character device"),
    (stat.S_ISBLK, "block device"),
    (stat.S_ISFIFO, "FIFO (named pipe)"),
    (stat.S_ISSOCK, "socket"),
)


_VIRTUAL = (Path("/proc"), Path("/sys"))
"""Kernel file systems: /dev/stdout links to /proc/self/fd/1, whose target a rename replaces."""


def _link_chain(path: Path, hops: int = 40) -> list[Path]:
    """``path`` (absolute) and every path its symlinks lead through."""
    chain = [Path(os.path.abspath(path))]
    for _ in range(hops):
        try:
            target = os.readlink(chain[-1])
        except OSError:
            break
        chain.append(Path(os.path.abspath(os.path.join(chain[-1].parent, target))))
    return chain


def _check_kind(dest: _Destination) -> None:
    """Refuse a destination that is (or links to) a device, a FIFO or a socket.

    Raises:
        InputError: naming what it is (outputs are renamed into place: renaming onto
            ``/dev/null`` would replace the device with a file).
    """
    if any(hop.is_relative_to(p) for hop in _link_chain(dest.path) for p in _VIRTUAL):
        msg = (
            "is a process's file or a kernel file (/proc, /sys, /dev/stdout): vplan writes "
            "regular files; give a file name"
        )
        raise InputError(msg, dest.label())
    try:
        mode = os.stat(dest.path).st_mode  # through links; a dangling link is created
    except OSError:
        return
    for test, kind in _SPECIAL:
        if test(mode):
            msg = (
                f"is a {kind}, not a regular file: vplan writes each output to a temporary "
                "and renames it into place; give a file name"
            )
            raise InputError(msg, dest.label())


def _temporary(dest: Path, kind: str) -> Path:
    name = f".{dest.name}{TMP_MARK}{os.getpid()}-{secrets.token_hex(4)}.{kind}"
    return dest.parent / name


def _staged(dest: _Destination) -> Path:
    staged = dest.staged
    assert staged is not None
    return staged


@contextmanager
def atomic_path(
    path: Path,
    inputs: Iterable[Path | None] = (),
    directory_kind: str | None = None,
    own_kind: Callable[[Path], bool] | None = None,
    outputs: Outputs | None = None,
) -> Iterator[Path]:
    """A temporary path for ``path`` (file, or directory of ``directory_kind``).

    With ``outputs``, ``path`` is staged in that command's transaction (declared there if it
    is not yet); without, a transaction of its own is committed when the block ends.
    """
    own = outputs is None
    outs = Outputs(inputs) if outputs is None else outputs
    try:
        if Path(path) not in outs.paths:
            if directory_kind is None:
                outs.file(path)
            else:
                outs.tree(path, directory_kind, own_kind or (lambda p: False))
        yield outs.stage(path)
        if own:
            outs.commit()
    finally:
        if own:
            outs.abort()


@contextmanager
def atomic_output(path: Path, mode: str = "w", outputs: Outputs | None = None) -> Iterator[IO[str]]:
    """A text handle on a temporary beside ``path``; renamed over ``path`` on success."""
    with atomic_path(path, outputs=outputs) as tmp:
        try:
            with tmp.open(mode, encoding="utf-8", newline="") as handle:
                yield handle
        except OSError as err:
            msg = f"cannot write: {err.strerror or err}"
            raise StageError(msg, path) from None


def write_model(path: Path, obj: BaseModel, outputs: Outputs | None = None) -> None:
    """Write a model as indented JSON, atomically (or staged in ``outputs``)."""
    with atomic_output(path, outputs=outputs) as handle:
        handle.write(obj.model_dump_json(indent=2, exclude_none=True))
        handle.write("\n")
