"""Numerical warnings become checks with messages: one line naming what failed, never a flood.

numpy's floating-point warnings (overflow, division by zero, invalid values) and any
``RuntimeWarning`` (scipy's ``LinAlgWarning`` among them) raised inside :func:`checked` end the
computation as a :class:`DegenerateGeometryError` that says what was computed and what the
user should change; :func:`require_finite` checks a result against its bound.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

from vplan_cli.errors import DegenerateGeometryError


@contextmanager
def checked(what: str, remedy: str) -> Iterator[None]:
    """Run a computation with floating-point errors and runtime warnings raised as one error.

    Raises:
        DegenerateGeometryError: ``"<what>: <the numerical problem>; <remedy>"``.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        with np.errstate(divide="raise", over="raise", invalid="raise"):
            try:
                yield
            except (FloatingPointError, RuntimeWarning, np.linalg.LinAlgError) as err:
                problem = " ".join(str(err).split()) or type(err).__name__
                msg = f"{what}: {problem}; {remedy}"
                raise DegenerateGeometryError(msg) from None


def require_finite(values: np.ndarray, bound: float, what: str, remedy: str) -> None:
    """Every value finite and within ``±bound``.

    Raises:
        DegenerateGeometryError: naming the largest value and the bound.
    """
    if not np.all(np.isfinite(values)):
        msg = f"{what} are not finite (nan or inf); {remedy}"
        raise DegenerateGeometryError(msg)
    worst = float(np.abs(values).max()) if values.size else 0.0
    if worst > bound:
        msg = f"{what} reach {worst:.3g}, beyond +-{bound:g}; {remedy}"
        raise DegenerateGeometryError(msg)
