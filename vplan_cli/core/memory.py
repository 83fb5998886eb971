"""Memory estimates before large allocations: a request the machine cannot hold is bad input."""

from __future__ import annotations

import os

from vplan_cli.errors import InputError

MEMORY_FRACTION = 0.5
"""A command may take at most this fraction of the memory available when it starts."""


def available_bytes() -> int:
    """Memory available to this process now (``MemAvailable``, else the physical memory)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (OSError, ValueError, AttributeError):
        return 8 << 30


def _gb(nbytes: float) -> str:
    return f"{nbytes / 1e9:.3g} GB"


def check_memory(nbytes: float, what: str, remedy: str, source: str | None = None) -> None:
    """Refuse a computation that needs more than :data:`MEMORY_FRACTION` of the free memory.

    Args:
        nbytes: the estimate (the largest arrays the computation holds at once).
        what: what needs it ("a 100000x100000 image").
        remedy: what the user should change.
        source: the file or option the size comes from.

    Raises:
        InputError: naming the estimate, what is available and the remedy.
    """
    limit = MEMORY_FRACTION * available_bytes()
    if nbytes > limit:
        msg = (
            f"{what} needs about {_gb(nbytes)} of memory, more than the {_gb(limit)} allowed "
            f"({MEMORY_FRACTION:.0%} of the {_gb(limit / MEMORY_FRACTION)} available): {remedy}"
        )
        raise InputError(msg, source)
