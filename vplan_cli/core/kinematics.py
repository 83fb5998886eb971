"""The manipulator of the paper's §4: a PUMA560.

Its forward kinematics and Jacobian come from roboticstoolbox's C-backed ETS evaluation.

roboticstoolbox is imported inside :func:`puma560` only (it takes ~1.5 s to import), so
modules that merely name :class:`Manipulator` stay light.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import lru_cache
from typing import Any

import numpy as np

from vplan_cli.errors import InputError

PEDESTAL_M = 0.6718
"""``d1`` of ``models.DH.Puma560``: absent from the 1996 MATLAB model the paper used
(docs/pitfalls.md)."""


class Manipulator:
    """A serial arm as the servo sees it: ``fkine(q) = bTe`` and ``jacob0(q)`` (eq. 38).

    Attributes:
        name: model name.
        ets: the roboticstoolbox ``ETS`` (base included); its kinematics run in C.
        qlim: (2, n) the model's own joint limits, rad (informative only).
        qr: the model's ready pose, rad.
    """

    def __init__(self, name: str, ets: Any, qlim: np.ndarray, qr: np.ndarray) -> None:
        self.name = name
        self.ets = ets
        self.qlim = qlim
        self.qr = qr
        self._fk, self._jac = _fast_calls(ets, qr)

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.qr.shape[0])

    def fkine(self, q: np.ndarray) -> np.ndarray:
        """``bTe``: the 4x4 end-effector pose in the robot base frame."""
        return self._fk(q)

    def jacob0(self, q: np.ndarray) -> np.ndarray:
        """The geometric Jacobian ``J(q)`` of eq. (38), base frame, 6 x n.

        Rows are ``[v; ω]``: the velocity of the end-effector *origin* and the angular
        velocity, both in base coordinates (Corke's convention, as in the paper's toolbox).
        ``q`` must be a float64 vector of length ``n``.
        """
        return self._jac(q)


def _fast_calls(
    ets: Any, q_check: np.ndarray
) -> tuple[Callable[[np.ndarray], np.ndarray], Callable[[np.ndarray], np.ndarray]]:
    """``ets.eval``/``ets.jacob0`` without their per-call argument resolution.

    ``ETS.eval`` and ``ETS.jacob0`` spend ~15 µs of their ~17 µs resolving ``q`` in
    Python before calling the C kinematics; for a plain float vector the module-level
    facades of ``roboticstoolbox.ets.fknm`` on the ETS's compiled handle do the same
    C call in ~2-3 µs. They are used only when present and when they agree with the
    public methods (checked here once, at a generic ``q``); otherwise the public
    methods are used.
    """

    def public_fk(q: np.ndarray) -> np.ndarray:
        return np.asarray(ets.eval(q))

    def public_jac(q: np.ndarray) -> np.ndarray:
        return np.asarray(ets.jacob0(q))

    try:
        from roboticstoolbox.ets.fknm import ETS_fkine, ETS_jacob0

        # roboticstoolbox has no public accessor for the ETS's compiled handle; the fast calls
        # are checked against the public methods below and fall back to them.
        handle = ets._fknm  # noqa: SLF001
        if handle is None or ets.n != len(q_check):
            return public_fk, public_jac

        def fast_fk(q: np.ndarray) -> np.ndarray:
            return np.asarray(ETS_fkine(handle, q, None, None, True))

        def fast_jac(q: np.ndarray) -> np.ndarray:
            return np.asarray(ETS_jacob0(handle, q, None))

        q = np.asarray(q_check, dtype=float) + np.linspace(0.1, 0.6, len(q_check))
        if np.allclose(fast_fk(q), public_fk(q), atol=1e-12) and np.allclose(
            fast_jac(q), public_jac(q), atol=1e-12
        ):
            return fast_fk, fast_jac
    except (ImportError, AttributeError, TypeError, ValueError):
        pass
    return public_fk, public_jac


def puma560_model(remove_pedestal: bool = True) -> Any:
    """Roboticstoolbox's ``models.DH.Puma560`` (a ``DHRobot``).

    With ``remove_pedestal`` the base is shifted down by ``d1`` so that ``fkine(qr)`` is the
    paper's ``bT0`` (docs/pitfalls.md). The one place the paper's robot is built.
    """
    import roboticstoolbox as rtb
    from spatialmath import SE3

    robot = rtb.models.DH.Puma560()
    if remove_pedestal:
        robot.base = SE3(0.0, 0.0, -PEDESTAL_M)
    return robot


@lru_cache(maxsize=4)
def puma560(remove_pedestal: bool = True) -> Manipulator:
    """The paper's PUMA560 (:func:`puma560_model`) as the servo sees it.

    One per process (building it takes ~10 ms; a sweep servoes thousands of times): the
    manipulator has no state that a run changes.
    """
    robot = puma560_model(remove_pedestal)
    return Manipulator(
        name="puma560",
        ets=robot.ets(),
        qlim=np.asarray(robot.qlim, dtype=float),
        qr=np.asarray(robot.qr, dtype=float),
    )


def manipulator(model: str, remove_pedestal: bool = True) -> Manipulator:
    """The manipulator named by a scene's ``robot.model``.

    Raises:
        InputError: an unknown model name.
    """
    if model == "puma560":
        return puma560(remove_pedestal)
    msg = f"unknown robot model {model!r} (known: puma560)"
    raise InputError(msg)
