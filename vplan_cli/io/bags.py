"""The one bag layer under the camera bags (``imagebag``) and the servo logs (``runlog*``).

Typestores, headers, writers, readers, and the one way bag errors are reported: an
:class:`~vplan_cli.errors.InputError` whose source is the bag's path, one line, the
named rosbags errors caught (never a bare ``Exception``). rosbags is imported inside the
functions only (stages that do not read bags do not import it).
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import TYPE_CHECKING, Final, Literal

from vplan_cli.errors import InputError

if TYPE_CHECKING:
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import Connection
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import Writer as Writer2
    from rosbags.typesys.store import Msg, Typestore

BagStorage = Literal["ros1", "mcap", "sqlite3"]
"""How a bag is stored: a ROS1 ``*.bag``, or a ROS2 bag with mcap or sqlite3 storage."""

ROS2_BAG_VERSION: Final = 9
"""rosbag2 metadata version written (Jazzy's; readable by rosbags and by ``ros2 bag``)."""

SHORT_NAME_PACKAGES = ("sensor_msgs", "std_msgs", "builtin_interfaces", "geometry_msgs")
"""Packages whose types are also known without ``/msg/`` when reading (bags of 2019)."""


def read_failures() -> tuple[type[BaseException], ...]:
    """The exceptions rosbags and the OS raise on a missing, corrupt or truncated bag."""
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag1 import WriterError as Writer1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error
    from rosbags.rosbag2 import WriterError as Writer2Error
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    return (
        AnyReaderError,
        Reader1Error,
        Reader2Error,
        Writer1Error,
        Writer2Error,
        SerdeError,
        TypesysError,
        OSError,
        ValueError,
        KeyError,
        IndexError,
        AssertionError,
        struct.error,
        EOFError,
    )


def one_line(err: BaseException) -> str:
    """An exception's text on one line (at most 200 characters), or its type's name."""
    text = " ".join(str(err).split()) or type(err).__name__
    return text if len(text) <= 200 else text[:197] + "..."


def write_failures() -> tuple[type[BaseException], ...]:
    """The exceptions rosbags' writers raise (a bag that cannot be written)."""
    from rosbags.rosbag1 import WriterError as Writer1Error
    from rosbags.rosbag2 import WriterError as Writer2Error

    return (Writer1Error, Writer2Error)


def bag_error(path: Path, what: str, err: BaseException) -> InputError:
    """``<path>: <what>: <reason>`` for a rosbags failure."""
    return InputError(f"{what}: {one_line(err)}", path)


def writing_typestore(storage: BagStorage) -> Typestore:
    """Noetic's types for a ROS1 bag, Humble's for a ROS2 bag."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if storage == "ros1" else Stores.ROS2_HUMBLE)


def reading_typestore() -> Typestore:
    """Humble's types, also under the names without ``/msg/`` of 2019's ROS 2 bags.

    A ROS1 bag carries its own definitions; AnyReader uses this store only for ROS2 bags
    that carry none.
    """
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(
        {
            name.replace("/msg/", "/"): fields
            for name, fields in store.fielddefs.items()
            if "/msg/" in name and name.split("/")[0] in SHORT_NAME_PACKAGES
        }
    )
    return store


def ros2_type_name(msgtype: str) -> str:
    """``pkg/msg/Name`` for ``pkg/Name`` (the names of 2019's ROS 2 bags); others unchanged."""
    parts = msgtype.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else msgtype


def header(
    store: Typestore, storage: BagStorage, stamp_ns: int, frame_id: str, seq: int = 0
) -> Msg:
    """A ``std_msgs/msg/Header`` (ROS1's has a ``seq``)."""
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    stamp = Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
    if storage == "ros1":
        return Header(seq=seq, stamp=stamp, frame_id=frame_id)
    return Header(stamp=stamp, frame_id=frame_id)


def open_writer(path: Path, storage: BagStorage) -> Writer1 | Writer2:
    """A rosbags writer for a new bag at ``path`` (enter it with ``with``)."""
    if storage == "ros1":
        from rosbags.rosbag1 import Writer as Writer1

        return Writer1(path)
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    return Writer2(path, version=ROS2_BAG_VERSION, storage_plugin=plugin)


def stored_as(path: Path) -> BagStorage:
    """How an existing bag is stored: ``*.bag`` ROS1, sqlite3 for ``*.db3`` files, else mcap."""
    if path.suffix == ".bag" and not path.is_dir():
        return "ros1"
    if path.suffix == ".db3" or (path.is_dir() and any(path.glob("*.db3"))):
        return "sqlite3"
    return "mcap"


@contextmanager
def open_reader(path: Path) -> Iterator[AnyReader]:
    """An open AnyReader on a ROS1 bag, a ROS2 bag directory, or a bare mcap/db3 file.

    Every failure, on opening or while the body reads, is an :class:`InputError`
    ``<path>: cannot read bag: <reason>``.
    """
    from rosbags.highlevel import AnyReader

    failures = read_failures()
    if not path.exists():
        msg = "no such file or directory"
        raise InputError(msg, path)
    try:
        reader = AnyReader([path], default_typestore=reading_typestore())
        reader.open()
    except failures as err:
        raise bag_error(path, "cannot read bag", err) from None
    try:
        yield reader
    except failures as err:
        raise bag_error(path, "cannot read bag", err) from None
    finally:
        with suppress(*failures):  # closing a half-read corrupt bag must not mask the error
            reader.close()


def topic_listing(connections: Iterable[Connection]) -> str:
    """``/a (pkg/msg/A), /b (pkg/msg/B)`` of a bag's topics, or ``none``."""
    seen: dict[str, str] = {}
    for conn in connections:
        seen.setdefault(conn.topic, conn.msgtype)
    return ", ".join(f"{t} ({m})" for t, m in sorted(seen.items())) or "none"


def missing_topic(
    path: Path, topics: Iterable[str], available: str, option: str | None = None
) -> InputError:
    """The one message for topics a bag lacks: ``<path>: [--opt: ]no topic 'x' in bag; ...``."""
    names = ", ".join(repr(t) for t in topics)
    prefix = "" if option is None else f"{option}: "
    return InputError(f"{prefix}no topic {names} in bag; topics in bag: {available}", path)


def wrong_type(
    path: Path, topic: str, have: str, expected: Iterable[str], option: str | None = None
) -> InputError:
    """The one message for a topic of the wrong type."""
    prefix = "" if option is None else f"{option}: "
    return InputError(
        f"{prefix}topic '{topic}' has type {have}, expected {' or '.join(expected)}", path
    )


def connections_of(reader: AnyReader, topic: str) -> list[Connection]:
    """The reader's connections on one topic."""
    return [c for c in reader.connections if c.topic == topic]


def topic_types(reader: AnyReader) -> Mapping[str, str]:
    """``{topic: msgtype}`` of a bag (type names as the bag writes them)."""
    return {c.topic: c.msgtype for c in reader.connections}
