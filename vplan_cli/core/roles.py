"""The learning images by role (paper §2): the one definition of their names and order.

``initial`` and ``desired`` are the images of the start and goal poses; ``translated``
the pure learning translation (§2.1); ``rotated`` and ``rotated2`` the pure learning
rotations about the end-effector origin (§2.2; the second one for the ``origin`` centre).
"""

from __future__ import annotations

from typing import Literal

Role = Literal["initial", "translated", "rotated", "desired", "rotated2"]

ROLES: tuple[Role, ...] = ("initial", "translated", "rotated", "desired", "rotated2")
"""Every role, in the order the images are taken (and written, and fitted)."""

REQUIRED_ROLES: tuple[Role, ...] = ("initial", "translated", "desired")
"""The roles every set of learning images needs."""

ROTATION_ROLES: tuple[Role, ...] = ("rotated", "rotated2")
"""The pure learning rotations, in the order the centres use them."""
