"""The one exception hierarchy of vplan, and its exit codes.

The core raises these without knowing about files; the I/O and CLI layers
attach the file or option the problem came from (``source``). The CLI maps
them to ``error: <source>: <message>`` and the exit code in one place.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

Warn = Callable[[str], None]
"""Where a library function sends a warning (one line of text); see :func:`warner`."""


class VplanError(Exception):
    """Base of every error vplan reports to the user."""

    exit_code = 1

    def __init__(self, message: str, source: str | Path | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.source = None if source is None else str(source)

    def __str__(self) -> str:
        return self.message if self.source is None else f"{self.source}: {self.message}"


class InputError(VplanError):
    """A file or option holds something vplan cannot use (exit 1)."""


class DegenerateGeometryError(InputError):
    """The numbers are valid but the geometry cannot define the quantity asked for."""


class StageError(VplanError):
    """A stage failed for a reason other than its input (exit 1)."""


class UsageError(VplanError):
    """The command line itself is wrong (exit 2)."""

    exit_code = 2


@contextmanager
def about(source: str | Path) -> Iterator[None]:
    """Attach ``source`` to any :class:`VplanError` raised inside that names no source."""
    try:
        yield
    except VplanError as err:
        if err.source is None:
            err.source = str(source)
        raise


@contextmanager
def within(label: str) -> Iterator[None]:
    """Prefix ``label: `` to the message of any :class:`VplanError` raised inside that names no
    source (an outer :func:`about` then names the file: ``file: label: message``)."""
    try:
        yield
    except VplanError as err:
        if err.source is None:
            err.message = f"{label}: {err.message}"
            err.args = (err.message,)
        raise


class VplanWarning(UserWarning):
    """A problem a library function reports without failing (the CLI prints ``warning: ...``)."""


def warner(warn: Warn | None) -> Warn:
    """``warn`` itself, or by default one that issues a :class:`VplanWarning`."""
    if warn is not None:
        return warn

    def issue(text: str) -> None:
        warnings.warn(text, VplanWarning, stacklevel=3)

    return issue
