"""The one exception hierarchy of vplan, and its exit codes.

The core raises these without knowing about files; the I/O and CLI layers
attach the file or option the problem came from (``source``). The CLI maps
them to ``error: <source>: <message>`` and the exit code in one place.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from enum import StrEnum
from pathlib import Path

Warn = Callable[[str], None]
"""Where a library function sends a warning (one line of text); see :func:`warner`."""


class Remedy(StrEnum):
    """A change of one stage setting that may cure an error.

    The library says it in its own terms (:data:`REMEDY_TEXT`, Python parameters); the CLI
    renders each as its command-line flag, so the core never names a flag.
    """

    centroid_center = "centroid_center"
    """Use the centroid centre, which needs no rotation image."""
    refine = "refine"
    """Refine the reconstruction by maximum likelihood."""
    linear = "linear"
    """Take the linear reconstruction (no refinement)."""
    allow_missing = "allow_missing"
    """Drop the tags missing from some image from every image."""
    start_tolerance = "start_tolerance"
    """Accept a larger offset of the trajectory's start from the scene's initial image."""
    depth_not_planned = "depth_not_planned"
    """Use constant or true depths in the estimated Jacobian instead of planned ones."""
    fewer_lens_terms = "fewer_lens_terms"
    """Estimate k1 alone instead of k1 and k2."""


REMEDY_TEXT: dict[Remedy, str] = {
    Remedy.centroid_center: "or use center='centroid', which needs no rotation image",
    Remedy.refine: "or try refine=True",
    Remedy.linear: "reconstruct with refine=False for the linear result",
    Remedy.allow_missing: "allow_missing=True drops them",
    Remedy.start_tolerance: "if it is not, raise start_tolerance_px",
    Remedy.depth_not_planned: "use depth 'constant' or 'true'",
    Remedy.fewer_lens_terms: "or estimate k1 alone (distortion='k1')",
}
"""How the library words each remedy (the CLI has its own table, with flags)."""


class VplanError(Exception):
    """Base of every error vplan reports to the user.

    Attributes:
        message: what is wrong, one sentence, naming no command-line flag.
        source: the file (or option) the problem came from, when known.
        remedy: a change of setting that may cure it, rendered after the message.
        setting: the stage parameter the error is about (e.g. ``camera_rotation_error_deg``),
            when it is about a setting rather than a file.
    """

    exit_code = 1

    def __init__(
        self,
        message: str,
        source: str | Path | None = None,
        *,
        remedy: Remedy | None = None,
        setting: str | None = None,
    ) -> None:
        super().__init__(message)
        self.message = message
        self.source = None if source is None else str(source)
        self.remedy = remedy
        self.setting = setting

    def describe(
        self,
        remedies: Mapping[Remedy, str] = REMEDY_TEXT,
        settings: Mapping[str, str] | None = None,
    ) -> str:
        """``source: message; remedy`` with the remedy and setting worded by the caller."""
        text = self.message
        if self.remedy is not None:
            text = f"{text}; {remedies[self.remedy]}"
        source = self.source
        if source is None and self.setting is not None:
            source = (settings or {}).get(self.setting, self.setting)
        return text if source is None else f"{source}: {text}"

    def __str__(self) -> str:
        return self.describe()


class InputError(VplanError):
    """A file or option holds something vplan cannot use (exit 1)."""


class DegenerateGeometryError(InputError):
    """The numbers are valid but the geometry cannot define the quantity asked for."""


class ConditioningError(DegenerateGeometryError):
    """The linear method cannot decide from these numbers (pixel noise, not the geometry).

    The refinement does not stop on these: it starts elsewhere and re-checks the
    geometry from the refined fit.
    """


class StageError(VplanError):
    """A stage failed for a reason other than its input (exit 1)."""


class UsageError(VplanError):
    """The command line itself is wrong (exit 2)."""

    exit_code = 2


@contextmanager
def about(source: str | Path) -> Iterator[None]:
    """Attach ``source`` to any :class:`VplanError` raised inside that names no source.

    An error that already names a source or a setting keeps what it names.
    """
    try:
        yield
    except VplanError as err:
        if err.source is None and err.setting is None:
            err.source = str(source)
        raise


@contextmanager
def within(label: str) -> Iterator[None]:
    """Prefix ``label: `` to the message of any :class:`VplanError` raised inside.

    Only errors that name no source nor setting; an outer :func:`about` then names the file:
    ``file: label: message``.
    """
    try:
        yield
    except VplanError as err:
        if err.source is None and err.setting is None:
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
