"""SIGINT and SIGTERM: recorded, raised once as KeyboardInterrupt, deferred while committing.

``install`` (called by ``cli/main.py``) makes both signals raise ``KeyboardInterrupt`` in the
main thread, so every ``finally`` and ``__exit__`` runs (temporaries are removed), and records
which signal came, so that the exit code is 130 (SIGINT) or 143 (SIGTERM) whatever a library
made of the exception (typer turns it into ``Exit(130)``; a finaliser may swallow it).

Only the first signal raises: the cleanup it starts is not cut short by a second one.
:func:`deferred` holds a signal back around a commit's renames and a cleanup, so neither is
ever half done; a signal that came meanwhile is raised when the block ends. (Python runs
signal handlers in the main thread only, whichever thread the kernel delivered the signal
to, so a flag is enough; a signal mask would not be: numpy's threads do not block it.)
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType
from typing import Any

SIGNALS = (signal.SIGINT, signal.SIGTERM)

_received: int | None = None
_raised = False
_finished = False  # the command's outputs are committed: a signal now changes nothing
_depth = 0
_hook: Any = None  # the sys.unraisablehook that install() put in place


def received() -> int | None:
    """The first SIGINT/SIGTERM received by this process since :func:`install`, if any."""
    return _received


def exit_code() -> int:
    """128 + the signal number (130 for SIGINT, 143 for SIGTERM)."""
    return 128 + (_received or signal.SIGINT)


def _handler(signum: int, frame: FrameType | None) -> None:
    global _received, _raised
    if _received is not None or _finished:
        return  # already unwinding (let the cleanup finish), or nothing left to stop
    _received = signum
    if _depth == 0:
        _raised = True
        raise KeyboardInterrupt


def _unraisable(hook: Any) -> Any:
    def quiet(unraisable: Any) -> None:
        # An interrupt raised inside a finaliser ("Exception ignored in ...") is not lost:
        # it is recorded, and the command stops at its next check (:func:`check`).
        if _received is not None and isinstance(unraisable.exc_value, KeyboardInterrupt):
            return
        hook(unraisable)

    return quiet


def install() -> dict[int, Any]:
    """Handle SIGINT and SIGTERM as described above (main thread only); the old handlers."""
    global _received, _raised, _hook, _finished
    if threading.current_thread() is not threading.main_thread():
        return {}
    _received, _raised, _finished = None, False, False
    old: dict[int, Any] = {sig: signal.signal(sig, _handler) for sig in SIGNALS}
    if sys.unraisablehook is not _hook:
        _hook = _unraisable(sys.unraisablehook)
        sys.unraisablehook = _hook
    return old


def restore(old: dict[int, Any]) -> None:
    """Put back the handlers :func:`install` replaced (a caller that goes on running)."""
    for sig, handler in old.items():
        signal.signal(sig, handler)


def ignore(old: dict[int, Any]) -> None:
    """Ignore SIGINT and SIGTERM from now on (a program whose command has finished).

    Its outputs are committed and its exit code is decided; a signal during interpreter
    finalisation would otherwise kill it the default way (no line, no exit code of ours).
    """
    for sig in old:
        signal.signal(sig, signal.SIG_IGN)


def finished() -> None:
    """The command has committed all its outputs: a later SIGINT/SIGTERM is ignored.

    Only its report is left to print; stopping it now would exit 130/143 ("interrupted")
    with the new outputs in place, which is not what an interrupted command leaves.
    """
    global _finished
    if _received is None:
        _finished = True


def reset() -> None:
    """Forget a received signal (tests run several commands in one process)."""
    global _received, _raised, _finished
    _received, _raised, _finished = None, False, False


def check() -> None:
    """Raise ``KeyboardInterrupt`` if a signal came and was swallowed on its way up."""
    if _received is not None:
        raise KeyboardInterrupt


@contextmanager
def deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back inside the block (renames, cleanup); raise them after it."""
    global _depth, _raised
    _depth += 1
    try:
        yield
    finally:
        _depth -= 1
        if _depth == 0 and _received is not None and not _raised:
            _raised = True
            raise KeyboardInterrupt
