"""A continuous recording of the learning poses: holds, and smooth motions in between.

The end-effector holds each learning pose for ``hold_s`` seconds, then moves to the next in
``move_s`` seconds along the straight line (translation) and the geodesic (rotation, slerp),
with the cosine profile ``s(τ) = (1 - cos πτ) / 2``: it starts and stops at rest, as a robot
controller does. Frames are taken at ``fps``; each is rendered on its own (hold frames share
the noise-free irradiance, each frame draws its own sensor noise).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from vplan_cli.core.geometry import transform
from vplan_cli.errors import InputError


@dataclass(frozen=True)
class Timeline:
    """Holds and moves through poses in order.

    Attributes:
        roles: the roles in time order.
        fps: frames per second.
        hold_s: hold at each pose, s.
        move_s: motion between consecutive poses, s.
    """

    roles: tuple[str, ...]
    fps: float
    hold_s: float
    move_s: float

    def __post_init__(self) -> None:
        """Check the numbers."""
        for name, setting in (("fps", "fps"), ("hold_s", "hold"), ("move_s", "move")):
            value = float(getattr(self, name))
            if not (np.isfinite(value) and value > 0):
                msg = f"must be a positive number, got {value}"
                raise InputError(msg, setting=setting)

    @property
    def duration_s(self) -> float:
        """Length of the recording, s."""
        n = len(self.roles)
        return n * self.hold_s + (n - 1) * self.move_s

    def frame_count(self) -> int:
        """Frames in the recording (the first at t = 0)."""
        return int(np.floor(self.duration_s * self.fps + 1e-9)) + 1

    def at(self, time_s: float) -> tuple[int, float]:
        """(k, s): between pose k and k+1 at fraction s (0 during the hold of pose k)."""
        period = self.hold_s + self.move_s
        k = min(int(time_s // period), len(self.roles) - 1)
        into = time_s - k * period
        if k == len(self.roles) - 1 or into <= self.hold_s:
            return k, 0.0
        tau = (into - self.hold_s) / self.move_s
        return k, float((1.0 - np.cos(np.pi * min(tau, 1.0))) / 2.0)

    def hold_of(self, time_s: float) -> str | None:
        """The role held at ``time_s``, or None while moving."""
        k, s = self.at(time_s)
        return self.roles[k] if s == 0.0 else None


def interpolate_pose(a: np.ndarray, b: np.ndarray, s: float) -> np.ndarray:
    """The pose a fraction s of the way from a to b (translation line, rotation slerp)."""
    from scipy.spatial.transform import Rotation, Slerp

    rots = Rotation.from_matrix(np.stack([a[:3, :3], b[:3, :3]]))
    R = Slerp([0.0, 1.0], rots)([s]).as_matrix()[0]
    return transform(R, (1.0 - s) * a[:3, 3] + s * b[:3, 3])


def recording_frames(
    timeline: Timeline,
    poses: dict[str, np.ndarray],
    irradiance_at: Callable[[np.ndarray], np.ndarray],
    sensor: Callable[[np.ndarray], np.ndarray],
) -> Iterator[tuple[float, str | None, np.ndarray]]:
    """Every frame of the recording, one at a time: (time s, role held or None, image).

    Args:
        timeline: holds and moves.
        poses: end-effector pose ``bTe`` by role.
        irradiance_at: the noise-free irradiance image at an end-effector pose.
        sensor: blur, noise and quantisation of one frame.
    """
    held: dict[str, np.ndarray] = {}
    for n in range(timeline.frame_count()):
        t = n / timeline.fps
        k, s = timeline.at(t)
        role = timeline.roles[k]
        if s == 0.0:
            if role not in held:
                held.clear()  # one pose's irradiance at a time: bounded memory
                held[role] = irradiance_at(poses[role])
            yield t, role, sensor(held[role])
        else:
            pose = interpolate_pose(poses[role], poses[timeline.roles[k + 1]], s)
            yield t, None, sensor(irradiance_at(pose))
